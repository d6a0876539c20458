"""Tasks: the robot in the loop - reach of every valid candidate, and the joint-space tour.

``reach`` runs before selection on the artifact that stands for the candidates' validity
(after the top-up): `viewplan.robot.reach.compute_reach` for every valid candidate, every
roll about the optical axis the field of view allows and every IK branch (and turntable
angle).  `tasks.visibility.assemble_visibility_task` then drops the unreachable rows, so
every selection method sees reachable viewpoints only.

``robot_tour`` runs after the Cartesian tour: `viewplan.robot.pipeline.plan_robot_tour`
with the selected stops' configurations (the Cartesian order seeds the ``cartesian_nearest`` and ``cartesian_dp`` tours and the
``joint_space`` search), every exported leg re-checked with
`viewplan.robot.collision.motion_valid` at the cell's resolution, and the bytes of
``robot_program.json``, ``program.script`` (UR arms) and ``robot_program.csv``, which
`tasks.export.export_files_task` writes into the run folder.  Its ``roll_deg`` array (one
per selected viewpoint, selection order) is what masks and tool path rotate the camera by.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np

from tasks import store
from tasks._cell import cell_for
from tasks._io import Stopwatch, load_column_faces, load_mesh, load_scene
from tasks.coverage_samples import read_units
from tasks.visibility import chunk_stream
from tasks._prefect import current_key, run_logger, stage_task
from viewplan.constants import REASON_NAMES, REASON_VALID, ROBOT_REASON_NAMES
from viewplan.errors import InputError
from viewplan.robot.collision import motion_valid, state_valid
from viewplan.robot.config import RobotConfig
from viewplan.robot.pipeline import plan_robot_tour
from viewplan.robot.post import convention_for
from viewplan.robot.post.conventions import urdf_home_deg
from viewplan.robot.program import program_csv, program_json, program_urscript
from viewplan.robot.sheet import render_setup_sheet
from viewplan.robot.reach import compute_reach, reach_summary, rolls_for_fov, tool_free_of_part
from viewplan.ordering.stops import camera_stops

__all__ = ["reach_task", "reach_topup_task", "robot_tour_task", "finish_tour", "rolls_of", "robot_rolls", "LEG_STATUS_CODES", "cell_for"]

#: leg status -> uint8 code stored in the ``robot_tour`` artifact
LEG_STATUS_CODES = {"direct": 0, "retract": 1, "rrt": 2, "failed": 3}

def rolls_of(config: RobotConfig, fov_h_deg: float, fov_v_deg: float) -> tuple[float, ...]:
    """The rolls about the optical axis the configuration allows for this field of view (deg)."""
    return rolls_for_fov(fov_h_deg, fov_v_deg) if config.rolls == "auto" else (0.0,)


def _reach_arrays(reach, valid_index: np.ndarray) -> dict[str, np.ndarray]:
    """The ``reach`` artifact's per-row arrays of a `ReachResult` for candidates ``valid_index``."""
    return {"candidate": valid_index, "q": reach.q, "reason": reach.reason, "manipulability": reach.manipulability,
            "best_reason": reach.best_reason, "valid_count": reach.valid_count.astype(np.int64),
            "reachable": reach.reachable, "config_roll_deg": reach.config_roll_deg,
            "config_turn_deg": reach.config_turn_deg, "config_branch": reach.config_branch}


_ROW_ARRAYS = ("candidate", "q", "reason", "manipulability", "best_reason", "valid_count", "reachable", "tool_part_free")


def _joined(previous: dict, new: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], float]:
    """A previous reach artifact's rows followed by ``new``'s (same configurations); and its seconds."""
    old = store.read_artifact(previous, list(_ROW_ARRAYS) + ["config_roll_deg", "config_turn_deg", "config_branch"])
    for name in ("config_roll_deg", "config_turn_deg", "config_branch"):
        if not np.array_equal(old[name], new[name]):
            raise RuntimeError(f"reach rows disagree on {name}: the previous reach ran another cell")
    joined = {**new, **{name: np.concatenate([old[name], new[name]]) for name in _ROW_ARRAYS}}
    return joined, float(store.read_attrs(previous)["attrs"].get("reach_seconds", 0.0))


