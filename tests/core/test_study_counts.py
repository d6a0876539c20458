"""The study's configuration keeps the study's counts (the faces rule stays the study's benchmark).

The core stages of a plan with `data/study_bunny.toml` on the bunny, without Prefect: 4,246 valid
viewpoints and the greedy selection's 214.  Skips without ``../shared/parts``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from viewplan.config import load_config
from viewplan.constants import REASON_VALID
from viewplan.coverage import viewpoints as vp
from viewplan.coverage.reduction import reduce_matrix
from viewplan.coverage.visibility import ViewCriteria, assemble_measurable, build_face_blocks, cast_visibility_chunk
from viewplan.geometry.mesh import load_part
from viewplan.geometry.raycast import PartScene
from viewplan.selection.greedy import select_greedy

ROOT = Path(__file__).resolve().parents[2]
BUNNY = ROOT.parent / "shared" / "parts" / "bunny_45k.ply"


@pytest.mark.skipif(not BUNNY.is_file(), reason="../shared/parts/bunny_45k.ply is not here (the study's part)")
def test_the_study_config_gives_the_study_counts():
    config = load_config(ROOT / "data" / "study_bunny.toml")
    assert config.coverage.unit == "faces" and config.sample_spacing_mm() is None
    cam = config.camera
    mesh = load_part(BUNNY, units="mm", repair=False, max_edge_mm=config.resolved_max_edge_mm(),
                     step_linear_tol_mm=config.mesh.step_linear_tol_mm,
                     step_angular_tol_deg=config.mesh.step_angular_tol_deg, scan_distance_mm=cam.scan_distance_mm).mesh
    count = max(1, int(round(config.sampling.seed_fraction * len(mesh.faces))))
    _, face_index = vp.sample_surface_points(mesh, count, seed=config.seed)
    seeds = vp.select_seed_faces(face_index)
    points = vp.seed_points_of(mesh, seeds)
    poses = vp.compute_poses(mesh, seeds, scan_distance_mm=cam.scan_distance_mm, seed_point=points)
    scene = PartScene(mesh)
    reason = vp.check_pose_validity(scene, mesh, poses, seeds, sphere_radius_mm=cam.sphere_radius_mm, seed_point=points)
    valid = np.flatnonzero(reason == REASON_VALID)
    assert valid.size == 4246
    blocks = build_face_blocks(mesh.triangles_center, mesh.face_normals)
    indptr, indices, _ = cast_visibility_chunk(scene, poses[valid], blocks, ViewCriteria.from_camera(cam))
    m = assemble_measurable([(indptr, indices)], len(mesh.faces))
    red = reduce_matrix(m, np.asarray(mesh.area_faces))
    assert select_greedy(red.matrix, red.element_area).selected_index.size == 214
