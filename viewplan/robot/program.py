"""Exports of a robot tour: ``robot_program.json`` (with its JSON Schema), URScript, CSV.

``robot_program.json`` (``PROGRAM_SCHEMA``, ``schema_version`` "2.0"): the part's pose in
the arm's base frame for this setup, ``T_base_part_mm`` (4x4 row-major, mm, at turntable
angle 0), and ``setup``: ``index`` (1-based, the order the operator clamps the part in),
``part_rpy_deg`` (roll-pitch-yaw of the part about its anchor, deg, as
:func:`viewplan.robot.config.pose_from_xyz_rpy`), ``part_position_mm`` (where the anchor
sits in the base frame) and ``part_anchor`` (what is placed: the bottom centre of the
part's bounding box after rotation, or the part frame's origin); per stop in visiting
order the viewpoint id, ``joints_rad`` (controller joint angles), ``turntable_deg`` (null
without a turntable), ``flange_pose_base_mm`` and ``camera_pose_base_mm`` (4x4 row-major
lists, translation mm, in the arm's base frame), ``reached`` (false for a stop after the
program halts), and ``leg``: the motion that arrives at this stop (null for the first
stop of a tour without home) with its ``status`` (direct/retract/rrt/failed),
``executable`` (false for a failed leg and every leg after it: the program halts before
the first failed leg), ``waypoints_rad`` (both ends included; of a failed leg they are
the motion that collides, for diagnosis, never a move), ``waypoint_times_s`` (from the
leg's start) and ``leg_time_s``; then ``closing_leg`` (back to the first stop or home),
``halted_before_leg`` (null, or the first leg that could not be planned collision-free:
``leg`` its index in execution order, ``to_stop`` the stop it would arrive at (null for
the closing leg), ``viewpoint_id``, ``detail``, ``stops_reached`` the stops the program
measures before it halts) and ``totals`` (motion, dwell, cycle time as planned, replanned
and unplannable legs).  Schema 2.0 adds ``T_base_part_mm``, ``setup``,
``halted_before_leg``, ``reached`` and ``executable`` to 1.0; ``robot.T_base_part_mm``
stays (the same matrix).

``program.script`` (UR arms) and the other controllers' programs are written from this
document by :mod:`viewplan.robot.post` (one post-processor interface, one module per
language): a blocking message naming the setup, the slow move of unknown start to home, one
joint move per waypoint with exact stops, the trigger and dwell at every stop, and at the
first leg that could not be planned collision-free a blocking message and a halt with nothing
after it.  (Halting is safer than splitting the program there: a second program would start
with a motion from wherever the operator left the arm, unchecked.)

``robot_program.csv``: one row per waypoint: ``leg, waypoint, stop, viewpoint_id, time_s,
q1..q6 (rad; q1..q7 for a seven-axis arm), turntable_deg, action`` (``move``); at the first failed leg one row with
``action`` ``halt``, the leg, its target stop and viewpoint and no joints, and no rows
after it.
"""

from __future__ import annotations

import json
import math
from typing import Iterator

import numpy as np

from viewplan.robot import kinematics as kin
from viewplan.robot.collision import Cell, T_base_part_at
from viewplan.robot.motion import LegPlan, axis_limits
from viewplan.robot.post import PostOptions, write_format
from viewplan.robot.post.base import arm_axes

__all__ = ["PROGRAM_SCHEMA_VERSION", "PROGRAM_SCHEMA", "csv_header", "build_program", "program_json", "program_urscript", "program_csv",
           "setup_from_pose"]

PROGRAM_SCHEMA_VERSION = "2.0"