@stage_task("reach")
def reach_task(
    run_dir: str, part: dict, poses: dict, validity: dict, robot: dict, fov_h_deg: float, fov_v_deg: float,
    previous: dict | None = None,
) -> dict:
    """Every IK configuration of every valid candidate, with its reason code.

    Rows are valid viewpoints (the order of ``validity``'s ``valid_index``, i.e. of the
    visibility chunks' rows), c = turntable angles x rolls x 8 configurations.  Arrays:
    ``candidate`` (p,) int64 (candidate index = row of ``poses``), ``q`` (p, c, d) rad (d: the arm's joints)
    (NaN where a branch has no solution), ``reason`` (p, c) uint8 (``viewplan.constants``
    0 valid, 4 unreachable, 5 joint_limits, 6 singular, 7 arm_collides, 8 tool_collides),
    ``manipulability`` (p, c), ``best_reason`` (p,) uint8, ``valid_count`` (p,) int64,
    ``reachable`` (p,) bool, ``config_roll_deg``, ``config_turn_deg`` (c,) deg,
    ``config_branch`` (c,) int64, ``tool_part_free`` (p,) bool (the camera body clears the part
    itself at some roll: `tool_free_of_part`), and ``candidate_reason`` (s,) uint8 for every candidate:
    the validity stage's reason, or the reach stage's best reason for a valid but
    unreachable one (what the diagnosis and the recording colour by).

    With ``previous`` (the reach of the first rows of the same valid viewpoints, before the
    arm's alternatives were added, `reach_topup_task`) only the rows after it are computed
    and the two are joined.
    """
    config = RobotConfig(**robot)
    if config.model == "none":
        raise ValueError("reach_task needs robot.model other than 'none'")
    cell = cell_for(part, robot)
    v = store.read_artifact(validity, ["reason", "valid_index"])
    valid_index = np.asarray(v["valid_index"], np.int64)
    done = 0 if previous is None else int(store.read_attrs(previous)["attrs"]["candidates"])
    T_part_cam = store.read_artifact(poses, ["poses"])["poses"][valid_index[done:]]
    rolls = rolls_of(config, fov_h_deg, fov_v_deg)
    with Stopwatch() as sw:
        reach = compute_reach(cell, T_part_cam, rolls)
        part_free = tool_free_of_part(cell, T_part_cam, rolls)
    arrays = {**_reach_arrays(reach, valid_index[done:]), "tool_part_free": part_free}
    seconds = sw.seconds
    if previous is not None:
        arrays, before = _joined(previous, arrays)
        seconds += before
    summary = reach_summary(SimpleNamespace(best_reason=arrays["best_reason"], reason=arrays["reason"],
                                            reachable=arrays["reachable"]))
    candidate_reason = np.asarray(v["reason"], np.uint8).copy()
    candidate_reason[valid_index] = arrays["best_reason"]
    run_logger().info(
        "reach (%s): %d of %d valid candidates reachable (%.1f %%), %s; %.2f s",
        config.model, summary["reachable"], summary["candidates"], 100 * summary["reachable_fraction"],
        ", ".join(f"{k} {n}" for k, n in summary["by_reason"].items() if k != "valid" and n), sw.seconds,
    )
    ref = store.write_artifact(
        run_dir, "reach", current_key(), {**arrays, "candidate_reason": candidate_reason},
        attrs={**summary, "model": config.model, "rolls_deg": list(rolls),
               "reason_names": {str(k): n for k, n in ROBOT_REASON_NAMES.items()},
               "T_base_part": cell.T_base_part.tolist(), "reach_seconds": seconds, "rows_computed": int(reach.q.shape[0]),
               **sw.attrs()},
    )
    ref["meta"] = {"reachable": summary["reachable"], "candidates": summary["candidates"]}
    return ref


def _lost_units(chunks: list[dict], reachable: np.ndarray, units: int) -> np.ndarray:
    """(u,) bool: units some valid viewpoint measures but no reachable one (rows in valid-viewpoint order)."""
    seen = np.zeros(units, np.int64)
    reached = np.zeros(units, np.int64)
    start = 0
    for indptr, indices in chunk_stream(chunks)():
        rows = indptr.size - 1
        row_ok = np.repeat(reachable[start : start + rows], np.diff(indptr))
        start += rows
        seen += np.bincount(indices, minlength=units)
        reached += np.bincount(indices[row_ok], minlength=units)
    if start != reachable.size:
        raise RuntimeError(f"chunks hold {start} viewpoints, reach {reachable.size}")
    return (seen > 0) & (reached == 0)


