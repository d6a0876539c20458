"""Tasks: surface samples, seed faces, candidate poses and their validity."""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_mesh, load_scene
from tasks._prefect import current_key, stage_task
from tasks.progress import Progress
from viewplan.coverage import viewpoints as vp
from viewplan.constants import REASON_NAMES, REASON_VALID
from viewplan.coverage.candidate_points import SurfaceSpacing, sample_candidate_points

__all__ = ["sample_surface_task", "select_seeds_task", "compute_poses_task", "check_validity_task"]


@stage_task("samples")
def sample_surface_task(run_dir: str, part: dict, rule: str, seed_fraction: float, spacing: dict | None, seed: int) -> dict:
    """Candidate points on the surface: ``points`` (n, 3) mm, ``face_index`` (n,).

    Rule ``"surface"`` spaces them by ``spacing`` (`viewplan.coverage.candidate_points.SurfaceSpacing`
    fields: ``flat_mm``, ``curved_mm``, ``turn_full_deg``; from
    `viewplan.config.PlanConfig.candidate_spacing`); rule ``"faces"`` samples
    ``seed_fraction`` of the face count uniformly by area (the study).
    """
    key = current_key()
    mesh = load_mesh(part)
    with Stopwatch() as sw:
        if rule == "faces":
            count = max(1, int(round(seed_fraction * len(mesh.faces))))
            points, face_index = vp.sample_surface_points(mesh, count, seed=seed)
            info = {"count": count}
        else:
            if spacing is None:
                raise ValueError("rule 'surface' needs a spacing")
            share = np.zeros(1)  # the share of the estimated work done, written as the sampling runs
            with Progress("candidate points", 1000, unit="per mille (est.)", stage="samples", run_dir=run_dir,
                          since_start=True) as bar:
                with bar.polling(lambda: (int(share[0] * bar.total), None)):
                    points, face_index, info = sample_candidate_points(mesh, SurfaceSpacing(**spacing), seed=seed,
                                                                       share=share)
                bar.finish()
            info = {"count": int(face_index.size), **info}
    return store.write_artifact(
        run_dir, "samples", key, {"points": points, "face_index": face_index},
        params={"rule": rule, "seed_fraction": seed_fraction, "spacing": spacing, "seed": seed},
        inputs={"part": part["hash"]}, attrs={**info, "rule": rule, **sw.attrs()},
    )


@stage_task("seeds")
def select_seeds_task(run_dir: str, part: dict, samples: dict, rule: str) -> dict:
    """Seed faces and the point each candidate looks at: ``seed_index`` (s,), ``seed_point`` (s, 3) mm.

    Rule ``"faces"``: the unique sampled faces, looking at their centroids (the
    study).  Rule ``"surface"``: one candidate per sample, looking at the sample.
    """
    key = current_key()
    a = store.read_artifact(samples, ["points", "face_index"])
    with Stopwatch() as sw:
        if rule == "faces":
            seed_index = vp.select_seed_faces(a["face_index"])
            seed_point = vp.seed_points_of(load_mesh(part), seed_index)
        else:
            seed_index = np.asarray(a["face_index"], dtype=np.int64)
            seed_point = np.asarray(a["points"], dtype=np.float64)
    ref = store.write_artifact(
        run_dir, "seeds", key, {"seed_index": seed_index, "seed_point": seed_point}, params={"rule": rule},
        inputs={"part": part["hash"], "samples": samples["hash"]},
        attrs={"count": int(seed_index.size), **sw.attrs()},
    )
    ref["meta"] = {"count": int(seed_index.size)}
    return ref


@stage_task("poses")
def compute_poses_task(run_dir: str, part: dict, seeds: dict, scan_distance_mm: float) -> dict:
    """One candidate pose per seed: ``poses`` (s, 4, 4), part frame, mm."""
    key = current_key()
    mesh = load_mesh(part)
    a = store.read_artifact(seeds, ["seed_index", "seed_point"])
    with Stopwatch() as sw:
        poses = vp.compute_poses(mesh, a["seed_index"], scan_distance_mm=scan_distance_mm, seed_point=a["seed_point"])
    return store.write_artifact(
        run_dir, "poses", key, {"poses": poses}, params={"scan_distance_mm": scan_distance_mm},
        inputs={"part": part["hash"], "seeds": seeds["hash"]}, attrs=sw.attrs(), chunks={"poses": (4096, 4, 4)},
    )


@stage_task("validity")
def check_validity_task(run_dir: str, part: dict, seeds: dict, poses: dict, sphere_radius_mm: float) -> dict:
    """Why each candidate is dropped: ``reason`` (s,) uint8, ``valid_index`` (p,) candidate ids."""
    key = current_key()
    mesh, scene = load_mesh(part), load_scene(part)
    a = store.read_artifact(seeds, ["seed_index", "seed_point"])
    pose = store.read_artifact(poses, ["poses"])["poses"]
    with Stopwatch() as sw:
        reason = vp.check_pose_validity(
            scene, mesh, pose, a["seed_index"], sphere_radius_mm=sphere_radius_mm, seed_point=a["seed_point"]
        )
    valid_index = np.flatnonzero(reason == REASON_VALID).astype(np.int64)
    counts = {REASON_NAMES[c]: int((reason == c).sum()) for c in REASON_NAMES}
    ref = store.write_artifact(
        run_dir, "validity", key, {"reason": reason, "valid_index": valid_index},
        params={"sphere_radius_mm": sphere_radius_mm},
        inputs={"part": part["hash"], "seeds": seeds["hash"], "poses": poses["hash"]},
        attrs={"counts": counts, "reason_names": {str(k): v for k, v in REASON_NAMES.items()}, **sw.attrs()},
    )
    ref["meta"] = {"valid": int(valid_index.size), "counts": counts}
    return ref
