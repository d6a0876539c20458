"""One entry point for the robot half of a plan: reach result + selection -> tours, legs, program.

:func:`plan_robot_tour` takes the reach stage's configurations of the selected viewpoints,
builds three tours (``cartesian_nearest``: the Cartesian order with the nearest next
configuration; ``cartesian_dp``: the Cartesian order with configurations by dynamic
programming; ``joint_space``: the order searched in joint space with local search), plans every leg of the
best one (:mod:`viewplan.robot.motion`), feeds the real times of replanned or failed legs
back into the joint-space search as ``overrides`` (``feedback_rounds`` times, keeping a
round's result only if its real cycle time is lower), gives a stop whose leg still could not
be planned another of its IK configurations where one serves (`repair_failed_legs`), and
returns the chosen tour with its legs and the ``robot_program.json`` document.  Times reported for the two Cartesian-order tours are their
trapezoidal estimates; the chosen tour's are the planned legs' real times.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from viewplan.robot.collision import Cell
from viewplan.robot.motion import LegPlan, axis_limits, plan_leg, plan_legs
from viewplan.robot.ordering import TourResult, tour_cartesian_dp, tour_cartesian_nearest, tour_joint_space
from viewplan.robot.program import build_program
from viewplan.robot.reach import ReachResult

__all__ = ["RobotTour", "reach_configs", "plan_robot_tour", "repair_failed_legs", "REPAIR_TRIES"]


def reach_configs(reach: ReachResult, index: np.ndarray, *, turntable: bool) -> tuple[np.ndarray, np.ndarray]:
    """Configurations (k, c, d) rad and validity (k, c) of candidates ``index`` from a reach result.

    d = the arm's joints, one more with a turntable (last axis the table angle in rad); invalid entries are 0.
    """
    index = np.asarray(index, np.int64)
    q = reach.q[index]
    valid = reach.valid[index]
    if turntable:
        turn = np.broadcast_to(np.radians(reach.config_turn_deg)[None, :, None], q.shape[:2] + (1,))
        q = np.concatenate([q, turn], axis=2)
    return np.where(valid[..., None], q, 0.0), valid


#: other configurations of a stop tried for a leg that could not be planned (nearest first)
REPAIR_TRIES = 4


def _tour_position(li: int, k: int, *, home: bool, closed: bool) -> int:
    """The tour position (0..k-1) of the ``li``-th configuration of the legs' sequence, -1 for home."""
    if home:
        return li - 1 if 1 <= li <= k else -1
    return li % k if closed else li


def repair_failed_legs(
    cell: Cell, configs: np.ndarray, valid: np.ndarray, order: np.ndarray, config_index: np.ndarray,
    stops_q: np.ndarray, legs: list[LegPlan], *, home: np.ndarray | None, closed: bool, retract_mm: float,
) -> tuple[np.ndarray, np.ndarray, list[LegPlan]]:
    """Another IK configuration for a stop whose leg could not be planned.

    For each failed leg, the stop it goes to, then the stop it leaves, tries its other valid
    configurations (at most ``REPAIR_TRIES``, nearest in joint space to the one chosen first; each
    trial's legs direct or retract-transfer-approach, without RRT-Connect, which has already failed
    on the leg: a trial costs milliseconds, not seconds; dropped at its first failed leg): the first
    with which both of that stop's legs are planned is kept.  The same camera pose, so the same
    measurement; only where no configuration serves does the leg stay failed.

    Returns ``config_index`` (n,), ``stops_q`` (n, d) and the legs, updated (copies).
    """
    config_index, stops_q, legs = np.array(config_index, np.int64), np.array(stops_q, float), list(legs)
    k = stops_q.shape[0]
    if k == 0:
        return config_index, stops_q, legs
    seq_of = {p: (p + 1 if home is not None else p) for p in range(k)}

    def configuration(q: np.ndarray, li: int) -> np.ndarray:
        """The ``li``-th configuration of the legs' sequence with the stops at ``q`` (n, d)."""
        p = _tour_position(li, k, home=home is not None, closed=closed)
        return np.asarray(home, float) if p < 0 else q[p]

    def touching(p: int) -> list[int]:
        """The legs into and out of tour position p."""
        j = seq_of[p]
        found = [li for li in (j - 1, j) if 0 <= li < len(legs)]
        if home is None and closed and p == 0 and k > 1:
            found.append(len(legs) - 1)  # the closing leg comes back to the first stop
        return sorted(set(found))

    for li in range(len(legs)):
        if legs[li].status != "failed":
            continue
        for p in (_tour_position(li + 1, k, home=home is not None, closed=closed),
                  _tour_position(li, k, home=home is not None, closed=closed)):
            if p < 0 or legs[li].status != "failed":
                continue
            stop = int(order[p])
            current = configs[stop, config_index[p]]
            others = [c for c in np.flatnonzero(valid[stop]) if c != config_index[p]]
            others.sort(key=lambda c: (float(np.max(np.abs(configs[stop, c] - current))), int(c)))
            for c in others[:REPAIR_TRIES]:
                trial_q = stops_q.copy()
                trial_q[p] = configs[stop, c]
                trial: dict[int, LegPlan] = {}
                for m in touching(p):
                    trial[m] = plan_leg(cell, configuration(trial_q, m), configuration(trial_q, m + 1),
                                        retract_mm=retract_mm, iterations=0)
                    if trial[m].status == "failed":
                        break
                if all(leg.status != "failed" for leg in trial.values()):
                    stops_q, config_index[p] = trial_q, int(c)
                    for m, leg in trial.items():
                        legs[m] = leg
                    break
    return config_index, stops_q, legs