_matrix = {"type": "array", "minItems": 4, "maxItems": 4, "items": {"type": "array", "minItems": 4, "maxItems": 4, "items": {"type": "number"}}}
_joints = {"type": "array", "minItems": 6, "maxItems": 8, "items": {"type": "number"}}
_vec3 = {"type": "array", "minItems": 3, "maxItems": 3, "items": {"type": "number"}}
_leg = {
    "type": "object",
    "required": ["status", "executable", "waypoints_rad", "waypoint_times_s", "leg_time_s"],
    "additionalProperties": False,
    "properties": {
        "status": {"enum": ["direct", "retract", "rrt", "failed"]},
        "executable": {"type": "boolean"},
        "detail": {"type": "string"},
        "waypoints_rad": {"type": "array", "minItems": 2, "items": _joints},
        "waypoint_times_s": {"type": "array", "minItems": 2, "items": {"type": "number", "minimum": 0}},
        "leg_time_s": {"type": "number", "minimum": 0},
    },
}
_setup = {
    "type": "object",
    "required": ["index", "part_rpy_deg", "part_position_mm", "part_anchor"],
    "additionalProperties": False,
    "properties": {
        "index": {"type": "integer", "minimum": 1},
        "part_rpy_deg": _vec3,
        "part_position_mm": _vec3,
        "part_anchor": {"enum": ["bbox_bottom_center", "origin"]},
    },
}
_halt = {
    "type": "object",
    "required": ["leg", "to_stop", "viewpoint_id", "detail", "stops_reached"],
    "additionalProperties": False,
    "properties": {
        "leg": {"type": "integer", "minimum": 0},
        "to_stop": {"type": ["integer", "null"], "minimum": 0},
        "viewpoint_id": {"type": ["integer", "null"]},
        "detail": {"type": "string"},
        "stops_reached": {"type": "integer", "minimum": 0},
    },
}
PROGRAM_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "viewplan robot program",
    "type": "object",
    "required": ["schema_version", "robot", "T_base_part_mm", "setup", "stops", "closing_leg", "halted_before_leg", "totals"],
    "additionalProperties": False,
    "properties": {
        "schema_version": {"const": PROGRAM_SCHEMA_VERSION},
        "robot": {
            "type": "object",
            "required": ["model", "family", "v_max_rad_s", "a_max_rad_s2", "T_base_part_mm", "T_flange_cam_mm"],
            "properties": {
                "model": {"type": "string"},
                "family": {"enum": ["ur", "opw", "chain"]},
                "joint_names": {"type": "array", "items": {"type": "string"}, "minItems": 6, "maxItems": 7},
                "v_max_rad_s": {"type": "array", "items": {"type": "number", "exclusiveMinimum": 0}},
                "a_max_rad_s2": {"type": "array", "items": {"type": "number", "exclusiveMinimum": 0}},
                "T_base_part_mm": _matrix,
                "T_flange_cam_mm": _matrix,
                "home_joints_rad": {"oneOf": [{"type": "null"}, _joints]},
                "closed": {"type": "boolean"},
                "turntable": {"type": ["object", "null"]},
            },
        },
        "T_base_part_mm": _matrix,
        "setup": _setup,
        "stops": {
            "type": "array",
            "items": {
                "type": "object",
                "required": ["stop", "viewpoint_id", "joints_rad", "turntable_deg", "flange_pose_base_mm", "camera_pose_base_mm",
                             "reached", "leg"],
                "additionalProperties": False,
                "properties": {
                    "stop": {"type": "integer", "minimum": 0},
                    "viewpoint_id": {"type": "integer"},
                    "joints_rad": {"type": "array", "minItems": 6, "maxItems": 7, "items": {"type": "number"}},
                    "turntable_deg": {"type": ["number", "null"]},
                    "flange_pose_base_mm": _matrix,
                    "camera_pose_base_mm": _matrix,
                    "reached": {"type": "boolean"},
                    "leg": {"oneOf": [{"type": "null"}, _leg]},
                },
            },
        },
        "closing_leg": {"oneOf": [{"type": "null"}, _leg]},
        "halted_before_leg": {"oneOf": [{"type": "null"}, _halt]},
        "totals": {
            "type": "object",
            "required": ["stops", "motion_time_s", "dwell_time_s", "cycle_time_s", "replanned_legs", "unplannable_legs"],
            "properties": {
                "stops": {"type": "integer", "minimum": 0},
                "motion_time_s": {"type": "number", "minimum": 0},
                "dwell_time_s": {"type": "number", "minimum": 0},
                "cycle_time_s": {"type": "number", "minimum": 0},
                "replanned_legs": {"type": "integer", "minimum": 0},
                "unplannable_legs": {"type": "integer", "minimum": 0},
            },
        },
    },
}


def _f(x) -> float:
    return float(np.round(float(x), 12)) + 0.0  # + 0.0: no "-0.0" in the document