@stage_task("reach_topup")
def reach_topup_task(
    run_dir: str, part: dict, seeds: dict, poses: dict, validity: dict, chunks: list[dict], reach: dict, robot: dict,
    camera: dict,
    tilt: dict, spacing_mm: float, seed: int, units: dict | None = None,
) -> dict:
    """Candidates the arm can take, aimed at points the plan without the arm measures and no reachable one does.

    `viewplan.robot.alternatives.arm_alternatives` on those points (faces, or with ``units``
    coverage samples) thinned to ``spacing_mm``: per point the first pose, by standoff
    (inside the depth of view), tilt (``tilt``: ``tilt_deg``, ``rings``, ``azimuths``, within
    the glance limit) and azimuth, that passes the validity tests and that the arm takes;
    where none does, the first valid one whose camera body is free (it counts towards the
    tool-limited bound only).  The artifact holds every candidate, the given ones first,
    in the layouts of the seeds, poses and validity artifacts (``seed_index``,
    ``seed_point``, ``poses``, ``reason``, ``valid_index``, ``tilted``), plus
    ``arm_alternative`` (n,) bool; it stands for all three downstream.  Its first
    ``valid_initial`` valid viewpoints are the rows already cast and reached.
    """
    from viewplan.coverage.candidate_points import thin_points
    from viewplan.robot.alternatives import arm_alternatives, dov_standoffs

    config = RobotConfig(**robot)
    mesh, scene = load_mesh(part), load_scene(part)
    c = {**store.read_artifact(seeds, ["seed_index", "seed_point"]), **store.read_artifact(poses, ["poses"]),
         **store.read_artifact(validity, ["reason", "valid_index"])}
    tilted = store.read_artifact(validity, ["tilted"])["tilted"] if "tilted" in store.array_names(validity) else None
    reachable = store.read_artifact(reach, ["reachable"])["reachable"]
    u = read_units(part, units, mesh)
    with Stopwatch() as sw:
        lost = _lost_units(chunks, reachable, u["face"].size)
        idx = np.flatnonzero(lost)
        idx = idx[thin_points(u["point"][idx], spacing_mm, seed=seed)] if idx.size else idx
        alt = arm_alternatives(
            cell_for(part, robot), scene, mesh, u["point"][idx], u["normal"][idx], u["face"][idx],
            rolls_deg=rolls_of(config, camera["fov_h_deg"], camera["fov_v_deg"]),
            standoffs_mm=dov_standoffs(camera["scan_distance_mm"], camera["dov_min_mm"], camera["dov_max_mm"]),
            sphere_radius_mm=camera["sphere_radius_mm"], tilt_deg=float(tilt.get("tilt_deg", 0.0)),
            glance_max_deg=camera["glance_max_deg"], rings=int(tilt.get("rings", 1)),
            azimuths=int(tilt.get("azimuths", 1)), seed=seed,
        )
    first, n = int(c["seed_index"].size), int(alt.owner.size)
    owner = idx[alt.owner]
    arrays = {
        "seed_index": np.concatenate([c["seed_index"], u["face"][owner]]).astype(np.int64),
        "seed_point": np.concatenate([c["seed_point"], u["point"][owner]]).reshape(-1, 3),
        "poses": np.concatenate([c["poses"], alt.poses]).reshape(-1, 4, 4),
        "reason": np.concatenate([c["reason"], np.full(n, REASON_VALID, np.uint8)]).astype(np.uint8),
        "valid_index": np.concatenate([c["valid_index"], first + np.arange(n)]).astype(np.int64),
        "tilted": np.concatenate([np.zeros(first, bool) if tilted is None else tilted, alt.tilt_deg > 0]),
        "arm_alternative": np.r_[np.zeros(first, bool), np.ones(n, bool)],
    }
    area = np.asarray(u["area"], np.float64)
    counts = {REASON_NAMES[code]: int((arrays["reason"] == code).sum()) for code in REASON_NAMES}
    figures = {"counts": counts, "lost_units": int(lost.sum()), "lost_area_mm2": float(area[lost].sum()), "points": alt.points,
               "tried": alt.tried, "valid": alt.valid, "reached": alt.reached, "tool_free": alt.tool_free}
    run_logger().info(
        "arm alternatives: %d units (%.1f mm^2) measured without the arm but by no reachable candidate; %d points, "
        "%d served by a reachable pose, %d by a free camera body only (%d poses tried); %.2f s",
        figures["lost_units"], figures["lost_area_mm2"], alt.points, alt.reached, alt.tool_free, alt.tried, sw.seconds,
    )
    ref = store.write_artifact(
        run_dir, "reach_topup", current_key(), arrays, inputs={"chunks": "".join(ch["hash"] for ch in chunks)},
        attrs={**figures, "count": int(arrays["seed_index"].size), "valid_initial": int(c["valid_index"].size),
               "spacing_mm": float(spacing_mm), **sw.attrs()},
        chunks={"poses": (4096, 4, 4)},
    )
    ref["meta"] = {"valid": int(arrays["valid_index"].size), "valid_initial": int(c["valid_index"].size),
                   "reached": alt.reached, "tool_free": alt.tool_free}
    return ref


