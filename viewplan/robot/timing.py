"""Motion time of joint-space moves: per-joint trapezoidal velocity profiles, the slowest joint decides.

A joint moving ``D`` rad with speed limit ``v`` and acceleration limit ``a`` (starting and
ending at rest) takes ``D / v + v / a`` if it reaches full speed (``D >= v^2 / a``), else
``2 sqrt(D / a)`` (triangular profile).  A leg's time is the largest joint time; joints
move synchronised (each scaled to end together), as a robot controller's ``movej`` does.
A turntable is one more axis (a 7th column) with its own limits.
"""

from __future__ import annotations


import numpy as np

__all__ = ["trapezoid_time", "leg_time", "pairwise_leg_times", "path_time", "synchronised_speed"]


def trapezoid_time(distance: np.ndarray, v_max: np.ndarray, a_max: np.ndarray) -> np.ndarray:
    """Time (s) of rest-to-rest moves of ``|distance|`` (rad) under ``v_max`` (rad/s), ``a_max`` (rad/s^2); broadcasts."""
    d = np.abs(np.asarray(distance, dtype=np.float64))
    v = np.asarray(v_max, dtype=np.float64)
    a = np.asarray(a_max, dtype=np.float64)
    full = d >= v * v / a
    return np.where(full, d / v + v / a, 2.0 * np.sqrt(d / a))


def leg_time(q0: np.ndarray, q1: np.ndarray, v_max: np.ndarray, a_max: np.ndarray) -> np.ndarray:
    """(..., d), (..., d) joint vectors -> (...,) s: the slowest joint's trapezoid time."""
    return np.max(trapezoid_time(np.asarray(q1) - np.asarray(q0), v_max, a_max), axis=-1)


def pairwise_leg_times(qa: np.ndarray, qb: np.ndarray, v_max: np.ndarray, a_max: np.ndarray) -> np.ndarray:
    """(ca, d) x (cb, d) -> (ca, cb) leg times, s."""
    return leg_time(np.asarray(qa)[:, None, :], np.asarray(qb)[None, :, :], v_max, a_max)


def path_time(waypoints: np.ndarray, v_max: np.ndarray, a_max: np.ndarray) -> float:
    """(w, d) waypoints visited with a stop at each -> total time, s (0 for w < 2)."""
    w = np.asarray(waypoints, dtype=np.float64)
    if w.shape[0] < 2:
        return 0.0
    return float(np.sum(leg_time(w[:-1], w[1:], v_max, a_max)))


def synchronised_speed(q0: np.ndarray, q1: np.ndarray, v_max: np.ndarray, a_max: np.ndarray) -> tuple[float, float]:
    """Speed and acceleration (rad/s, rad/s^2) to give a controller's ``movej`` for this move.

    ``movej(q, a, v)`` applies ``a`` and ``v`` to the joint that moves furthest and scales the
    others; the values returned keep every joint within its own limits:
    ``v = min_j v_j * D_max / D_j`` (and the same for ``a``), capped at the leading joint's limit.
    For equal limits on all joints (UR5e) they are the joints' limits and the controller's
    time equals :func:`leg_time`; otherwise the controller's time is at least it.
    """
    d = np.abs(np.asarray(q1, float) - np.asarray(q0, float))
    v = np.asarray(v_max, float)
    a = np.asarray(a_max, float)
    dmax = float(np.max(d)) if d.size else 0.0
    if dmax <= 0.0:
        return float(np.min(v)), float(np.min(a))
    moving = d > 1e-12
    scale = dmax / d[moving]
    return float(np.min(v[moving] * scale)), float(np.min(a[moving] * scale))