def _mat(T) -> list:
    return [[_f(v) for v in row] for row in np.asarray(T)]


def _leg_dict(leg: LegPlan, executable: bool) -> dict:
    times = np.concatenate([[0.0], np.cumsum(leg.segment_time_s)])
    return {
        "status": leg.status,
        "executable": bool(executable),
        "detail": leg.detail,
        "waypoints_rad": [[_f(v) for v in w] for w in leg.waypoints],
        "waypoint_times_s": [_f(t) for t in times],
        "leg_time_s": _f(leg.time_s),
    }


def _rpy_deg(R: np.ndarray) -> np.ndarray:
    """Roll-pitch-yaw (deg) of R = Rz(yaw) Ry(pitch) Rx(roll), the inverse of ``pose_from_xyz_rpy``."""
    roll = math.atan2(R[2, 1], R[2, 2])
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    yaw = math.atan2(R[1, 0], R[0, 0])
    return np.degrees([roll, pitch, yaw])


def setup_from_pose(cell: Cell, *, anchor: str = "bbox_bottom_center") -> tuple[np.ndarray, np.ndarray]:
    """The part's placement as the operator sets it, from the cell's ``T_base_part``.

    Parameters
    ----------
    cell : Cell (its ``T_base_part`` and part mesh, or bounding box without a mesh)
    anchor : "bbox_bottom_center" (the bottom centre of the part's bounding box in the base
        frame, what :class:`~viewplan.robot.config.RobotConfig` places by default) or "origin"

    Returns
    -------
    part_rpy_deg : (3,) float, deg
    part_position_mm : (3,) float, mm, the anchor in the base frame
    """
    T = np.asarray(cell.T_base_part, float)
    rpy = _rpy_deg(T[:3, :3])
    if anchor == "origin":
        return rpy, T[:3, 3].copy()
    if anchor != "bbox_bottom_center":
        raise ValueError(f"anchor must be 'bbox_bottom_center' or 'origin', got {anchor!r}")
    if cell.part_vertices_mm is not None and len(cell.part_vertices_mm):
        v = np.asarray(cell.part_vertices_mm, float)
    else:  # the bounding box's corners
        lo, hi = np.asarray(cell.part_min_mm, float), np.asarray(cell.part_max_mm, float)
        v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    pb = v @ T[:3, :3].T + T[:3, 3]  # (v, 3) mm, base frame
    lo, hi = pb.min(axis=0), pb.max(axis=0)
    return rpy, np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])


def _setup_block(cell: Cell, index: int, rpy, position, anchor: str) -> dict:
    if int(index) < 1:
        raise ValueError(f"setup_index is 1-based, got {index}")
    d_rpy, d_pos = setup_from_pose(cell, anchor=anchor)
    rpy = d_rpy if rpy is None else np.asarray(rpy, float)
    position = d_pos if position is None else np.asarray(position, float)
    if rpy.shape != (3,) or position.shape != (3,):
        raise ValueError(f"part_rpy_deg and part_position_mm must be (3,), got {rpy.shape} and {position.shape}")
    return {"index": int(index), "part_rpy_deg": [_f(x) for x in rpy], "part_position_mm": [_f(x) for x in position],
            "part_anchor": anchor}


def _halt_block(legs: list[LegPlan], ids: np.ndarray, offset: int, n: int) -> tuple[dict | None, int]:
    """The first failed leg (or None) and the index of the first leg not executed (len(legs) if none)."""
    first = next((li for li, leg in enumerate(legs) if leg.status == "failed"), None)
    if first is None:
        return None, len(legs)
    to_stop = first + 1 - offset
    to_stop = to_stop if to_stop < n else None  # the closing leg
    reached = to_stop if to_stop is not None else n
    halt = {"leg": int(first), "to_stop": None if to_stop is None else int(to_stop),
            "viewpoint_id": None if to_stop is None else int(ids[to_stop]), "detail": legs[first].detail,
            "stops_reached": int(reached)}
    return halt, first


