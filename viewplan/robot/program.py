"""Exports of a robot tour: ``robot_program.json`` (with its JSON Schema), URScript, CSV.

``robot_program.json`` (``PROGRAM_SCHEMA``, ``schema_version`` "1.0"): per stop in visiting
order the viewpoint id, ``joints_rad`` (controller joint angles), ``turntable_deg`` (null
without a turntable), ``flange_pose_base_mm`` and ``camera_pose_base_mm`` (4x4 row-major
lists, translation mm, in the arm's base frame), and ``leg``: the motion that arrives at
this stop (null for the first stop of a tour without home) with its ``status``
(direct/retract/rrt/failed), ``waypoints_rad`` (both ends included), ``waypoint_times_s``
(from the leg's start) and ``leg_time_s``; then ``closing_leg`` (back to the first stop
or home), and ``totals`` (motion, dwell, cycle time, replanned and unplannable legs).

``program.script`` (UR arms only): one ``movej`` per waypoint after the robot's current
position with the speed and acceleration used for that segment (joint-synchronised, see
:func:`viewplan.robot.timing.synchronised_speed`), and at every stop the trigger line, a
``sleep`` of the dwell, and the optional reset line.  A tour without home starts with a
``movej`` to the first stop.

``robot_program.csv``: one row per waypoint: ``leg, waypoint, stop, viewpoint_id, time_s,
q1..q6 (rad), turntable_deg``.
"""

from __future__ import annotations

import json
import math

import numpy as np

from viewplan.robot import kinematics as kin
from viewplan.robot.collision import Cell, T_base_part_at
from viewplan.robot.motion import LegPlan, axis_limits
from viewplan.robot.timing import synchronised_speed

__all__ = ["PROGRAM_SCHEMA_VERSION", "PROGRAM_SCHEMA", "build_program", "program_json", "program_urscript", "program_csv"]

PROGRAM_SCHEMA_VERSION = "1.0"

