"""What a planned tour costs when only some of its stops are kept (the coverage-cost curve).

The kept stops are visited in the planned tour's order, skipping the others: the Cartesian
length is exact on the plan's collision-free distance matrix; the arm's cycle time is an
estimate, the direct joint moves between the kept stops' planned configurations (trapezoid
profiles, the slowest joint decides) scaled by the plan's own ratio of planned motion time to
the same direct estimate over all its stops (detours, retracts), plus the dwell per stop.

Glossary: n stops, k kept.
"""

from __future__ import annotations

import numpy as np

from viewplan.robot.timing import leg_time

__all__ = ["subset_tour_length_mm", "subset_cycle_time_s"]


def subset_tour_length_mm(distances_mm: np.ndarray, order: np.ndarray, keep: np.ndarray, *, closed: bool) -> float:
    """Length (mm) of the planned tour over the kept stops only, in the planned order.

    Parameters
    ----------
    distances_mm : (n, n) float, collision-free distances between stops
    order : (n,) int, the planned visiting order (stop indices)
    keep : (n,) bool, stops kept (a home stop among them stays where it is)
    closed : whether the tour returns to its first stop
    """
    d = np.asarray(distances_mm, dtype=np.float64)
    order = np.asarray(order, dtype=np.int64)
    keep = np.asarray(keep, dtype=bool)
    if d.ndim != 2 or d.shape[0] != d.shape[1] or keep.shape != (d.shape[0],):
        raise ValueError(f"distances_mm must be (n, n) and keep (n,), got {d.shape} and {keep.shape}")
    seq = order[keep[order]]
    if seq.size < 2:
        return 0.0
    length = float(d[seq[:-1], seq[1:]].sum())
    return length + (float(d[seq[-1], seq[0]]) if closed else 0.0)


def _direct_s(q: np.ndarray, v_max: np.ndarray, a_max: np.ndarray, closed: bool) -> float:
    if q.shape[0] < 2:
        return 0.0
    seq = np.vstack([q, q[:1]]) if closed else q
    return float(leg_time(seq[:-1], seq[1:], v_max, a_max).sum())


def subset_cycle_time_s(
    stops_q: np.ndarray,
    keep: np.ndarray,
    v_max: np.ndarray,
    a_max: np.ndarray,
    *,
    motion_time_s: float,
    dwell_per_stop_s: float,
    closed: bool,
) -> float:
    """Estimated cycle time (s) of the arm's planned tour over the kept stops.

    Parameters
    ----------
    stops_q : (n, d) float, rad, each stop's planned configuration in visiting order
    keep : (n,) bool, in visiting order
    v_max, a_max : (d,) float, joint speed (rad/s) and acceleration (rad/s^2) limits
    motion_time_s : the planned tour's motion time over all n stops
    dwell_per_stop_s : the dwell at each stop
    closed : whether the tour returns to its start
    """
    q = np.asarray(stops_q, dtype=np.float64)
    keep = np.asarray(keep, dtype=bool)
    if q.ndim != 2 or keep.shape != (q.shape[0],):
        raise ValueError(f"stops_q must be (n, d) and keep (n,), got {q.shape} and {keep.shape}")
    full = _direct_s(q, v_max, a_max, closed)
    scale = float(motion_time_s) / full if full > 0 else 1.0
    return scale * _direct_s(q[keep], v_max, a_max, closed) + float(dwell_per_stop_s) * int(keep.sum())