def _stops(cell: Cell, ids: np.ndarray, stops_q: np.ndarray, legs: list[LegPlan], offset: int, first_halted: int) -> list:
    n, d = stops_q.shape
    arm = cell.model.dof
    T_base_flange = kin.fk(cell.model, stops_q[:, :arm]).copy()
    T_base_flange[:, :3, 3] *= 1000.0
    T_base_cam = T_base_flange @ cell.tool.T_flange_cam
    stops = []
    for k in range(n):
        li = k - 1 + offset
        stops.append(
            {
                "stop": k,
                "viewpoint_id": int(ids[k]),
                "joints_rad": [_f(x) for x in stops_q[k, :arm]],
                "turntable_deg": _f(math.degrees(stops_q[k, arm])) if d == arm + 1 else None,
                "flange_pose_base_mm": _mat(T_base_flange[k]),
                "camera_pose_base_mm": _mat(T_base_cam[k]),
                "reached": bool(li < first_halted),
                "leg": _leg_dict(legs[li], li < first_halted) if li >= 0 else None,
            }
        )
    return stops


def _robot_block(cell: Cell, d: int, home: np.ndarray | None, closed: bool) -> dict:
    _, _, v, a = axis_limits(cell, d)
    tt = cell.turntable
    return {
        "model": cell.model.name,
        "family": cell.model.family,
        **({"joint_names": list(cell.model.joint_names)} if getattr(cell.model, "joint_names", ()) else {}),
        "v_max_rad_s": [_f(x) for x in v],
        "a_max_rad_s2": [_f(x) for x in a],
        "T_base_part_mm": _mat(T_base_part_at(cell, None)),
        "T_flange_cam_mm": _mat(cell.tool.T_flange_cam),
        "home_joints_rad": None if home is None else [_f(x) for x in home],
        "closed": bool(closed),
        "turntable": None
        if tt is None
        else {"point_mm": list(tt.point_mm), "axis": list(tt.axis), "min_deg": tt.min_deg, "max_deg": tt.max_deg},
    }


def build_program(
    cell: Cell,
    viewpoint_ids: np.ndarray,
    stops_q: np.ndarray,
    legs: list[LegPlan],
    *,
    home: np.ndarray | None = None,
    closed: bool = True,
    dwell_s: float = 0.0,
    setup_index: int = 1,
    part_rpy_deg: np.ndarray | None = None,
    part_position_mm: np.ndarray | None = None,
    part_anchor: str = "bbox_bottom_center",
) -> dict:
    """The ``robot_program.json`` document of a planned tour (one setup of the part).

    Parameters
    ----------
    cell : Cell of this setup (its ``T_base_part`` is the part's pose in the program)
    viewpoint_ids : (n,) int, the viewpoint of each stop in visiting order
    stops_q : (n, d) float, rad (d = the arm's joints, one more with a turntable: its angle last)
    legs : list of LegPlan from :func:`viewplan.robot.motion.plan_legs` (same home / closed)
    home : (d,) float, rad, or None
    closed : bool, whether the tour returns to its start
    dwell_s : float, s, the stop at every viewpoint
    setup_index : int, 1-based, this setup's number
    part_rpy_deg, part_position_mm : (3,) float, deg and mm, the placement the operator sets
        (default: derived from ``cell.T_base_part`` by :func:`setup_from_pose`)
    part_anchor : "bbox_bottom_center" or "origin", what ``part_position_mm`` places

    Returns
    -------
    dict, valid against ``PROGRAM_SCHEMA``
    """
    stops_q = np.asarray(stops_q, float)
    n, d = stops_q.shape
    ids = np.asarray(viewpoint_ids, np.int64)
    if ids.shape != (n,):
        raise ValueError(f"viewpoint_ids must be ({n},), got {ids.shape}")
    expected = (n - 1) + (1 if home is not None else 0) + (1 if closed and (n > 1 or home is not None) else 0)
    if len(legs) != expected:
        raise ValueError(f"expected {expected} legs for {n} stops (home={home is not None}, closed={closed}), got {len(legs)}")
    offset = 1 if home is not None else 0
    halt, first_halted = _halt_block(legs, ids, offset, n)
    has_closing = closed and (n > 1 or home is not None)
    closing = _leg_dict(legs[-1], len(legs) - 1 < first_halted) if has_closing else None
    motion = float(sum(leg.time_s for leg in legs))
    dwell = float(dwell_s) * n
    return {
        "schema_version": PROGRAM_SCHEMA_VERSION,
        "robot": _robot_block(cell, d, home, closed),
        "T_base_part_mm": _mat(T_base_part_at(cell, None)),
        "setup": _setup_block(cell, setup_index, part_rpy_deg, part_position_mm, part_anchor),
        "stops": _stops(cell, ids, stops_q, legs, offset, first_halted),
        "closing_leg": closing,
        "halted_before_leg": halt,
        "totals": {
            "stops": n,
            "motion_time_s": _f(motion),
            "dwell_time_s": _f(dwell),
            "cycle_time_s": _f(motion + dwell),
            "replanned_legs": int(sum(leg.replanned for leg in legs)),
            "unplannable_legs": int(sum(leg.status == "failed" for leg in legs)),
        },
    }


