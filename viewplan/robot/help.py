"""What would help the robot cell cover more: a turntable, another placement, the other arm.

The diagnosis (`viewplan.diagnosis.diagnose_uncovered`) pairs every uncovered face with its
nearest candidates the arm cannot take (``detail["pair_robot"]``) and knows which of those
pairs would measure the face (all tests pass and the ray is free).  :func:`robot_what_would_help`
re-runs the reach stage (`viewplan.robot.reach.compute_reach`) on those candidates only, once
per changed cell, and counts the faces a now reachable candidate would measure.  Like the
camera entries of `viewplan.diagnosis.what_would_help`, each figure is a lower bound of the
measurable area gained (farther candidates are not examined) and the figures do not add up.

Cells tried (each alone): a turntable under the part (``TurntableConfig()`` defaults, if the
cell has none); the part turned half a turn about the vertical (``part_rpy_deg`` yaw + 180);
the part 150 mm nearer to and farther from the base along the base's x axis
(``part_position_mm``); the other arm (UR5e <-> UR10e; an OPW arm -> UR10e) in its default
placement.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from viewplan.robot.config import RobotConfig, TurntableConfig, build_cell, default_part_position_mm
from viewplan.robot.reach import compute_reach
from viewplan._text import fmt_pct

__all__ = ["PLACEMENT_SHIFT_MM", "alternative_cells", "robot_what_would_help", "own_poses_reachable"]

#: how far "another placement" moves the part towards / away from the base, mm
PLACEMENT_SHIFT_MM = 150.0

_OTHER_ARM = {"ur5e": "ur10e", "ur10e": "ur5e", "irb2400_10": "ur10e", "kr6_r700_sixx": "ur10e", "m10ia": "ur10e"}


def alternative_cells(config: RobotConfig) -> list[tuple[str, Any, RobotConfig, str]]:
    """The changed cells tried: (``change`` field, ``value``, config, phrase) each."""
    if config.model == "none":
        raise ValueError("robot.model is 'none': no cell to change")
    out: list[tuple[str, Any, RobotConfig, str]] = []
    if config.turntable is None:
        out.append(("robot.turntable", "default", config.model_copy(update={"turntable": TurntableConfig()}),
                    "a turntable under the part (45 deg steps)"))
    r, p, y = config.part_rpy_deg
    yaw = ((y + 180.0 + 180.0) % 360.0) - 180.0
    out.append(("robot.part_rpy_deg", [r, p, yaw], config.model_copy(update={"part_rpy_deg": (r, p, yaw)}),
                f"the part turned to yaw {yaw:g} deg"))
    pos = config.part_position_mm or default_part_position_mm(config)
    sign = 1.0 if pos[0] >= 0 else -1.0
    for delta, word in ((-PLACEMENT_SHIFT_MM, "nearer to"), (PLACEMENT_SHIFT_MM, "farther from")):
        moved = (pos[0] + sign * delta, pos[1], pos[2])
        out.append(("robot.part_position_mm", list(moved), config.model_copy(update={"part_position_mm": moved}),
                    f"the part {PLACEMENT_SHIFT_MM:g} mm {word} the arm's base"))
    other = _OTHER_ARM.get(config.model)  # an arm from its URDF is the integrator's own: no other is offered
    if other is not None:
        out.append(("robot.model", other,
                    config.model_copy(update={"model": other, "part_position_mm": None, "joint_limits_deg": None}),
                    f"a {other.upper()} arm in its default cell"))
    return out


def robot_what_would_help(
    config: RobotConfig,
    part_vertices_mm: np.ndarray,
    part_faces: np.ndarray,
    face_area_mm2: np.ndarray,
    candidate_poses: np.ndarray,
    detail: dict,
    rolls_deg: tuple[float, ...],
) -> list[dict[str, Any]]:
    """Faces the changed cells would let the arm measure, from the diagnosis's pairs.

    Parameters
    ----------
    config : RobotConfig (model other than 'none')
    part_vertices_mm : (v, 3) float; part_faces : (f, 3) int; face_area_mm2 : (f,) float
    candidate_poses : (s, 4, 4) float, every candidate, part frame, mm
    detail : dict, the second result of `viewplan.diagnosis.diagnose_uncovered`
        (``pair_face``, ``pair_candidate``, ``pair_robot``, ``pair_code``, ``pair_visible``)
    rolls_deg : tuple of float, the rolls the reach stage tried

    Returns
    -------
    list of dict like `viewplan.diagnosis.what_would_help`'s entries: ``change``, ``value``,
    ``faces``, ``area_mm2``, ``area_pct``, ``bound`` ("lower"), ``sentence``; largest gain first.
    """
    from viewplan.coverage.visibility import CODE_PASS

    area = np.asarray(face_area_mm2, dtype=np.float64)
    total = float(area.sum())
    pf = np.asarray(detail["pair_face"], np.int64)
    pc = np.asarray(detail["pair_candidate"], np.int64)
    robot = np.asarray(detail.get("pair_robot", np.zeros(pf.size, bool)), bool)
    would = robot & (np.asarray(detail["pair_code"]) == CODE_PASS) & np.asarray(detail["pair_visible"], bool)
    cand = np.unique(pc[would])
    if cand.size == 0 or total <= 0:
        return []
    poses = np.asarray(candidate_poses, np.float64)[cand]
    out: list[dict[str, Any]] = []
    for change, value, cfg, phrase in alternative_cells(config):
        cell = build_cell(cfg, part_vertices_mm, part_faces)
        reach = compute_reach(cell, poses, tuple(rolls_deg))
        ok = np.zeros(int(pc.max()) + 1, bool)
        ok[cand[reach.reachable]] = True
        faces = np.unique(pf[would & ok[pc]])
        a = float(area[faces].sum())
        pct = 100.0 * a / total
        out.append({"change": change, "value": value, "faces": int(faces.size), "area_mm2": a, "area_pct": pct,
                    "bound": "lower", "sentence": f"{phrase} would cover {fmt_pct(pct)} % more of the surface"})
    out.sort(key=lambda d: -d["area_mm2"])
    return out


def own_poses_reachable(config: RobotConfig, mesh, detail: dict, scan_distance_mm: float,
                        rolls_deg: tuple[float, ...]) -> np.ndarray:
    """(u,) bool: the arm (in ``config``'s cell) can take the uncovered faces' own would-be poses.

    Only the faces whose own pose would see them (``detail["own_pose_sees"]``) are checked;
    the others are False.  ``mesh`` is the part (trimesh, mm).
    """
    from viewplan.coverage.viewpoints import compute_poses

    uncovered = np.asarray(detail["uncovered_index"], np.int64)
    sees = np.asarray(detail["own_pose_sees"], bool)
    out = np.zeros(uncovered.size, bool)
    if not sees.any():
        return out
    poses = compute_poses(mesh, uncovered[sees], scan_distance_mm=scan_distance_mm)
    cell = build_cell(config, np.asarray(mesh.vertices), np.asarray(mesh.faces))
    out[np.flatnonzero(sees)] = compute_reach(cell, poses, tuple(rolls_deg)).reachable
    return out
