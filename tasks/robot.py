"""Tasks: the robot in the loop (issue 11) - reach of every valid candidate, and the joint-space tour.

``reach`` runs before selection on the artifact that stands for the candidates' validity
(after the top-up): `viewplan.robot.reach.compute_reach` for every valid candidate, every
roll about the optical axis the field of view allows and every IK branch (and turntable
angle).  `tasks.visibility.assemble_visibility_task` then drops the unreachable rows, so
every selection method sees reachable viewpoints only.

``robot_tour`` runs after the Cartesian tour: `viewplan.robot.pipeline.plan_robot_tour`
with the selected stops' configurations (the Cartesian order seeds tours (a), (b) and the
joint-space search (c)), every exported leg re-checked with
`viewplan.robot.collision.motion_valid` at the cell's resolution, and the bytes of
``robot_program.json``, ``program.script`` (UR arms) and ``robot_program.csv``, which
`tasks.export.export_files_task` writes into the run folder.  Its ``roll_deg`` array (one
per selected viewpoint, selection order) is what masks and tool path rotate the camera by.
"""

from __future__ import annotations

import time

import numpy as np

from tasks import store
from tasks._cell import cell_for
from tasks._io import Stopwatch
from tasks._prefect import current_key, run_logger, stage_task
from viewplan.constants import REASON_VALID, ROBOT_REASON_NAMES
from viewplan.robot.collision import motion_valid
from viewplan.robot.config import RobotConfig
from viewplan.robot.pipeline import plan_robot_tour
from viewplan.robot.program import program_csv, program_json, program_urscript
from viewplan.robot.reach import compute_reach, reach_summary, rolls_for_fov
from viewplan.ordering.stops import camera_stops

__all__ = ["reach_task", "robot_tour_task", "robot_rolls", "LEG_STATUS_CODES", "cell_for"]

#: leg status -> uint8 code stored in the ``robot_tour`` artifact
LEG_STATUS_CODES = {"direct": 0, "retract": 1, "rrt": 2, "failed": 3}

def _rolls(config: RobotConfig, fov_h_deg: float, fov_v_deg: float) -> tuple[float, ...]:
    return rolls_for_fov(fov_h_deg, fov_v_deg) if config.rolls == "auto" else (0.0,)


@stage_task("reach")
def reach_task(
    run_dir: str, part: dict, poses: dict, validity: dict, robot: dict, fov_h_deg: float, fov_v_deg: float
) -> dict:
    """Every IK configuration of every valid candidate, with its reason code.

    Rows are valid viewpoints (the order of ``validity``'s ``valid_index``, i.e. of the
    visibility chunks' rows), c = turntable angles x rolls x 8 configurations.  Arrays:
    ``candidate`` (p,) int64 (candidate index = row of ``poses``), ``q`` (p, c, 6) rad
    (NaN where a branch has no solution), ``reason`` (p, c) uint8 (``viewplan.constants``
    0 valid, 4 unreachable, 5 joint_limits, 6 singular, 7 arm_collides, 8 tool_collides),
    ``manipulability`` (p, c), ``best_reason`` (p,) uint8, ``valid_count`` (p,) int64,
    ``reachable`` (p,) bool, ``config_roll_deg``, ``config_turn_deg`` (c,) deg,
    ``config_branch`` (c,) int64, and ``candidate_reason`` (s,) uint8 for every candidate:
    the validity stage's reason, or the reach stage's best reason for a valid but
    unreachable one (what the diagnosis and the recording colour by).
    """
    config = RobotConfig(**robot)
    if config.model == "none":
        raise ValueError("reach_task needs robot.model other than 'none'")
    cell = cell_for(part, robot)
    v = store.read_artifact(validity, ["reason", "valid_index"])
    valid_index = np.asarray(v["valid_index"], np.int64)
    T_part_cam = store.read_artifact(poses, ["poses"])["poses"][valid_index]
    rolls = _rolls(config, fov_h_deg, fov_v_deg)
    with Stopwatch() as sw:
        reach = compute_reach(cell, T_part_cam, rolls)
    summary = reach_summary(reach)
    candidate_reason = np.asarray(v["reason"], np.uint8).copy()
    candidate_reason[valid_index] = reach.best_reason
    run_logger().info(
        "reach (%s): %d of %d valid candidates reachable (%.1f %%), %s; %.2f s",
        config.model, summary["reachable"], summary["candidates"], 100 * summary["reachable_fraction"],
        ", ".join(f"{k} {n}" for k, n in summary["by_reason"].items() if k != "valid" and n), sw.seconds,
    )
    ref = store.write_artifact(
        run_dir, "reach", current_key(),
        {"candidate": valid_index, "q": reach.q, "reason": reach.reason, "manipulability": reach.manipulability,
         "best_reason": reach.best_reason, "valid_count": reach.valid_count.astype(np.int64),
         "reachable": reach.reachable, "config_roll_deg": reach.config_roll_deg,
         "config_turn_deg": reach.config_turn_deg, "config_branch": reach.config_branch,
         "candidate_reason": candidate_reason},
        attrs={**summary, "model": config.model, "rolls_deg": list(rolls),
               "reason_names": {str(k): n for k, n in ROBOT_REASON_NAMES.items()},
               "T_base_part": cell.T_base_part.tolist(), "reach_seconds": sw.seconds, **sw.attrs()},
    )
    ref["meta"] = {"reachable": summary["reachable"], "candidates": summary["candidates"]}
    return ref


