"""Collision-free legs: check each tour leg along its joint interpolation, replan the blocked ones.

Every leg is checked with the one MotionValidator
(:func:`viewplan.robot.collision.motion_valid`, at most 1 deg per joint between checked
states).  A blocked leg is replanned, in this order:

1. retract - transfer - approach: the camera backs off ``retract_mm`` along its -Z (optical
   axis) at both ends (IK branch and joint representatives nearest to the stop's; the
   retract itself is a short joint move between exact end poses, checked like any move),
   and the transfer between the two retracted configurations is a straight joint move;
2. if the transfer (or a retract) is blocked: RRT-Connect (Kuffner and LaValle 2000) in
   joint space over the same validity checker, seeded (``np.random.default_rng(seed)``) and
   iteration-limited (never time-limited), between the retracted configurations when both
   retracts are free, else between the stops themselves; its path is shortened by greedy
   deterministic shortcutting.  Checked here: ``ompl`` 2.0.1 installs from a cp311 wheel
   and imports; ``vamp-planner`` 0.6.4 is only an sdist here (a C++ build) and plans for
   its built-in robot models (a new arm needs its code generator).  OMPL would call back into Python for every state
   (our checker is batched) and stops on wall-clock time by default, so a small
   iteration-limited RRT-Connect over our own checker keeps results deterministic and
   "valid" meaning one thing (OMPL remains an option for harder cells).
3. otherwise the leg is reported ``failed`` (status, reason), never dropped: its waypoints
   are the two stops and its time the direct move's.

Leg times: the robot stops at every waypoint; each segment takes its trapezoidal time
(:mod:`viewplan.robot.timing`).  These real times are what the tour's cost gets back
(``overrides`` of :mod:`viewplan.robot.ordering`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from viewplan.robot import kinematics as kin
from viewplan.robot.collision import Cell, motion_valid, state_valid
from viewplan.robot.timing import leg_time

__all__ = ["LegPlan", "plan_leg", "plan_legs", "rrt_connect", "shortcut_path", "retract_configuration", "axis_limits"]


@dataclass(frozen=True)
class LegPlan:
    """One planned leg.

    Attributes
    ----------
    waypoints : (w, d) float, rad, both ends included (d = the arm's joints, one more with a turntable)
    segment_time_s : (w - 1,) float
    time_s : float
    status : str, 'direct', 'retract', 'rrt' or 'failed'
    detail : str, why it was replanned / why it failed
    """

    waypoints: np.ndarray
    segment_time_s: np.ndarray
    time_s: float
    status: str
    detail: str = ""

    @property
    def replanned(self) -> bool:
        return self.status in ("retract", "rrt")


def axis_limits(cell: Cell, d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(lo, hi, v_max, a_max) per axis (d,): the arm's joints, plus the turntable's when d is one more (rad units)."""
    lo = np.asarray(cell.q_min_rad, float)
    hi = np.asarray(cell.q_max_rad, float)
    v = np.asarray(cell.model.qd_max_rad_s, float)
    a = np.asarray(cell.model.qdd_max_rad_s2, float)
    arm = cell.model.dof
    if d == arm + 1:
        tt = cell.turntable
        if tt is None:
            raise ValueError(f"{d}-axis configurations of a {arm}-joint arm need a cell with a turntable")
        lo = np.append(lo, math.radians(tt.min_deg))
        hi = np.append(hi, math.radians(tt.max_deg))
        v = np.append(v, math.radians(tt.speed_deg_s))
        a = np.append(a, math.radians(tt.accel_deg_s2))
    elif d != arm:
        raise ValueError(f"configurations must have {arm} axes, or {arm + 1} with a turntable, got {d}")
    return lo, hi, v, a


def _valid_states(cell: Cell, q: np.ndarray) -> np.ndarray:
    q = np.atleast_2d(q)
    arm = cell.model.dof
    turn = q[:, arm] if q.shape[1] == arm + 1 else None
    return state_valid(cell, q[:, :arm], turn_rad=turn)


def _edge_ok(cell: Cell, q0, q1) -> bool:
    return motion_valid(cell, q0, q1)[0]


def retract_configuration(cell: Cell, q: np.ndarray, retract_mm: float) -> np.ndarray | None:
    """The configuration with the camera backed off ``retract_mm`` along its -Z, nearest to ``q``.

    Returns (d,) rad, or None when no IK branch reaches it within the limits.  Joint
    representatives are chosen nearest to ``q`` (not nearest to 0) so the retract is short.
    """
    q = np.asarray(q, float)
    arm = cell.model.dof
    T = kin.fk(cell.model, q[:arm])
    back = np.eye(4)
    back[2, 3] = -retract_mm / 1000.0
    # the camera's -Z in the flange frame: T_flange_cam @ Tz(-r) @ inv(T_flange_cam)
    Tfc = cell.tool.T_flange_cam.copy()
    Tfc[:3, 3] /= 1000.0
    T_new = T @ Tfc @ back @ np.linalg.inv(Tfc)
    sols, ok = kin.ik(cell.model, T_new[None])
    if not ok.any():
        return None
    sols = sols[0, ok[0]]
    # representatives nearest to q
    shift = np.round((q[None, :arm] - sols) / (2 * math.pi))
    sols = sols + 2 * math.pi * shift
    inside = kin.within_limits(cell.model, sols, q_min_rad=cell.q_min_rad, q_max_rad=cell.q_max_rad)
    if not inside.any():
        return None
    sols = sols[inside]
    best = sols[int(np.argmin(np.max(np.abs(sols - q[None, :arm]), axis=1)))]
    return np.concatenate([best, q[arm:]])


def rrt_connect(
    cell: Cell, q_start: np.ndarray, q_goal: np.ndarray, *, seed: int = 0, iterations: int = 3000, step_deg: float = 10.0
) -> np.ndarray | None:
    """Bidirectional RRT in joint space over the cell's validity checker (deterministic, seeded).

    Returns the path (w, d) rad from start to goal, every edge valid at the cell's resolution,
    or None after ``iterations`` extensions.
    """
    q_start = np.asarray(q_start, float)
    q_goal = np.asarray(q_goal, float)
    d = q_start.shape[0]
    lo, hi, _, _ = axis_limits(cell, d)
    rng = np.random.default_rng(seed)
    step = math.radians(step_deg)
    trees = [([q_start], [-1]), ([q_goal], [-1])]

    def extend(tree, target):
        nodes, parent = tree
        arr = np.asarray(nodes)
        k = int(np.argmin(np.max(np.abs(arr - target), axis=1)))
        near = arr[k]
        delta = target - near
        dist = float(np.max(np.abs(delta)))
        new = target if dist <= step else near + delta * (step / dist)
        if not _edge_ok(cell, near, new):
            return None, False
        nodes.append(new)
        parent.append(k)
        return len(nodes) - 1, dist <= step

    def path_to_root(tree, i):
        nodes, parent = tree
        out = []
        while i != -1:
            out.append(nodes[i])
            i = parent[i]
        return out

    if _edge_ok(cell, q_start, q_goal):
        return np.stack([q_start, q_goal])
    a, b = 0, 1
    for _ in range(iterations):
        target = lo + (hi - lo) * rng.random(d)
        ia, _ = extend(trees[a], target)
        if ia is None:
            a, b = b, a
            continue
        qa = trees[a][0][ia]
        # connect: extend b toward qa until reached or blocked
        while True:
            ib, reached = extend(trees[b], qa)
            if ib is None:
                break
            if reached:
                pa = path_to_root(trees[a], ia)[::-1]
                pb = path_to_root(trees[b], ib)
                path = pa + pb[1:]
                if a == 1:
                    path = path[::-1]
                return np.stack(path)
        a, b = b, a
    return None


def shortcut_path(cell: Cell, path: np.ndarray) -> np.ndarray:
    """Greedy deterministic shortcutting: from each kept waypoint jump to the farthest reachable one."""
    path = np.asarray(path, float)
    out = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = len(path) - 1
        while j > i + 1 and not _edge_ok(cell, path[i], path[j]):
            j -= 1
        out.append(path[j])
        i = j
    return np.stack(out)


def _times(cell: Cell, wp: np.ndarray) -> np.ndarray:
    _, _, v, a = axis_limits(cell, wp.shape[1])
    return leg_time(wp[:-1], wp[1:], v, a) if wp.shape[0] > 1 else np.zeros(0)


def _plan(cell, wp, status, detail="") -> LegPlan:
    wp = np.asarray(wp, float)
    t = _times(cell, wp)
    return LegPlan(waypoints=wp, segment_time_s=t, time_s=float(t.sum()), status=status, detail=detail)


def plan_leg(
    cell: Cell, q0: np.ndarray, q1: np.ndarray, *, retract_mm: float = 60.0, seed: int = 0, iterations: int = 3000
) -> LegPlan:
    """A collision-free leg from ``q0`` to ``q1`` (d,) rad: direct, retract-transfer-approach, RRT-Connect, or failed."""
    q0 = np.asarray(q0, float)
    q1 = np.asarray(q1, float)
    if _edge_ok(cell, q0, q1):
        return _plan(cell, [q0, q1], "direct")
    if not _valid_states(cell, np.stack([q0, q1])).all():
        return _plan(cell, [q0, q1], "failed", "an end configuration is itself not valid")
    r0 = retract_configuration(cell, q0, retract_mm)
    r1 = retract_configuration(cell, q1, retract_mm)
    ends_ok = r0 is not None and r1 is not None and _edge_ok(cell, q0, r0) and _edge_ok(cell, r1, q1)
    if ends_ok:
        if _edge_ok(cell, r0, r1):
            return _plan(cell, [q0, r0, r1, q1], "retract", "direct move blocked")
        path = rrt_connect(cell, r0, r1, seed=seed, iterations=iterations)
        if path is not None:
            path = shortcut_path(cell, np.vstack([q0[None], path, q1[None]]))
            return _plan(cell, path, "rrt", "direct move and retracted transfer blocked")
    path = rrt_connect(cell, q0, q1, seed=seed, iterations=iterations)
    if path is not None:
        return _plan(cell, shortcut_path(cell, path), "rrt", "direct move blocked, retract not possible")
    return _plan(cell, [q0, q1], "failed", f"no path found in {iterations} RRT-Connect iterations")


def plan_legs(
    cell: Cell,
    stops_q: np.ndarray,
    *,
    home: np.ndarray | None = None,
    closed: bool = True,
    retract_mm: float = 60.0,
    seed: int = 0,
    iterations: int = 3000,
) -> list[LegPlan]:
    """Plan every leg of a tour in visiting order.

    Parameters
    ----------
    stops_q : (n, d) float, rad, the chosen configuration of each stop in visiting order
    home : (d,) float, optional start (and end when closed)
    closed : bool

    Returns
    -------
    list of LegPlan: home -> first (with home), stop k -> k+1, last -> first/home (closed).
    Leg ``k``'s planner seed is ``seed + k`` so legs are independent and reproducible.
    """
    stops_q = np.asarray(stops_q, float)
    seq = list(stops_q)
    if home is not None:
        seq = [np.asarray(home, float)] + seq
        if closed:
            seq.append(np.asarray(home, float))
    elif closed and len(seq) > 1:
        seq.append(seq[0])
    return [
        plan_leg(cell, seq[k], seq[k + 1], retract_mm=retract_mm, seed=seed + k, iterations=iterations)
        for k in range(len(seq) - 1)
    ]