def robot_rolls(robot_tour: dict) -> np.ndarray:
    """(k,) deg: the roll about the optical axis chosen for each selected viewpoint (selection order)."""
    return store.read_artifact(robot_tour, ["roll_deg"])["roll_deg"]


def _bytes(text: str) -> np.ndarray:
    return np.frombuffer(text.encode(), dtype=np.uint8)


def _bytes_of(data: bytes) -> np.ndarray:
    return np.frombuffer(data, dtype=np.uint8)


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


def _home_q(config: RobotConfig, cell) -> np.ndarray:
    """(d,) rad: the home configuration in planner joints (table angle 0 with a turntable), checked.

    ``robot.home_joints_deg`` is in the controller's convention (FANUC's J3 against the
    horizontal); without it the model's default (:mod:`viewplan.robot.post.conventions`).

    Raises
    ------
    InputError
        Home is outside the joint limits or collides in this cell (the program's first checked
        leg starts there).
    """
    urdf_home = (urdf_home_deg(cell.model.q_min_rad, cell.model.q_max_rad)
                 if config.model == "urdf" and cell.model.family != "ur" else None)
    conv = convention_for(config.model, cell.model.family, getattr(cell.model, "joint_names", None) or None, urdf_home)
    deg = conv.home_deg if config.home_joints_deg is None else config.home_joints_deg
    home = conv.from_controller_deg(np.asarray(deg, float))
    q = np.r_[home, 0.0] if cell.turntable is not None else home
    lo, hi = np.asarray(cell.model.q_min_rad), np.asarray(cell.model.q_max_rad)
    what = "robot.home_joints_deg" if config.home_joints_deg is not None else f"the default home of {config.model}"
    if np.any(home < lo - 1e-9) or np.any(home > hi + 1e-9):
        raise InputError(f"{what} {tuple(float(x) for x in deg)} deg is outside the joint limits; set robot.home_joints_deg")
    if not bool(np.asarray(state_valid(cell, q[None]))[0]):
        raise InputError(f"{what} {tuple(float(x) for x in deg)} deg collides in this cell (part, table or keep-out "
                         "boxes); set robot.home_joints_deg to a free configuration")
    return q


