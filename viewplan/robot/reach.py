"""Reach stage: every IK configuration of every candidate camera pose, with a reason code.

For candidate ``i`` (pose ``T_part_cam[i]``, part frame, mm), every allowed roll ``r``
about the optical axis (``T_part_cam @ Rz(r)``), every turntable angle ``t`` (when the cell
has a turntable) and every IK branch ``b`` form one configuration, indexed
``c = (t * R + r) * 8 + b``.  Each configuration is checked in this order and gets the
first failing reason:

1. ``REASON_TOOL_COLLIDES`` (8): the camera body against the part, the table or a keep-out
   box (a property of the camera pose alone, checked once per pose);
2. ``REASON_UNREACHABLE`` (4): no IK solution on this branch;
3. ``REASON_JOINT_LIMITS`` (5): no representative of some joint inside its limits;
4. ``REASON_SINGULAR`` (6): manipulability below ``cell.manipulability_min``;
5. ``REASON_ARM_COLLIDES`` (7): a link against the part, table or boxes, or a
   self-collision (links against links or against the camera body);
6. ``REASON_VALID`` (0).

A candidate is valid if at least one configuration is; otherwise its ``best_reason`` is that
of the configuration that got furthest down the list (``REACH_PROGRESS``).  Codes 4..8
continue ``viewplan.constants.REASON_*`` (0 valid, 1 camera sphere, 2 inside, 3 occluded).
The checks after IK are :func:`viewplan.robot.collision.state_reasons` (the one
StateValidityChecker) applied to the batch.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from viewplan.robot import kinematics as kin
from viewplan.robot.collision import (
    REASON_ARM_COLLIDES,
    REASON_JOINT_LIMITS,
    REASON_SINGULAR,
    REASON_TOOL_COLLIDES,
    REASON_UNREACHABLE,
    REASON_VALID,
    ROBOT_REASON_NAMES,
    Cell,
    T_base_part_at,
    capsules_hit_environment,
    state_reasons,
    tool_capsule_mm,
    tool_objects_hit,
)

__all__ = [
    "REACH_PROGRESS",
    "ReachResult",
    "compute_reach",
    "reach_summary",
    "rolls_for_fov",
    "roll_matrix",
    "candidate_flange_poses",
    "tool_free_of_part",
]

#: reasons from "failed earliest" to "got furthest"; a candidate reports its furthest
REACH_PROGRESS = (
    REASON_TOOL_COLLIDES,
    REASON_UNREACHABLE,
    REASON_JOINT_LIMITS,
    REASON_SINGULAR,
    REASON_ARM_COLLIDES,
    REASON_VALID,
)


def rolls_for_fov(fov_h_deg: float, fov_v_deg: float) -> tuple[float, ...]:
    """Rolls about the optical axis that leave the measurable set unchanged (deg).

    A square field of view maps onto itself every 90 deg, any rectangle every 180 deg.
    """
    return (0.0, 90.0, 180.0, 270.0) if math.isclose(fov_h_deg, fov_v_deg) else (0.0, 180.0)


def roll_matrix(roll_deg: float) -> np.ndarray:
    """(4, 4) rotation about the camera's +Z by ``roll_deg``."""
    a = math.radians(roll_deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


@dataclass(frozen=True)
class ReachResult:
    """Output of :func:`compute_reach` (p candidates, c = turns x rolls x 8 configurations).

    Attributes
    ----------
    q : (p, c, d) float, rad (NaN where unreachable; d = the arm's joints)
    reason : (p, c) uint8, per configuration
    manipulability : (p, c) float (NaN where unreachable)
    config_roll_deg : (c,) float
    config_turn_deg : (c,) float (0 without a turntable)
    config_branch : (c,) int
    best_reason : (p,) uint8
    valid_count : (p,) int
    seconds : float, wall time of the call (reporting only)
    """

    q: np.ndarray
    reason: np.ndarray
    manipulability: np.ndarray
    config_roll_deg: np.ndarray
    config_turn_deg: np.ndarray
    config_branch: np.ndarray
    best_reason: np.ndarray
    valid_count: np.ndarray
    seconds: float

    @property
    def valid(self) -> np.ndarray:
        """(p, c) bool."""
        return self.reason == REASON_VALID

    @property
    def reachable(self) -> np.ndarray:
        """(p,) bool: at least one configuration survives."""
        return self.valid_count > 0


def candidate_flange_poses(cell: Cell, T_part_cam: np.ndarray, roll_deg: float, turn_deg: float = 0.0):
    """``T_base_cam`` (mm) and ``T_base_flange`` (m) of camera poses at one roll and turntable angle.

    T_base_flange = T_base_part(turn) @ T_part_cam @ Rz(roll) @ inv(T_flange_cam).
    """
    T_base_part = T_base_part_at(cell, np.float64(math.radians(turn_deg)) if cell.turntable is not None else None)
    T_base_cam = T_base_part @ T_part_cam @ roll_matrix(roll_deg)
    T_base_flange = T_base_cam @ np.linalg.inv(cell.tool.T_flange_cam)
    T_base_flange_m = T_base_flange.copy()
    T_base_flange_m[..., :3, 3] /= 1000.0
    return T_base_cam, T_base_flange_m


def compute_reach(
    cell: Cell,
    T_part_cam: np.ndarray,
    rolls_deg: tuple[float, ...] = (0.0, 180.0),
    *,
    chunk: int = 4096,
) -> ReachResult:
    """Every IK configuration of every candidate, with its reason code.

    Parameters
    ----------
    cell : Cell
    T_part_cam : (p, 4, 4) float, camera poses in the part frame, mm, +Z optical axis
    rolls_deg : tuple of float, rolls about the optical axis to try
    chunk : int, poses per batch (memory bound only; results do not depend on it)

    Returns
    -------
    ReachResult
    """
    import time

    t_start = time.perf_counter()
    T_part_cam = np.asarray(T_part_cam, dtype=np.float64)
    if T_part_cam.ndim != 3 or T_part_cam.shape[1:] != (4, 4):
        raise ValueError(f"T_part_cam must be (p,4,4), got {T_part_cam.shape}")
    if len(rolls_deg) == 0:
        raise ValueError("rolls_deg must name at least one roll")
    p = T_part_cam.shape[0]
    turns = tuple(cell.turntable.angles_deg) if cell.turntable is not None else (0.0,)
    B = kin.IK_BRANCHES
    R = len(rolls_deg)
    c = len(turns) * R * B
    q = np.full((p, c, cell.model.dof), np.nan)
    reason = np.full((p, c), REASON_UNREACHABLE, np.uint8)
    manip = np.full((p, c), np.nan)
    exempt = np.zeros(1, bool)
    for ti, turn in enumerate(turns):
        for ri, roll in enumerate(rolls_deg):
            cols = slice((ti * R + ri) * B, (ti * R + ri + 1) * B)
            for s0 in range(0, p, chunk):
                sl = slice(s0, min(p, s0 + chunk))
                n = sl.stop - sl.start
                T_base_cam, T_base_flange_m = candidate_flange_poses(cell, T_part_cam[sl], roll, turn)
                # 1. camera body against the environment (per pose)
                fa, fb = tool_capsule_mm(cell, T_base_cam)
                turn_rad = np.full(n, math.radians(turn)) if cell.turntable is not None else None
                tool_hit = capsules_hit_environment(
                    cell, fa[:, None], fb[:, None], cell.radii_mm[-1:], turn_rad=turn_rad, table_exempt=exempt
                )[:, 0]
                if cell.objects:  # the mount or ring light on the tool, against everything
                    tool_hit |= tool_objects_hit(cell, T_base_cam, turn_rad=turn_rad)
                # 2.-3. IK, limits
                res = kin.solve_ik(cell.model, T_base_flange_m, q_min_rad=cell.q_min_rad, q_max_rad=cell.q_max_rad)
                r = np.where(res.reachable, REASON_JOINT_LIMITS, REASON_UNREACHABLE).astype(np.uint8)
                r[res.within_limits] = REASON_SINGULAR
                # 4. singularity
                ok = res.within_limits & ~tool_hit[:, None]
                w = np.full((n, B), np.nan)
                if ok.any():
                    w[ok] = kin.manipulability(cell.model, res.q[ok])
                    nonsing = ok & (w >= cell.manipulability_min)
                    r[nonsing] = REASON_ARM_COLLIDES
                    # 5. arm: the one state checker on the surviving configurations
                    ii, bb = np.nonzero(nonsing)
                    if ii.size:
                        tr = None if turn_rad is None else turn_rad[ii]
                        r[ii, bb] = state_reasons(cell, res.q[ii, bb], turn_rad=tr, check_tool=False)
                r[tool_hit] = REASON_TOOL_COLLIDES
                q[sl, cols] = res.q
                reason[sl, cols] = r
                manip[sl, cols] = w
    progress = np.zeros(256, np.int64)
    for k, code in enumerate(REACH_PROGRESS):
        progress[code] = k
    rank = progress[reason]
    best = np.asarray(REACH_PROGRESS, np.uint8)[rank.max(axis=1)] if p else np.zeros(0, np.uint8)
    ti_, ri_, bi_ = np.meshgrid(np.arange(len(turns)), np.arange(R), np.arange(B), indexing="ij")
    return ReachResult(
        q=q,
        reason=reason,
        manipulability=manip,
        config_roll_deg=np.asarray(rolls_deg, float)[ri_.ravel()],
        config_turn_deg=np.asarray(turns, float)[ti_.ravel()],
        config_branch=bi_.ravel().astype(np.int64),
        best_reason=best,
        valid_count=(reason == REASON_VALID).sum(axis=1),
        seconds=time.perf_counter() - t_start,
    )


def reach_summary(reach: ReachResult) -> dict:
    """Small JSON-ready figures: candidates, reachable count and fraction, per best reason, configurations per reason."""
    p = int(reach.best_reason.shape[0])
    best = {name: int(np.sum(reach.best_reason == code)) for code, name in ROBOT_REASON_NAMES.items()}
    configs = {name: int(np.sum(reach.reason == code)) for code, name in ROBOT_REASON_NAMES.items()}
    return {
        "candidates": p,
        "reachable": int(reach.reachable.sum()),
        "reachable_fraction": float(reach.reachable.mean()) if p else 0.0,
        "by_reason": best,
        "configurations_by_reason": configs,
        "configurations_per_candidate": int(reach.reason.shape[1]) if reach.reason.ndim == 2 else 0,
    }


def tool_free_of_part(cell: Cell, T_part_cam: np.ndarray, rolls_deg: tuple[float, ...] = (0.0,)) -> np.ndarray:
    """(p,) bool: the camera body clears the part itself at some roll (the table and keep-out boxes ignored).

    What no placement or setup of the part can change: a pose whose camera body hits the
    part collides on every table.  The tool-limited bound counts what such free poses measure.

    Parameters
    ----------
    cell : Cell (its tool and part; the part's placement does not matter)
    T_part_cam : (p, 4, 4) float, camera poses in the part frame, mm
    rolls_deg : rolls about the optical axis to try
    """
    T_part_cam = np.asarray(T_part_cam, dtype=np.float64)
    if T_part_cam.ndim != 3 or T_part_cam.shape[1:] != (4, 4):
        raise ValueError(f"T_part_cam must be (p,4,4), got {T_part_cam.shape}")
    # what moves with the part (its fixture) or with the camera stays; the rest of the cell goes
    kept = tuple(o for o in cell.objects if o.frame != "base")
    bare = dataclasses.replace(cell, table_z_mm=None, boxes=(), turntable=None, objects=kept, _cache=cell._cache)
    free = np.zeros(T_part_cam.shape[0], bool)
    for roll in rolls_deg:
        T_base_cam, _ = candidate_flange_poses(bare, T_part_cam, roll)
        fa, fb = tool_capsule_mm(bare, T_base_cam)
        hit = capsules_hit_environment(bare, fa[:, None], fb[:, None], bare.radii_mm[-1:])[:, 0]
        if kept:
            hit |= tool_objects_hit(bare, T_base_cam)
        free |= ~hit
    return free
