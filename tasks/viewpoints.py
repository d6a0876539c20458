"""Tasks: surface samples, seed faces, candidate poses and their validity."""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_mesh, load_scene
from tasks._prefect import current_key, stage_task
from viewplan import viewpoints as vp
from viewplan.constants import REASON_NAMES, REASON_VALID

__all__ = ["sample_surface_task", "select_seeds_task", "compute_poses_task", "check_validity_task"]


@stage_task("samples")
def sample_surface_task(run_dir: str, part: dict, seed_fraction: float, seed: int) -> dict:
    """Uniform surface samples: ``points`` (n, 3) mm, ``face_index`` (n,)."""
    key = current_key()
    mesh = load_mesh(part)
    with Stopwatch() as sw:
        count = max(1, int(round(seed_fraction * len(mesh.faces))))
        points, face_index = vp.sample_surface_points(mesh, count, seed=seed)
    return store.write_artifact(
        run_dir, "samples", key, {"points": points, "face_index": face_index},
        params={"seed_fraction": seed_fraction, "seed": seed}, inputs={"part": part["hash"]},
        attrs={"count": count, **sw.attrs()},
    )


@stage_task("seeds")
def select_seeds_task(run_dir: str, samples: dict) -> dict:
    """Unique seed faces: ``seed_index`` (s,)."""
    key = current_key()
    with Stopwatch() as sw:
        seed_index = vp.select_seed_faces(store.read_artifact(samples, ["face_index"])["face_index"])
    ref = store.write_artifact(
        run_dir, "seeds", key, {"seed_index": seed_index}, params={}, inputs={"samples": samples["hash"]},
        attrs={"count": int(seed_index.size), **sw.attrs()},
    )
    ref["meta"] = {"count": int(seed_index.size)}
    return ref


@stage_task("poses")
def compute_poses_task(run_dir: str, part: dict, seeds: dict, scan_distance_mm: float) -> dict:
    """One candidate pose per seed: ``poses`` (s, 4, 4), part frame, mm."""
    key = current_key()
    mesh = load_mesh(part)
    seed_index = store.read_artifact(seeds, ["seed_index"])["seed_index"]
    with Stopwatch() as sw:
        poses = vp.compute_poses(mesh, seed_index, scan_distance_mm=scan_distance_mm)
    return store.write_artifact(
        run_dir, "poses", key, {"poses": poses}, params={"scan_distance_mm": scan_distance_mm},
        inputs={"part": part["hash"], "seeds": seeds["hash"]}, attrs=sw.attrs(), chunks={"poses": (4096, 4, 4)},
    )


@stage_task("validity")
def check_validity_task(run_dir: str, part: dict, seeds: dict, poses: dict, sphere_radius_mm: float) -> dict:
    """Why each candidate is dropped: ``reason`` (s,) uint8, ``valid_index`` (p,) candidate ids."""
    key = current_key()
    mesh, scene = load_mesh(part), load_scene(part)
    seed_index = store.read_artifact(seeds, ["seed_index"])["seed_index"]
    pose = store.read_artifact(poses, ["poses"])["poses"]
    with Stopwatch() as sw:
        reason = vp.check_pose_validity(scene, mesh, pose, seed_index, sphere_radius_mm=sphere_radius_mm)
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