def _plan_and_recheck(cell, config: RobotConfig, configs: np.ndarray, valid: np.ndarray, ids: np.ndarray,
                      order0: np.ndarray, home: np.ndarray | None, setup_index: int = 1):
    """`plan_robot_tour`, then every exported leg re-checked; (tour, recheck (l,) bool, plan s, stopwatch)."""
    t0 = time.perf_counter()
    setup = {"setup_index": int(setup_index), "part_anchor": config.part_anchor}
    with Stopwatch() as sw:
        rt = plan_robot_tour(
            cell, configs, valid, ids, cartesian_order=order0, home=home, closed=config.closed_tour,
            dwell_s=config.dwell_s, retract_mm=config.retract_mm, seed=config.planner_seed,
            iterations=config.planner_iterations, setup=setup,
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
        halt = rt.program.get("halted_before_leg") or {}
        run_logger().warning(
            "%d legs could not be planned collision-free: the program halts before leg %s (a blocking popup, then "
            "halt; stops after it are not measured)", unplannable, halt.get("leg"),
        )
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
        "cartesian_nearest_cycle_time_s": float(rt.cartesian_nearest.cycle_time_s),
        "cartesian_dp_cycle_time_s": float(rt.cartesian_dp.cycle_time_s),
        "joint_space_estimate_cycle_time_s": float(rt.joint_space.cycle_time_s),
        "ordering_seconds": float(plan_seconds),
        "halted_before_leg": rt.program.get("halted_before_leg"),
        "T_base_part": np.asarray(cell.T_base_part, float).tolist(),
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
    order0 = camera_stops(store.read_artifact(tour, ["order"])["order"], ids.size)
    selected = store.read_artifact(selection, ["selected_index"])["selected_index"]
    faces = load_column_faces(visibility, np.asarray(selected, np.int64))
    vis = store.read_attrs(visibility)["attrs"]
    covered = np.zeros(int(vis["faces"]), bool)
    for f in faces:
        covered[f] = True
    # what the first setup adds: the measurable area less what the selection leaves (a partial cover)
    measured = float(vis["measurable_area_mm2"]) - float(store.read_attrs(selection)["attrs"].get("missing_area_mm2", 0.0))
    return finish_tour(run_dir, cell, config, ids, r, configs, valid, order0, setup_index=1, covered_faces=covered,
                       added_area_mm2=measured)


def finish_tour(run_dir: str, cell, config: RobotConfig, ids: np.ndarray, r: dict, configs: np.ndarray,
                valid: np.ndarray, order0: np.ndarray, *, setup_index: int, covered_faces: np.ndarray,
                previous_T_base_part: np.ndarray | None = None, added_faces: np.ndarray | None = None,
                added_area_mm2: float | None = None) -> dict:
    """Plan, re-check and export one setup's tour; write the ``robot_tour`` artifact (see `robot_tour_task`).

    Parameters
    ----------
    ids : (k,) int64, candidate index per viewpoint; r : ``config_roll_deg``, ``config_turn_deg`` (c,) deg
    configs : (k, c, d) rad; valid : (k, c) bool; order0 : (k,) int, the order that seeds the search
    setup_index : int, 1-based; covered_faces : (f,) bool, what this setup's viewpoints measure (its sheet)
    previous_T_base_part : (4, 4) mm, the previous setup's placement (None: the first setup, turned over from
        the model's orientation); added_faces : (f,) bool, what no earlier setup measures (None: all it
        measures); added_area_mm2 : the area it adds (None: that of the added faces); all three for the sheet
    """
    k = ids.size
    axes = cell.model.dof + (1 if cell.turntable is not None else 0)
    if configs.shape[2] != axes:
        raise RuntimeError(f"configurations have {configs.shape[2]} axes; the cell needs {axes} (the turntable's angle last)")
    home = _home_q(config, cell)
    rt, recheck, plan_seconds, sw = _plan_and_recheck(cell, config, configs, valid, ids, order0, home, setup_index)
    status, unplannable = _leg_status(cell, rt, recheck)
    summary = {**_tour_summary(config, cell, rt, k, recheck, unplannable, plan_seconds), "setup": int(setup_index)}
    arrays = _tour_arrays(config, rt, r, k, configs.shape[2], status, recheck)
    stops = np.asarray([s["camera_pose_base_mm"] for s in rt.program["stops"]], float).reshape(-1, 4, 4)[:, :3, 3]
    sheet = render_setup_sheet(
        cell, covered_faces, title=f"setup {setup_index}: {k} viewpoints", stop_positions_base_mm=stops,
        previous_T_base_part=previous_T_base_part, added_faces=added_faces, added_area_mm2=added_area_mm2,
        previous_label=None if previous_T_base_part is None else f"as it lay in setup {setup_index - 1}")
    arrays["setup_sheet_png"] = _bytes_of(sheet)
    ref = store.write_artifact(
        run_dir, "robot_tour", current_key(), arrays,
        attrs={**summary, "leg_details": [leg.detail for leg in rt.legs if leg.status != "direct"], **sw.attrs()},
    )
    ref["meta"] = summary
    return ref