_matrix = {"type": "array", "minItems": 4, "maxItems": 4, "items": {"type": "array", "minItems": 4, "maxItems": 4, "items": {"type": "number"}}}
_joints = {"type": "array", "minItems": 6, "maxItems": 7, "items": {"type": "number"}}
_leg = {
    "type": "object",
    "required": ["status", "waypoints_rad", "waypoint_times_s", "leg_time_s"],
    "additionalProperties": False,
    "properties": {
        "status": {"enum": ["direct", "retract", "rrt", "failed"]},
        "detail": {"type": "string"},
        "waypoints_rad": {"type": "array", "minItems": 2, "items": _joints},
        "waypoint_times_s": {"type": "array", "minItems": 2, "items": {"type": "number", "minimum": 0}},
        "leg_time_s": {"type": "number", "minimum": 0},
    },
}
PROGRAM_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "viewplan robot program",
    "type": "object",
    "required": ["schema_version", "robot", "stops", "closing_leg", "totals"],
    "additionalProperties": False,
    "properties": {
        "schema_version": {"const": PROGRAM_SCHEMA_VERSION},
        "robot": {
            "type": "object",
            "required": ["model", "family", "v_max_rad_s", "a_max_rad_s2", "T_base_part_mm", "T_flange_cam_mm"],
            "properties": {
                "model": {"type": "string"},
                "family": {"enum": ["ur", "opw"]},
                "v_max_rad_s": {"type": "array", "items": {"type": "number", "exclusiveMinimum": 0}},
                "a_max_rad_s2": {"type": "array", "items": {"type": "number", "exclusiveMinimum": 0}},
                "T_base_part_mm": _matrix,
                "T_flange_cam_mm": _matrix,
                "home_joints_rad": {"oneOf": [{"type": "null"}, _joints]},
                "closed": {"type": "boolean"},
                "turntable": {"type": ["object", "null"]},
            },
        },
        "stops": {
            "type": "array",
            "items": {
                "type": "object",
                "required": ["stop", "viewpoint_id", "joints_rad", "turntable_deg", "flange_pose_base_mm", "camera_pose_base_mm", "leg"],
                "additionalProperties": False,
                "properties": {
                    "stop": {"type": "integer", "minimum": 0},
                    "viewpoint_id": {"type": "integer"},
                    "joints_rad": {"type": "array", "minItems": 6, "maxItems": 6, "items": {"type": "number"}},
                    "turntable_deg": {"type": ["number", "null"]},
                    "flange_pose_base_mm": _matrix,
                    "camera_pose_base_mm": _matrix,
                    "leg": {"oneOf": [{"type": "null"}, _leg]},
                },
            },
        },
        "closing_leg": {"oneOf": [{"type": "null"}, _leg]},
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
    return float(np.round(float(x), 12))


def _mat(T) -> list:
    return [[_f(v) for v in row] for row in np.asarray(T)]


def _leg_dict(leg: LegPlan) -> dict:
    times = np.concatenate([[0.0], np.cumsum(leg.segment_time_s)])
    return {
        "status": leg.status,
        "detail": leg.detail,
        "waypoints_rad": [[_f(v) for v in w] for w in leg.waypoints],
        "waypoint_times_s": [_f(t) for t in times],
        "leg_time_s": _f(leg.time_s),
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
) -> dict:
    """The ``robot_program.json`` document of a planned tour.

    Parameters
    ----------
    viewpoint_ids : (n,) int, the viewpoint of each stop in visiting order
    stops_q : (n, d) float, rad (d = 7: last axis the turntable)
    legs : list of LegPlan from :func:`viewplan.robot.motion.plan_legs` (same home / closed)
    """
    stops_q = np.asarray(stops_q, float)
    n, d = stops_q.shape
    ids = np.asarray(viewpoint_ids, np.int64)
    if ids.shape != (n,):
        raise ValueError(f"viewpoint_ids must be ({n},), got {ids.shape}")
    expected = (n - 1) + (1 if home is not None else 0) + (1 if closed and (n > 1 or home is not None) else 0)
    if len(legs) != expected:
        raise ValueError(f"expected {expected} legs for {n} stops (home={home is not None}, closed={closed}), got {len(legs)}")
    _, _, v, a = axis_limits(cell, d)
    T_base_flange = kin.fk(cell.model, stops_q[:, :6]).copy()
    T_base_flange[:, :3, 3] *= 1000.0
    T_base_cam = T_base_flange @ cell.tool.T_flange_cam
    offset = 1 if home is not None else 0
    stops = []
    for k in range(n):
        li = k - 1 + offset
        stops.append(
            {
                "stop": k,
                "viewpoint_id": int(ids[k]),
                "joints_rad": [_f(x) for x in stops_q[k, :6]],
                "turntable_deg": _f(math.degrees(stops_q[k, 6])) if d == 7 else None,
                "flange_pose_base_mm": _mat(T_base_flange[k]),
                "camera_pose_base_mm": _mat(T_base_cam[k]),
                "leg": _leg_dict(legs[li]) if li >= 0 else None,
            }
        )
    closing = _leg_dict(legs[-1]) if closed and (n > 1 or home is not None) else None
    motion = float(sum(leg.time_s for leg in legs))
    dwell = float(dwell_s) * n
    tt = cell.turntable
    return {
        "schema_version": PROGRAM_SCHEMA_VERSION,
        "robot": {
            "model": cell.model.name,
            "family": cell.model.family,
            "v_max_rad_s": [_f(x) for x in v],
            "a_max_rad_s2": [_f(x) for x in a],
            "T_base_part_mm": _mat(T_base_part_at(cell, None)),
            "T_flange_cam_mm": _mat(cell.tool.T_flange_cam),
            "home_joints_rad": None if home is None else [_f(x) for x in home],
            "closed": bool(closed),
            "turntable": None
            if tt is None
            else {"point_mm": list(tt.point_mm), "axis": list(tt.axis), "min_deg": tt.min_deg, "max_deg": tt.max_deg},
        },
        "stops": stops,
        "closing_leg": closing,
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


def _legs_in_order(program: dict):
    """(leg dict, arriving stop index or None for the closing leg) in execution order."""
    for s in program["stops"]:
        if s["leg"] is not None:
            yield s["leg"], s["stop"]
        else:
            yield None, s["stop"]
    if program["closing_leg"] is not None:
        yield program["closing_leg"], None


def _fmt_q(q) -> str:
    return "[" + ", ".join(f"{float(x):.9f}" for x in q[:6]) + "]"


def program_urscript(
    program: dict, *, trigger_line: str, trigger_reset_line: str = "", dwell_s: float = 0.0, name: str = "viewplan_program"
) -> str:
    """URScript for a UR arm: one movej per waypoint, the trigger at every stop.

    Raises ValueError for non-UR arms (use the CSV for other controllers).
    """
    if program["robot"]["family"] != "ur":
        raise ValueError(f"URScript is for UR arms; this program is for {program['robot']['model']!r} (use the CSV)")
    if "\n" in trigger_line or "\n" in trigger_reset_line:
        raise ValueError("trigger_line and trigger_reset_line must be single lines")
    v = np.asarray(program["robot"]["v_max_rad_s"])[:6]
    a = np.asarray(program["robot"]["a_max_rad_s2"])[:6]
    lines = [f"def {name}():", f"  # generated by viewplan: {program['robot']['model']}, {program['totals']['stops']} stops,"]
    lines.append(f"  # cycle time {program['totals']['cycle_time_s']:.3f} s (motion {program['totals']['motion_time_s']:.3f} s)")
    stops = program["stops"]
    for leg, stop in _legs_in_order(program):
        if leg is None:  # first stop of a tour without home: move there from wherever the arm is
            q = stops[stop]["joints_rad"]
            lines.append(f"  movej({_fmt_q(q)}, a={float(np.min(a)):.6f}, v={float(np.min(v)):.6f})")
        else:
            wps = np.asarray(leg["waypoints_rad"], float)
            if leg["status"] == "failed":
                lines.append(f"  # WARNING: leg could not be planned collision-free: {leg['detail']}")
            for w0, w1 in zip(wps[:-1], wps[1:]):
                if wps.shape[1] == 7 and abs(w1[6] - w0[6]) > 0:
                    lines.append(f"  # turntable to {math.degrees(w1[6]):.6f} deg (external axis)")
                vs, acc = synchronised_speed(w0[:6], w1[:6], v, a)
                lines.append(f"  movej({_fmt_q(w1)}, a={acc:.6f}, v={vs:.6f})")
        if stop is not None:
            lines.append(f"  # stop {stop} viewpoint {stops[stop]['viewpoint_id']}")
            lines.append(f"  {trigger_line}")
            lines.append(f"  sleep({float(dwell_s):.6f})")
            if trigger_reset_line:
                lines.append(f"  {trigger_reset_line}")
    lines.append("end")
    lines.append(f"{name}()")
    return "\n".join(lines) + "\n"


def program_csv(program: dict) -> str:
    """CSV of every joint waypoint: leg, waypoint, stop, viewpoint_id, time_s, q1..q6, turntable_deg."""
    rows = ["leg,waypoint,stop,viewpoint_id,time_s,q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad,turntable_deg"]
    stops = program["stops"]
    leg_no = 0
    for leg, stop in _legs_in_order(program):
        if leg is None:
            s = stops[stop]
            q = s["joints_rad"] + ([math.radians(s["turntable_deg"])] if s["turntable_deg"] is not None else [])
            wps, times = [q], [0.0]
        else:
            wps, times = leg["waypoints_rad"], leg["waypoint_times_s"]
        target = stop if stop is not None else (-1 if program["robot"]["home_joints_rad"] is not None else 0)
        vid = stops[target]["viewpoint_id"] if target >= 0 else -1
        for k, (w, t) in enumerate(zip(wps, times)):
            last = k == len(wps) - 1
            tt = f"{math.degrees(w[6]):.9f}" if len(w) == 7 else ""
            rows.append(
                f"{leg_no},{k},{target if last else ''},{vid if last else ''},{t:.9f},"
                + ",".join(f"{float(x):.9f}" for x in w[:6])
                + f",{tt}"
            )
        leg_no += 1
    return "\n".join(rows) + "\n"
