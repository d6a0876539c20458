"""Task: why each face no valid candidate measures is not covered, and what would help."""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_mesh, load_scene
from tasks._prefect import current_key, stage_task
from viewplan.config import CameraConfig
from viewplan.constants import DIAGNOSIS_NAMES, DIAGNOSIS_SLUGS
from viewplan.diagnosis import diagnose_uncovered, summarise_diagnosis, what_would_help
from viewplan.geometry.mesh import body_labels
from viewplan.coverage.visibility import ViewCriteria

__all__ = ["diagnose_task"]


@stage_task("diagnosis")
def diagnose_task(
    run_dir: str, part: dict, seeds: dict, poses: dict, validity: dict, visibility: dict, camera: dict,
    reach: dict | None = None, robot: dict | None = None,
) -> dict:
    """The reason per face: ``reason`` (f,) uint8 (`viewplan.constants.DIAGNOSIS_*`, 0 covered).

    Also ``best_candidate`` (f,) int64: the candidate that got furthest for each
    uncovered face (-2 its own would-be pose, -1 none or covered).  Attributes:
    ``summary`` (`summarise_diagnosis`: area %, where, sentence per reason),
    ``what_would_help`` (`what_would_help`: computed gains with sentences),
    ``uncovered_area_pct``, ``reason_names``, ``reason_slugs``, ``stats``, timings.

    Parameters
    ----------
    camera : dict
        ``CameraConfig.model_dump()``: the camera the visibility stage used.
    reach, robot : the ``reach`` artifact and the ``[robot]`` section (a robot cell)
        Candidates the arm cannot take carry the reach stage's reason (4..8): a face only
        they would measure gets it (6..10), and "what would help" also tries a turntable,
        other placements and the other arm (`viewplan.robot.help.robot_what_would_help`).
    """
    key = current_key()
    mesh, scene = load_mesh(part), load_scene(part)
    cam = CameraConfig(**camera)
    criteria = ViewCriteria.from_camera(cam)
    seed_index = store.read_artifact(seeds, ["seed_index"])["seed_index"]
    pose = store.read_artifact(poses, ["poses"])["poses"]
    candidate_reason = store.read_artifact(validity, ["reason"])["reason"]
    if reach is not None:
        candidate_reason = store.read_artifact(reach, ["candidate_reason"])["candidate_reason"]
    measurable_face = store.read_artifact(visibility, ["measurable_face"])["measurable_face"]
    area = np.asarray(mesh.area_faces, dtype=np.float64)
    with Stopwatch() as sw:
        reason, detail = diagnose_uncovered(
            mesh, scene, pose, candidate_reason, seed_index, measurable_face, criteria,
            sphere_radius_mm=cam.sphere_radius_mm, scan_distance_mm=cam.scan_distance_mm,
        )
        labels = body_labels(np.asarray(mesh.faces))
        multi_body = labels.size > 0 and int(labels.max()) > 0
        summary = summarise_diagnosis(reason, area, mesh.triangles_center, labels=labels if multi_body else None)
        own_ok = None
        if reach is not None and robot is not None:
            from viewplan.robot.config import RobotConfig
            from viewplan.robot.help import own_poses_reachable

            rolls = tuple(store.read_attrs(reach)["attrs"]["rolls_deg"])
            robot_config = RobotConfig(**robot)
            # a face's own would-be pose helps only if the arm can take it
            own_ok = own_poses_reachable(robot_config, mesh, detail, cam.scan_distance_mm, rolls)
        helps = what_would_help(
            mesh, scene, pose, candidate_reason, seed_index, detail, criteria, sphere_radius_mm=cam.sphere_radius_mm,
            own_pose_ok=own_ok,
        )
        if own_ok is not None:
            from viewplan.robot.help import robot_what_would_help

            helps = sorted(helps + robot_what_would_help(
                robot_config, np.asarray(mesh.vertices), np.asarray(mesh.faces), area, pose, detail, rolls,
            ), key=lambda d: -d["area_mm2"])
    best = np.full(reason.size, -1, dtype=np.int64)
    best[detail["uncovered_index"]] = detail["best_candidate"]
    uncovered_pct = 100.0 * float(area[reason > 0].sum() / area.sum()) if area.sum() > 0 else 0.0
    ref = store.write_artifact(
        run_dir, "diagnosis", key, {"reason": reason, "best_candidate": best},
        params={"camera": camera},
        inputs={"part": part["hash"], "seeds": seeds["hash"], "poses": poses["hash"], "validity": validity["hash"],
                "visibility": visibility["hash"]},
        attrs={
            "summary": summary,
            "what_would_help": helps,
            "uncovered_area_pct": uncovered_pct,
            "reason_names": {str(k): v for k, v in DIAGNOSIS_NAMES.items()},
            "reason_slugs": {str(k): v for k, v in DIAGNOSIS_SLUGS.items()},
            "stats": detail["stats"],
            **sw.attrs(),
        },
    )
    ref["meta"] = {"uncovered_area_pct": uncovered_pct, "reasons": len(summary)}
    return ref