def robot_rolls(robot_tour: dict) -> np.ndarray:
    """(k,) deg: the roll about the optical axis chosen for each selected viewpoint (selection order)."""
    return store.read_artifact(robot_tour, ["roll_deg"])["roll_deg"]


def _bytes(text: str) -> np.ndarray:
    return np.frombuffer(text.encode(), dtype=np.uint8)


def _selected_configs(cell, visibility: dict, selection: dict, reach: dict) -> tuple[np.ndarray, dict, np.ndarray, np.ndarray]:
    """The selected viewpoints' configurations from the ``reach`` artifact.

    Returns ``ids`` (k,) int64 candidate index per selected viewpoint, the ``reach`` arrays
    read (``candidate``, ``q``, ``reason``, ``config_roll_deg``, ``config_turn_deg``),
    ``configs`` (k, c, d) rad (d = 7 with a turntable, last axis the table; 0 where not
    valid) and ``valid`` (k, c) bool.

    Raises
    ------
    RuntimeError
        A selected viewpoint is not in the reach artifact, or has no valid configuration.
    """
    candidate = store.read_artifact(visibility, ["viewpoint_candidate"])["viewpoint_candidate"]
    selected = store.read_artifact(selection, ["selected_index"])["selected_index"]
    ids = np.asarray(candidate[selected], np.int64)  # (k,) candidate index per selected viewpoint
    r = store.read_artifact(reach, ["candidate", "q", "reason", "config_roll_deg", "config_turn_deg"])
    row = np.searchsorted(r["candidate"], ids)
    if np.any(row >= r["candidate"].size) or np.any(r["candidate"][np.minimum(row, r["candidate"].size - 1)] != ids):
        raise RuntimeError("a selected viewpoint is not in the reach artifact (reach and visibility disagree)")
    valid = r["reason"][row] == REASON_VALID  # (k, c)
    if not valid.any(axis=1).all():
        raise RuntimeError("a selected viewpoint has no valid configuration: selection must see reachable candidates only")
    q = r["q"][row]
    if cell.turntable is not None:
        turn = np.broadcast_to(np.radians(r["config_turn_deg"])[None, :, None], q.shape[:2] + (1,))
        q = np.concatenate([q, turn], axis=2)
    configs = np.where(valid[..., None], q, 0.0)
    return ids, r, configs, valid


