"""Deterministic numerical inverse kinematics of a URDF chain (any arm).

Damped least squares (Levenberg-Marquardt on the tip's 6-D pose error) from a fixed, seeded
set of starting configurations, vectorised over targets and seeds, joint limits enforced by
clipping every step; converged solutions (position within ``NUMERIC_TOL_M``, rotation within
``NUMERIC_TOL_RAD``) are deduplicated (no joint more than ``DEDUP_RAD`` apart, angles compared
modulo a turn).  For a redundant arm (n > 6) the redundancy is sampled: joint
``redundant_joint`` is held at values ``redundancy_step_deg`` apart across its limits and the
others solved, so the branches cover the self-motion at that step.  Deterministic: the seeds
come from ``numpy.random.default_rng(seed)``, the iteration count is fixed.
"""

from __future__ import annotations

import math

import numpy as np

from viewplan.robot.urdf import UrdfChain, chain_fk, chain_jacobian

__all__ = ["NUMERIC_TOL_M", "NUMERIC_TOL_RAD", "DEDUP_RAD", "ik_numeric"]

#: numerical IK convergence: position (m) and rotation (rad)
NUMERIC_TOL_M = 1e-9
NUMERIC_TOL_RAD = 1e-9
#: two solutions closer than this in every joint (rad, modulo a turn) are one
DEDUP_RAD = 1e-4


def _pose_error(T: np.ndarray, T_goal: np.ndarray) -> np.ndarray:
    """(..., 6): position error (m) and rotation error (axis-angle, rad) in the base frame."""
    dp = T_goal[..., :3, 3] - T[..., :3, 3]
    R = T_goal[..., :3, :3] @ np.swapaxes(T[..., :3, :3], -1, -2)
    vee = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    ang = np.arccos(cos)
    s = np.sin(ang)
    scale = np.where(s > 1e-9, ang / (2 * np.where(s > 1e-9, s, 1.0)), 0.5)
    dr = vee * scale[..., None]
    near_pi = ang > math.pi - 1e-6  # vee vanishes at pi: fall back to the diagonal
    if np.any(near_pi):
        diag = np.sqrt(np.clip((np.diagonal(R, axis1=-2, axis2=-1) + 1) / 2, 0, 1)) * math.pi
        dr = np.where(near_pi[..., None], diag, dr)
    return np.concatenate([dp, dr], axis=-1)


def _solve_dls(chain, q, T_goal, lo, hi, free, iterations):
    """Damped least squares on (..., n) starts; joints where ``free`` is False stay put."""
    lam = 1e-3
    for _ in range(iterations):
        e = _pose_error(chain_fk(chain, q), T_goal)  # (..., 6)
        J = chain_jacobian(chain, q) * free  # (..., 6, n)
        JJt = J @ np.swapaxes(J, -1, -2) + lam * np.eye(6)
        dq = np.einsum("...ji,...j->...i", J, np.linalg.solve(JJt, e[..., None])[..., 0])
        step = np.max(np.abs(dq), axis=-1, keepdims=True)
        dq = dq * np.minimum(1.0, 0.5 / np.maximum(step, 1e-300))  # at most 0.5 rad a step
        q = np.clip(q + dq, lo, hi)
    e = _pose_error(chain_fk(chain, q), T_goal)
    ok = (np.linalg.norm(e[..., :3], axis=-1) <= NUMERIC_TOL_M) & (np.linalg.norm(e[..., 3:], axis=-1) <= NUMERIC_TOL_RAD)
    return q, ok


def _dedup(q: np.ndarray, ok: np.ndarray, branches: int) -> tuple[np.ndarray, np.ndarray]:
    """(s, n), (s,) -> (branches, n), (branches,): distinct converged solutions, first kept."""
    out = np.full((branches, q.shape[-1]), np.nan)
    keep = np.zeros(branches, bool)
    k = 0
    for i in np.flatnonzero(ok):
        if k and np.any(np.all(np.abs(np.mod(out[:k] - q[i] + math.pi, 2 * math.pi) - math.pi) < DEDUP_RAD, axis=1)):
            continue
        if k == branches:
            break
        out[k], keep[k] = q[i], True
        k += 1
    return out, keep


def ik_numeric(
    chain: UrdfChain,
    T_base_tip: np.ndarray,
    *,
    seeds: int = 32,
    seed: int = 0,
    iterations: int = 60,
    branches: int = 16,
    redundant_joint: int = 2,
    redundancy_step_deg: float = 30.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Every IK branch the seeded starts find, deduplicated.

    Parameters
    ----------
    chain : UrdfChain
    T_base_tip : (m, 4, 4) float, m
    seeds : starting configurations (uniform within the limits, ``default_rng(seed)``)
    iterations : damped-least-squares steps from each start (a fixed work limit)
    branches : most distinct solutions returned per target
    redundant_joint : for n > 6, the joint (0-based) held at sampled values
    redundancy_step_deg : spacing of those values across the joint's limits, deg

    Returns
    -------
    q : (m, branches, n) float, rad (m for prismatic joints); NaN where no branch
    found : (m, branches) bool; every found branch's FK is the target within
        ``NUMERIC_TOL_M`` and ``NUMERIC_TOL_RAD``, and every joint is inside its limits
    """
    T = np.asarray(T_base_tip, float).reshape(-1, 4, 4)
    if not np.all(np.isfinite(T)):
        raise ValueError("target poses must be finite")
    n = chain.dof
    lo = np.maximum(chain.q_min, -2 * math.pi)
    hi = np.minimum(chain.q_max, 2 * math.pi)
    starts = lo + (hi - lo) * np.random.default_rng(seed).random((seeds, n))  # (s, n)
    free = np.ones(n)
    if n > 6:
        j = redundant_joint
        span = hi[j] - lo[j]
        count = max(1, int(math.floor(span / math.radians(redundancy_step_deg))) + 1)
        values = lo[j] + (span - (count - 1) * math.radians(redundancy_step_deg)) / 2 + math.radians(redundancy_step_deg) * np.arange(count)
        starts = np.repeat(starts[None], count, axis=0)
        starts[:, :, j] = values[:, None]
        starts = starts.reshape(-1, n)
        free[j] = 0.0
    q0 = np.broadcast_to(starts, (T.shape[0],) + starts.shape).copy()  # (m, s, n)
    q, ok = _solve_dls(chain, q0, T[:, None], lo, hi, free, iterations)
    out = np.full((T.shape[0], branches, n), np.nan)
    found = np.zeros((T.shape[0], branches), bool)
    for i in range(T.shape[0]):
        out[i], found[i] = _dedup(q[i], ok[i], branches)
    return out, found
