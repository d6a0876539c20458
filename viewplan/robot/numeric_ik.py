"""Deterministic numerical inverse kinematics of a URDF chain (any arm).

Damped least squares (Levenberg-Marquardt on the tip's 6-D pose error) from a fixed, seeded
set of starting configurations, joint limits enforced by clipping every step, at most
``MAX_STEP_RAD`` per joint a step.  The damping is the squared error (position m, rotation
weighted ``ROT_WEIGHT_M`` m per rad), capped at ``DAMPING``: robust far from the goal,
quadratic near it.  A start has converged when the position is within ``NUMERIC_TOL_M`` and the
rotation within ``NUMERIC_TOL_RAD``; it is given up when the limits hold it still, or when it is
still ``ABANDON_ERROR_M`` from the goal after ``ABANDON_AT`` steps (on the Panda every start
that converged was within a millimetre by then).  Converged solutions are deduplicated (no
joint more than ``DEDUP_RAD`` apart, angles compared modulo a turn), and a target stops trying
starts once it holds ``branches`` distinct solutions; a target outside the sphere its tip cannot
leave tries none.

For a redundant arm (n > 6) the redundancy is sampled: joint ``redundant_joint`` is held at
values ``redundancy_step_deg`` apart, centred in its limits, and the other joints solved, so
the solutions are points of the self-motion at that step.  The starts are taken seed by seed
and, within a seed, across the held values, so the first solutions kept lie at different
values of the held joint.

Deterministic: the seeds come from ``numpy.random.default_rng(seed)``, the iteration count is
a fixed work limit and the starts are tried in a fixed order.  The solver is one numba kernel
(1-2 us a step on one core).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from viewplan.robot._matrix4 import matmul4_into
from viewplan.robot.urdf import UrdfChain

__all__ = ["NUMERIC_TOL_M", "NUMERIC_TOL_RAD", "DEDUP_RAD", "DAMPING", "MAX_STEP_RAD", "ABANDON_AT", "ABANDON_ERROR_M",
           "ROT_WEIGHT_M", "ik_numeric", "redundancy_values"]

#: numerical IK convergence: position (m) and rotation (rad)
NUMERIC_TOL_M = 1e-9
NUMERIC_TOL_RAD = 1e-9
#: two solutions closer than this in every joint (rad, modulo a turn) are one
DEDUP_RAD = 1e-4
#: the most damping added to J J^T (the Levenberg-Marquardt term)
DAMPING = 1e-3
#: the largest joint change of one step, rad (m for a prismatic joint)
MAX_STEP_RAD = 0.5
#: a start still this far from its goal after ``ABANDON_AT`` steps is given up (position m plus
#: ``ROT_WEIGHT_M`` m per rad of rotation)
ABANDON_AT = 30
ABANDON_ERROR_M = 0.05
ROT_WEIGHT_M = 0.1

_KIND_CODE = {"fixed": 0, "revolute": 1, "prismatic": 2}


@numba.njit(cache=True, nogil=True)
def _tip_and_jacobian(origins, axes, kinds, dof_index, q, free, T, J, W, P, tmp, M):
    """T (4, 4) <- the tip pose of q (n,); J (6, n) <- its geometric Jacobian (columns where free is 0 zeroed).

    W, P (n, 3), tmp, M (4, 4): work space (each joint's axis and a point on it, products).
    """
    k = kinds.shape[0]
    n = q.shape[0]
    for i in range(4):
        for j in range(4):
            T[i, j] = 1.0 if i == j else 0.0
    for e in range(k):
        matmul4_into(T, origins[e], tmp)
        T[:, :] = tmp
        if kinds[e] == 0:
            continue
        d = dof_index[e]
        x, y, z = axes[e, 0], axes[e, 1], axes[e, 2]
        M[:, :] = 0.0
        M[3, 3] = 1.0
        if kinds[e] == 2:
            M[0, 0] = M[1, 1] = M[2, 2] = 1.0
            M[0, 3] = q[d] * x
            M[1, 3] = q[d] * y
            M[2, 3] = q[d] * z
        else:
            s_, c_ = math.sin(q[d]), math.cos(q[d])
            v = 1.0 - c_
            M[0, 0] = c_ + x * x * v
            M[0, 1] = x * y * v - z * s_
            M[0, 2] = x * z * v + y * s_
            M[1, 0] = y * x * v + z * s_
            M[1, 1] = c_ + y * y * v
            M[1, 2] = y * z * v - x * s_
            M[2, 0] = z * x * v - y * s_
            M[2, 1] = z * y * v + x * s_
            M[2, 2] = c_ + z * z * v
        matmul4_into(T, M, tmp)
        T[:, :] = tmp
        for i in range(3):
            W[d, i] = T[i, 0] * x + T[i, 1] * y + T[i, 2] * z
            P[d, i] = T[i, 3]
    for e in range(k):
        if kinds[e] == 0:
            continue
        d = dof_index[e]
        w0, w1, w2 = W[d, 0], W[d, 1], W[d, 2]
        if kinds[e] == 2:
            J[0, d], J[1, d], J[2, d] = w0, w1, w2
            J[3, d] = J[4, d] = J[5, d] = 0.0
        else:
            r0, r1, r2 = T[0, 3] - P[d, 0], T[1, 3] - P[d, 1], T[2, 3] - P[d, 2]
            J[0, d] = w1 * r2 - w2 * r1
            J[1, d] = w2 * r0 - w0 * r2
            J[2, d] = w0 * r1 - w1 * r0
            J[3, d], J[4, d], J[5, d] = w0, w1, w2
        if free[d] == 0.0:
            for i in range(6):
                J[i, d] = 0.0


@numba.njit(cache=True, nogil=True)
def _pose_error_kernel(T, G, err):
    """err (6,) <- position error (m) and rotation error (axis-angle, rad) of T against the goal G, base frame."""
    for i in range(3):
        err[i] = G[i, 3] - T[i, 3]
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            s = 0.0
            for m in range(3):
                s += G[i, m] * T[j, m]
            R[i, j] = s
    v0, v1, v2 = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    c = min(1.0, max(-1.0, (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) / 2.0))
    ang = math.acos(c)
    s = math.sin(ang)
    if ang > math.pi - 1e-6:  # the vee vanishes at pi: the axis from the diagonal
        err[3] = math.sqrt(min(1.0, max(0.0, (R[0, 0] + 1.0) / 2.0))) * math.pi
        err[4] = math.sqrt(min(1.0, max(0.0, (R[1, 1] + 1.0) / 2.0))) * math.pi
        err[5] = math.sqrt(min(1.0, max(0.0, (R[2, 2] + 1.0) / 2.0))) * math.pi
        return
    scale = ang / (2.0 * s) if s > 1e-9 else 0.5
    err[3], err[4], err[5] = v0 * scale, v1 * scale, v2 * scale


@numba.njit(cache=True, nogil=True)
def _solve6(A, b, x):
    """x (6,) <- A^-1 b for the symmetric positive definite A (6, 6) (Cholesky)."""
    L = np.zeros((6, 6))
    for i in range(6):
        for j in range(i + 1):
            s = A[i, j]
            for m in range(j):
                s -= L[i, m] * L[j, m]
            if i == j:
                L[i, i] = math.sqrt(max(s, 1e-300))
            else:
                L[i, j] = s / L[j, j]
    y = np.empty(6)
    for i in range(6):
        s = b[i]
        for m in range(i):
            s -= L[i, m] * y[m]
        y[i] = s / L[i, i]
    for i in range(5, -1, -1):
        s = y[i]
        for m in range(i + 1, 6):
            s -= L[m, i] * x[m]
        x[i] = s / L[i, i]


@numba.njit(cache=True, nogil=True)
def _ik_kernel(origins, axes, kinds, dof_index, goals, starts, lo, hi, free, iterations, tol_m, tol_rad,
               damping, max_step, dedup_rad, abandon_at, abandon_err, out_q, out_ok):
    """out_q (m, b, n), out_ok (m, b) <- the first b distinct converged solutions of each goal (m, 4, 4)."""
    m_count = goals.shape[0]
    s_count, n = starts.shape
    branches = out_q.shape[1]
    T = np.empty((4, 4))
    J = np.empty((6, n))
    err = np.empty(6)
    A = np.empty((6, 6))
    x = np.empty(6)
    dq = np.empty(n)
    q = np.empty(n)
    W = np.empty((n, 3))
    P = np.empty((n, 3))
    tmp = np.empty((4, 4))
    M = np.empty((4, 4))
    two_pi = 2.0 * math.pi
    for g in range(m_count):
        G = goals[g]
        found = 0
        for s in range(s_count):
            for d in range(n):
                q[d] = starts[s, d]
            converged = False
            for it in range(iterations + 1):
                _tip_and_jacobian(origins, axes, kinds, dof_index, q, free, T, J, W, P, tmp, M)
                _pose_error_kernel(T, G, err)
                ep = math.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
                er = math.sqrt(err[3] ** 2 + err[4] ** 2 + err[5] ** 2)
                if ep <= tol_m and er <= tol_rad:
                    converged = True
                    break
                if it == iterations or (it == abandon_at and ep + ROT_WEIGHT_M * er > abandon_err):
                    break
                lam = min(damping, ep * ep + (ROT_WEIGHT_M * er) ** 2) + 1e-12  # less damping near the goal
                for i in range(6):
                    for j in range(6):
                        acc = 0.0
                        for d in range(n):
                            acc += J[i, d] * J[j, d]
                        A[i, j] = acc + (lam if i == j else 0.0)
                _solve6(A, err, x)
                big = 0.0
                for d in range(n):
                    acc = 0.0
                    for i in range(6):
                        acc += J[i, d] * x[i]
                    dq[d] = acc
                    big = max(big, abs(acc))
                f = min(1.0, max_step / big) if big > 0.0 else 1.0
                moved = 0.0
                for d in range(n):
                    new = min(hi[d], max(lo[d], q[d] + f * dq[d]))
                    moved = max(moved, abs(new - q[d]))
                    q[d] = new
                if moved < 1e-12:  # held at the limits: this start goes nowhere
                    break
            if not converged:
                continue
            dup = False
            for b in range(found):
                same = True
                for d in range(n):
                    diff = (out_q[g, b, d] - q[d] + math.pi) % two_pi - math.pi
                    if abs(diff) >= dedup_rad:
                        same = False
                        break
                if same:
                    dup = True
                    break
            if dup:
                continue
            for d in range(n):
                out_q[g, found, d] = q[d]
            out_ok[g, found] = True
            found += 1
            if found == branches:
                break


def redundancy_values(chain: UrdfChain, redundant_joint: int, redundancy_step_deg: float) -> np.ndarray:
    """(v,) float, rad: the values a redundant arm's held joint takes, ``redundancy_step_deg`` apart, centred in its limits."""
    lo = max(float(chain.q_min[redundant_joint]), -2 * math.pi)
    hi = min(float(chain.q_max[redundant_joint]), 2 * math.pi)
    step = math.radians(redundancy_step_deg)
    count = max(1, int(math.floor((hi - lo) / step + 1e-9)) + 1)
    return lo + ((hi - lo) - (count - 1) * step) / 2 + step * np.arange(count)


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
    seeds : starting configurations (uniform within the limits, ``default_rng(seed)``); for a
        redundant arm, each is tried at every held value of ``redundant_joint``
    iterations : damped-least-squares steps from each start (a fixed work limit)
    branches : most distinct solutions returned per target (the first found)
    redundant_joint : for n > 6, the joint (0-based) held at sampled values
    redundancy_step_deg : spacing of those values across the joint's limits, deg

    Returns
    -------
    q : (m, branches, n) float, rad (m for prismatic joints); NaN where no branch
    found : (m, branches) bool; every found branch's FK is the target within
        ``NUMERIC_TOL_M`` and ``NUMERIC_TOL_RAD``, and every joint is inside its limits
    """
    T = np.ascontiguousarray(np.asarray(T_base_tip, float).reshape(-1, 4, 4))
    if not np.all(np.isfinite(T)):
        raise ValueError("target poses must be finite")
    if not redundancy_step_deg > 0:
        raise ValueError(f"redundancy_step_deg must be positive, got {redundancy_step_deg}")
    n = chain.dof
    lo = np.maximum(chain.q_min, -2 * math.pi)
    hi = np.minimum(chain.q_max, 2 * math.pi)
    starts = lo + (hi - lo) * np.random.default_rng(seed).random((seeds, n))  # (s, n)
    free = np.ones(n)
    if n > 6:
        j = redundant_joint
        values = redundancy_values(chain, j, redundancy_step_deg)
        starts = np.repeat(starts[:, None], values.size, axis=1)  # (s, v, n): seed by seed, across the values
        starts[:, :, j] = values[None, :]
        starts = starts.reshape(-1, n)
        free[j] = 0.0
    kinds = np.array([_KIND_CODE[k] for k in chain.kinds], np.int64)
    out = np.full((T.shape[0], branches, n), np.nan)
    found = np.zeros((T.shape[0], branches), bool)
    centre, reach = _reach_sphere(chain)
    near = np.flatnonzero(np.linalg.norm(T[:, :3, 3] - centre, axis=1) <= reach)  # the others are out of reach
    if near.size:
        q_near, ok_near = out[near], found[near]
        _ik_kernel(np.ascontiguousarray(chain.origins, dtype=np.float64), np.ascontiguousarray(chain.axes, dtype=np.float64),
                   kinds, np.asarray(chain.dof_index, np.int64), np.ascontiguousarray(T[near]), np.ascontiguousarray(starts),
                   np.ascontiguousarray(lo, dtype=np.float64), np.ascontiguousarray(hi, dtype=np.float64), free,
                   int(iterations), NUMERIC_TOL_M, NUMERIC_TOL_RAD, DAMPING, MAX_STEP_RAD, DEDUP_RAD, ABANDON_AT,
                   ABANDON_ERROR_M, q_near, ok_near)
        out[near], found[near] = q_near, ok_near
    return out, found


def _reach_sphere(chain: UrdfChain) -> tuple[np.ndarray, float]:
    """A sphere no tip pose lies outside: centre (3,) m and radius m.

    The first movable joint's origin lies on its axis and so stays put; from it the tip is at
    most the sum of the lengths of the later elements' offsets (and prismatic travel) away.
    """
    first = int(np.flatnonzero(np.asarray(chain.dof_index) >= 0)[0])
    T = np.eye(4)
    for e in range(first + 1):
        T = T @ chain.origins[e]
    radius = 0.0
    for e in range(first + 1, len(chain.kinds)):
        radius += float(np.linalg.norm(chain.origins[e][:3, 3]))
        if chain.kinds[e] == "prismatic":
            d = chain.dof_index[e]
            radius += max(abs(float(chain.q_min[d])), abs(float(chain.q_max[d])))
    return T[:3, 3], radius * (1 + 1e-9) + 1e-9