def program_json(program: dict) -> str:
    """Deterministic JSON text (sorted keys, 2-space indent, trailing newline)."""
    return json.dumps(program, indent=2, sort_keys=True) + "\n"


def _legs_in_order(program: dict) -> Iterator[tuple[dict | None, int | None]]:
    """(leg dict, arriving stop index or None for the closing leg) in execution order.

    The leg is None for the first stop of a tour without home (the move there from wherever
    the arm is).
    """
    for s in program["stops"]:
        yield s["leg"], s["stop"]
    if program["closing_leg"] is not None:
        yield program["closing_leg"], None


def program_urscript(
    program: dict, *, trigger_line: str, trigger_reset_line: str = "", dwell_s: float = 0.0, name: str = "viewplan_program",
    part_name: str = "part", sheet: str = "setup_sheet.png",
) -> str:
    """URScript for a UR arm (:class:`viewplan.robot.post.urscript.URScriptPost`).

    A blocking popup naming the setup, the slow move to home, one movej per waypoint and the
    trigger at every stop; at the first leg whose status is "failed" a blocking error popup
    naming the leg and ``halt``: no motion is written after it.

    Raises ValueError for non-UR arms (other controllers: :mod:`viewplan.robot.post`).
    """
    options = PostOptions(name=name, part_name=part_name, sheet=sheet, dwell_s=dwell_s, trigger_line=trigger_line,
                          trigger_reset_line=trigger_reset_line)
    return write_format(program, "urscript", options)["program.script"]


CSV_HEADER = "leg,waypoint,stop,viewpoint_id,time_s,q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad,turntable_deg,action"


def csv_header(arm: int = 6) -> str:
    """The CSV program's header for an arm of ``arm`` joints (`CSV_HEADER` for six)."""
    qs = ",".join(f"q{i}_rad" for i in range(1, arm + 1))
    return f"leg,waypoint,stop,viewpoint_id,time_s,{qs},turntable_deg,action"


def program_csv(program: dict) -> str:
    """CSV of every joint waypoint up to the first failed leg (see the module docstring).

    Columns: leg, waypoint, stop, viewpoint_id, time_s, q1..q6 (rad), turntable_deg, action
    (``move``; one ``halt`` row with no joints at the first leg that could not be planned).
    """
    arm = arm_axes(program)
    rows = [csv_header(arm)]
    stops = program["stops"]
    for leg_no, (leg, stop) in enumerate(_legs_in_order(program)):
        target = stop if stop is not None else (-1 if program["robot"]["home_joints_rad"] is not None else 0)
        vid = stops[target]["viewpoint_id"] if target >= 0 else -1
        if leg is not None and leg["status"] == "failed":
            rows.append(f"{leg_no},,{target},{vid},," + "," * arm + ",halt")
            break  # nothing after the halt moves
        if leg is None:
            s = stops[stop]
            q = s["joints_rad"] + ([math.radians(s["turntable_deg"])] if s["turntable_deg"] is not None else [])
            wps, times = [q], [0.0]
        else:
            wps, times = leg["waypoints_rad"], leg["waypoint_times_s"]
        for k, (w, t) in enumerate(zip(wps, times)):
            last = k == len(wps) - 1
            tt = f"{math.degrees(w[arm]):.9f}" if len(w) == arm + 1 else ""
            rows.append(
                f"{leg_no},{k},{target if last else ''},{vid if last else ''},{t:.9f},"
                + ",".join(f"{float(x):.9f}" for x in w[:arm])
                + f",{tt},move"
            )
    return "\n".join(rows) + "\n"