def _home_q(config: RobotConfig, turntable: bool) -> np.ndarray | None:
    """(d,) rad: the home configuration (table angle 0 with a turntable); None when the cell has none."""
    if config.home_joints_deg is None:
        return None
    home = np.radians(np.asarray(config.home_joints_deg, float))
    return np.r_[home, 0.0] if turntable else home


def _plan_and_recheck(cell, config: RobotConfig, configs: np.ndarray, valid: np.ndarray, ids: np.ndarray,
                      order0: np.ndarray, home: np.ndarray | None):
    """`plan_robot_tour`, then every exported leg re-checked; (tour, recheck (l,) bool, plan s, stopwatch)."""
    t0 = time.perf_counter()
    with Stopwatch() as sw:
        rt = plan_robot_tour(
            cell, configs, valid, ids, cartesian_order=order0, home=home, closed=config.closed_tour,
            dwell_s=config.dwell_s, retract_mm=config.retract_mm, seed=config.planner_seed,
            iterations=config.planner_iterations,
        )
        plan_seconds = time.perf_counter() - t0
        # every exported leg re-checked with the one MotionValidator at the stated resolution
        recheck = np.ones(len(rt.legs), bool)
        for li, leg in enumerate(rt.legs):
            wp = np.asarray(leg.waypoints, float)
            recheck[li] = all(motion_valid(cell, a, b)[0] for a, b in zip(wp[:-1], wp[1:]))
    return rt, recheck, plan_seconds, sw


def _leg_status(cell, rt, recheck: np.ndarray) -> tuple[np.ndarray, int]:
    """(l,) uint8 `LEG_STATUS_CODES` of the legs and how many could not be planned (logged).

    Raises
    ------
    RuntimeError
        A leg was planned but fails the motion re-check.
    """
    status = np.asarray([LEG_STATUS_CODES[leg.status] for leg in rt.legs], np.uint8)
    bad = np.flatnonzero(~recheck & (status != LEG_STATUS_CODES["failed"]))
    if bad.size:
        raise RuntimeError(f"legs {bad.tolist()} were planned but fail the motion re-check at {cell.resolution_deg} deg")
    unplannable = int((status == LEG_STATUS_CODES["failed"]).sum())
    if unplannable:
        run_logger().warning("%d legs could not be planned collision-free (reported in robot_program.json)", unplannable)
    return status, unplannable


def _tour_summary(config: RobotConfig, cell, rt, k: int, recheck: np.ndarray, unplannable: int,
                  plan_seconds: float) -> dict:
    """The ``robot_tour`` figures (its attrs and the reference's ``meta``)."""
    return {
        "model": config.model,
        "stops": int(k),
        "cycle_time_s": float(rt.chosen.cycle_time_s),
        "motion_time_s": float(rt.chosen.motion_time_s),
        "dwell_s": float(rt.chosen.dwell_time_s),
        "replanned_legs": int(sum(leg.replanned for leg in rt.legs)),
        "unplannable_legs": unplannable,
        "legs": len(rt.legs),
        "recheck_failed_legs": int((~recheck).sum()),
        "resolution_deg": float(cell.resolution_deg),
        "cartesian_greedy_cycle_time_s": float(rt.greedy.cycle_time_s),
        "cartesian_dp_cycle_time_s": float(rt.dp.cycle_time_s),
        "joint_space_estimate_cycle_time_s": float(rt.joint_space.cycle_time_s),
        "ordering_seconds": float(plan_seconds),
    }