@dataclass(frozen=True)
class RobotTour:
    """Result of :func:`plan_robot_tour`.

    Attributes
    ----------
    cartesian_nearest, cartesian_dp, joint_space : TourResult (estimates from the trapezoid model)
    chosen : TourResult, the joint-space tour after feedback (real leg times)
    legs : list of LegPlan for ``chosen``
    stops_q : (k, d) float, rad, in visiting order
    viewpoint_ids : (k,) int, in visiting order
    program : dict, the robot_program.json document
    """

    cartesian_nearest: TourResult
    cartesian_dp: TourResult
    joint_space: TourResult
    chosen: TourResult
    legs: list[LegPlan]
    stops_q: np.ndarray
    viewpoint_ids: np.ndarray
    program: dict


def plan_robot_tour(
    cell: Cell,
    configs: np.ndarray,
    valid: np.ndarray,
    viewpoint_ids: np.ndarray,
    *,
    cartesian_order: np.ndarray | None = None,
    home: np.ndarray | None = None,
    closed: bool = True,
    dwell_s: float = 0.5,
    retract_mm: float = 60.0,
    seed: int = 0,
    iterations: int = 3000,
    feedback_rounds: int = 2,
    max_rounds: int = 20,
    setup: dict | None = None,
) -> RobotTour:
    """The three tours (Cartesian order with nearest or DP configurations, joint-space order), the
    joint-space tour's motion planning with feedback, and the program.

    Parameters
    ----------
    configs : (k, c, d) float, rad; valid : (k, c) bool (see :func:`reach_configs`)
    viewpoint_ids : (k,) int, viewpoint id of each selected stop
    cartesian_order : (k,) int, the task-space tour's order (default: 0..k-1)
    setup : dict, optional, keyword arguments of `build_program` naming the part's setup
        (``setup_index``, ``part_rpy_deg``, ``part_position_mm``, ``part_anchor``)
    """
    configs = np.asarray(configs, float)
    k, _, d = configs.shape
    _, _, v, a = axis_limits(cell, d)
    order0 = np.arange(k) if cartesian_order is None else np.asarray(cartesian_order, np.int64)
    kw = dict(home=home, closed=closed, dwell_s=dwell_s)
    nearest = tour_cartesian_nearest(configs, valid, order0, v, a, **kw)
    dp = tour_cartesian_dp(configs, valid, order0, v, a, **kw)
    js = tour_joint_space(configs, valid, v, a, initial_order=order0, max_rounds=max_rounds, **kw)

    def realise(t: TourResult):
        stops_q = configs[t.order, t.config_index]
        legs = plan_legs(cell, stops_q, home=home, closed=closed, retract_mm=retract_mm, seed=seed, iterations=iterations)
        real = float(sum(leg.time_s for leg in legs)) + dwell_s * k
        return stops_q, legs, real

    def learn(t: TourResult, legs: list[LegPlan]) -> bool:
        """Record the real times of the tour's non-direct legs; True if any."""
        seq_stop = [int(x) for x in t.order]
        seq_conf = [int(x) for x in t.config_index]
        if home is not None:
            seq_stop, seq_conf = [-1] + seq_stop, [-1] + seq_conf
            if closed:
                seq_stop, seq_conf = seq_stop + [-1], seq_conf + [-1]
        elif closed and k > 1:
            seq_stop, seq_conf = seq_stop + seq_stop[:1], seq_conf + seq_conf[:1]
        found = False
        for li, leg in enumerate(legs):
            if leg.status != "direct":
                # a failed leg is made expensive so the search avoids it
                cost = leg.time_s if leg.status != "failed" else 2.0 * leg.time_s + 60.0
                overrides[(seq_stop[li], seq_conf[li], seq_stop[li + 1], seq_conf[li + 1])] = cost
                found = True
        return found

    overrides: dict = {}
    best_t, (best_q, best_legs, best_real) = js, realise(js)
    for _ in range(feedback_rounds):
        if not learn(best_t, best_legs):
            break
        cand = tour_joint_space(
            configs, valid, v, a, initial_order=best_t.order, max_rounds=max_rounds, overrides=overrides, **kw
        )
        q2, legs2, real2 = realise(cand)
        if real2 < best_real - 1e-9:
            best_t, best_q, best_legs, best_real = cand, q2, legs2, real2
        else:
            learn(cand, legs2)
    config_index, best_q, best_legs = repair_failed_legs(
        cell, configs, valid, best_t.order, best_t.config_index, best_q, best_legs, home=home, closed=closed,
        retract_mm=retract_mm)
    motion = float(sum(leg.time_s for leg in best_legs))
    chosen = TourResult(
        order=best_t.order,
        config_index=config_index,
        leg_time_s=np.asarray([leg.time_s for leg in best_legs]),
        motion_time_s=motion,
        dwell_time_s=dwell_s * k,
        cycle_time_s=motion + dwell_s * k,
        method="joint_space_planned",
        trace_cycle_time_s=best_t.trace_cycle_time_s,
    )
    ids = np.asarray(viewpoint_ids, np.int64)[best_t.order]
    program = build_program(cell, ids, best_q, best_legs, home=home, closed=closed, dwell_s=dwell_s, **(setup or {}))
    return RobotTour(nearest, dp, js, chosen, best_legs, best_q, ids, program)
