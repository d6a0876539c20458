"""Benchmark section of issue 3: order the bunny's real Method 1 selection and render its masks.

The selection comes from the pipeline's own stages (bench.run.measure_generation with the
matrix): Method 1 under the radial depth-of-view reading, whose count (about 440) is the
closest to the study's 382-402 viewpoints; the masks use the real measurable faces.
"""

from __future__ import annotations

import numpy as np

from bench.ordering import format_table, run_ordering_bench
from bench.run import measure_generation

__all__ = ["run_section"]


def run_section(part_path: str, *, dov_mode: str = "radial") -> dict:
    """Measure grid, distance matrix, tour and masks on the Method 1 selection; print the table."""
    from viewplan.config import PlanConfig
    from viewplan.selection import select_greedy_area
    from viewplan.viewpoints import compute_poses, sample_surface_points, select_seed_faces, check_pose_validity
    from viewplan.raycast import PartScene

    figures, m, mesh = measure_generation(part_path, dov_mode, return_matrix=True)
    config = PlanConfig().updated(camera={"dov_mode": dov_mode})
    cam = config.camera
    # the same candidates as measure_generation (same seed): rebuild their poses
    scene = PartScene(mesh)
    _, face_index = sample_surface_points(mesh, int(round(config.sampling.seed_fraction * len(mesh.faces))), seed=config.seed)
    seeds = select_seed_faces(face_index)
    poses = compute_poses(mesh, seeds, scan_distance_mm=cam.scan_distance_mm)
    valid = poses[check_pose_validity(scene, mesh, poses, seeds, sphere_radius_mm=cam.sphere_radius_mm) == 0]
    sel = select_greedy_area(m, np.asarray(mesh.area_faces)).selected_index
    faces = [m.indices[m.indptr[j] : m.indptr[j + 1]] for j in sel]
    print(f"== Ordering and masks (issue 3): Method 1 selection, {dov_mode} DoV, {len(sel)} viewpoints "
          f"(study: Method 3's 382) ==")
    res = run_ordering_bench(mesh, valid[sel], config, measurable_face_index=faces, workers=2, reference_time_limit_s=60)
    print(format_table(res))
    print()
    return res