def _tour_arrays(config: RobotConfig, rt, r: dict, k: int, d: int, status: np.ndarray,
                 recheck: np.ndarray) -> dict[str, np.ndarray]:
    """The ``robot_tour`` arrays: stops, rolls per viewpoint, waypoints of every leg joined, export bytes."""
    # roll (and table angle) per selected viewpoint, selection order
    roll = np.zeros(k)
    turn_deg = np.zeros(k)
    roll[rt.chosen.order] = r["config_roll_deg"][rt.chosen.config_index]
    turn_deg[rt.chosen.order] = r["config_turn_deg"][rt.chosen.config_index]
    program = rt.program
    script = ""
    if program["robot"]["family"] == "ur":
        script = program_urscript(program, trigger_line=config.trigger_line, trigger_reset_line=config.trigger_reset_line,
                                  dwell_s=config.dwell_s)
    wps = [np.asarray(leg.waypoints, float).reshape(-1, d) for leg in rt.legs]
    times = [np.r_[0.0, np.cumsum(leg.segment_time_s)] for leg in rt.legs]
    indptr = np.r_[0, np.cumsum([w.shape[0] for w in wps])].astype(np.int64)
    return {
        "order": np.asarray(rt.chosen.order, np.int64), "config_index": np.asarray(rt.chosen.config_index, np.int64),
        "viewpoint_id": np.asarray(rt.viewpoint_ids, np.int64), "stop_q": np.asarray(rt.stops_q, float).reshape(-1, d),
        "roll_deg": roll, "turn_deg": turn_deg,
        "waypoints": np.concatenate(wps) if wps else np.zeros((0, d)), "waypoint_indptr": indptr,
        "waypoint_time_s": np.concatenate(times) if times else np.zeros(0),
        "leg_time_s": np.asarray([leg.time_s for leg in rt.legs], float), "leg_status": status,
        "leg_recheck_ok": recheck, "trace_cycle_time_s": np.asarray(rt.chosen.trace_cycle_time_s, float),
        "program_json": _bytes(program_json(program)), "program_csv": _bytes(program_csv(program)),
        "program_script": _bytes(script),
    }


@stage_task("robot_tour")
def robot_tour_task(
    run_dir: str, part: dict, visibility: dict, selection: dict, tour: dict, reach: dict, robot: dict
) -> dict:
    """Joint-space tour of the selected viewpoints, every leg planned and re-checked, and the exports.

    Arrays (n stops in visiting order, k = n selected viewpoints, l legs, w waypoints):
    ``order`` (n,) (indices into the selection), ``config_index`` (n,) (column of the
    ``reach`` artifact), ``viewpoint_id`` (n,), ``stop_q`` (n, d) rad (d = 7 with a
    turntable, last axis the table in rad), ``roll_deg`` and ``turn_deg`` (k,) per selected
    viewpoint in selection order, ``waypoints`` (w, d) rad of every leg joined,
    ``waypoint_indptr`` (l + 1,), ``waypoint_time_s`` (w,) from each leg's start,
    ``leg_time_s`` (l,), ``leg_status`` (l,) uint8 (`LEG_STATUS_CODES`), ``leg_recheck_ok``
    (l,) bool (the exported waypoints' segments pass ``motion_valid`` at the cell's
    resolution), ``trace_cycle_time_s``, and the export bytes ``program_json``,
    ``program_csv``, ``program_script`` (empty for non-UR arms).
    """
    config = RobotConfig(**robot)
    cell = cell_for(part, robot)
    ids, r, configs, valid = _selected_configs(cell, visibility, selection, reach)
    k = ids.size
    order0 = camera_stops(store.read_artifact(tour, ["order"])["order"], k)
    home = _home_q(config, cell.turntable is not None)
    rt, recheck, plan_seconds, sw = _plan_and_recheck(cell, config, configs, valid, ids, order0, home)
    status, unplannable = _leg_status(cell, rt, recheck)
    summary = _tour_summary(config, cell, rt, k, recheck, unplannable, plan_seconds)
    arrays = _tour_arrays(config, rt, r, k, configs.shape[2], status, recheck)
    ref = store.write_artifact(
        run_dir, "robot_tour", current_key(), arrays,
        attrs={**summary, "leg_details": [leg.detail for leg in rt.legs if leg.status != "direct"], **sw.attrs()},
    )
    ref["meta"] = summary
    return ref
