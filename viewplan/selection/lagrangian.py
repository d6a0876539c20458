"""Lagrangian relaxation of the unicost set cover: a bound and covers, in a fixed number of iterations.

For ``min sum_j x_j  s.t.  A x >= 1, x binary`` (rows i, columns j), relaxing the
rows with multipliers ``u >= 0`` gives

    L(u) = sum_i u_i + sum_j min(0, 1 - sum_{i in j} u_i)  <=  optimum,

so every ``ceil(L(u))`` is a proven lower bound (at most the LP bound, and close
to it once the multipliers converge).  The multipliers follow the subgradient
method (Held-Wolfe-Crowder step with Beasley's halving rule) for a fixed number
of iterations; every few iterations a primal heuristic turns them into a cover:
the columns of negative reduced cost, completed by a greedy that prefers columns
covering much multiplier weight, then stripped of redundant columns (largest
reduced cost first).  Everything is deterministic (no time limit, no random
numbers): the same instance gives the same bound and cover on any machine.

Glossary: r rows, c columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp

__all__ = ["DualBound", "LagrangianResult", "lagrangian_bound", "solve_lagrangian"]

#: a Lagrangian value within this of an integer still rounds down to it when taking the ceiling
_INTEGRAL_TOL = 1e-6


@numba.njit(cache=True, nogil=True)
def _reduced_costs(u, col_ptr, col_idx, out):
    c = col_ptr.shape[0] - 1
    for j in range(c):
        s = 0.0
        for t in range(col_ptr[j], col_ptr[j + 1]):
            s += u[col_idx[t]]
        out[j] = 1.0 - s


@numba.njit(cache=True, nogil=True)
def _primal(u, rc, col_ptr, col_idx, row_ptr, row_idx):
    """A cover from the multipliers: negative reduced costs, greedy completion, redundancy removal."""
    r = row_ptr.shape[0] - 1
    c = col_ptr.shape[0] - 1
    chosen = np.zeros(c, dtype=np.bool_)
    cover = np.zeros(r, dtype=np.int64)
    for j in range(c):
        if rc[j] < 0.0:
            chosen[j] = True
            for t in range(col_ptr[j], col_ptr[j + 1]):
                cover[col_idx[t]] += 1
    # greedy completion: score = uncovered multiplier weight + a small share for the uncovered count
    score = np.zeros(c)
    count = np.zeros(c, dtype=np.int64)
    for j in range(c):
        if chosen[j]:
            continue
        for t in range(col_ptr[j], col_ptr[j + 1]):
            i = col_idx[t]
            if cover[i] == 0:
                score[j] += u[i]
                count[j] += 1
    uncovered = 0
    for i in range(r):
        if cover[i] == 0:
            uncovered += 1
    while uncovered > 0:
        best = -1
        best_val = -1.0
        for j in range(c):
            if chosen[j] or count[j] == 0:
                continue
            val = score[j] + 1e-6 * count[j]
            if val > best_val:
                best_val = val
                best = j
        if best < 0:
            break
        chosen[best] = True
        for t in range(col_ptr[best], col_ptr[best + 1]):
            i = col_idx[t]
            if cover[i] == 0:
                uncovered -= 1
                for q in range(row_ptr[i], row_ptr[i + 1]):
                    k = row_idx[q]
                    score[k] -= u[i]
                    count[k] -= 1
            cover[i] += 1
    # redundancy removal, largest reduced cost first
    members = np.flatnonzero(chosen)
    order = members[np.argsort(-rc[members], kind="mergesort")]
    for a in range(order.shape[0]):
        j = order[a]
        redundant = True
        for t in range(col_ptr[j], col_ptr[j + 1]):
            if cover[col_idx[t]] < 2:
                redundant = False
                break
        if redundant:
            chosen[j] = False
            for t in range(col_ptr[j], col_ptr[j + 1]):
                cover[col_idx[t]] -= 1
    return np.flatnonzero(chosen), uncovered == 0


@numba.njit(cache=True, nogil=True)
def _subgradient(col_ptr, col_idx, row_ptr, row_idx, iterations, primal_every, ub0, u0):
    r = row_ptr.shape[0] - 1
    c = col_ptr.shape[0] - 1
    u = u0.copy()
    rc = np.empty(c)
    g = np.empty(r)
    best_l = -1e300
    best_u = u.copy()
    best_cover = np.zeros(0, dtype=np.int64)
    ub = ub0
    lam = 2.0
    stall = 0
    for it in range(iterations):
        _reduced_costs(u, col_ptr, col_idx, rc)
        lval = 0.0
        for i in range(r):
            lval += u[i]
        for j in range(c):
            if rc[j] < 0.0:
                lval += rc[j]
        if lval > best_l + 1e-9:
            best_l = lval
            best_u[:] = u
            stall = 0
        else:
            stall += 1
            if stall >= 20:
                lam *= 0.5
                stall = 0
        if it % primal_every == 0 or it == iterations - 1:
            cols, ok = _primal(u, rc, col_ptr, col_idx, row_ptr, row_idx)
            if ok and (best_cover.shape[0] == 0 or cols.shape[0] < best_cover.shape[0]):
                best_cover = cols
                ub = float(cols.shape[0])
        if math.ceil(best_l - 1e-6) >= ub or lam < 1e-5:
            break
        # subgradient of the relaxed rows
        for i in range(r):
            g[i] = 1.0
        for j in range(c):
            if rc[j] < 0.0:
                for t in range(col_ptr[j], col_ptr[j + 1]):
                    g[col_idx[t]] -= 1.0
        norm = 0.0
        for i in range(r):
            if u[i] <= 0.0 and g[i] < 0.0:
                g[i] = 0.0
            norm += g[i] * g[i]
        if norm == 0.0:
            break
        step = lam * (1.05 * ub - lval) / norm
        for i in range(r):
            v = u[i] + step * g[i]
            u[i] = v if v > 0.0 else 0.0
    return best_l, best_u, best_cover, it + 1


@dataclass
class LagrangianResult:
    """Outcome of `solve_lagrangian`.

    Attributes
    ----------
    bound_value : float
        Best Lagrangian value max L(u) found (a lower bound on the cover size).
    lower_bound : int
        ``ceil(bound_value)``, proven.
    cover : (k,) int64
        Column positions of the smallest cover found, ascending (empty when the
        instance has no rows).
    multipliers : (r,) float64
        The multipliers of the best bound.
    iterations : int
        Subgradient iterations done (at most the limit; fewer when the bound
        met the cover or the step vanished).
    """

    bound_value: float
    lower_bound: int
    cover: np.ndarray
    multipliers: np.ndarray
    iterations: int


def solve_lagrangian(
    matrix: sp.sparray,
    *,
    iterations: int = 2000,
    primal_every: int = 10,
    upper_bound: int | None = None,
) -> LagrangianResult:
    """Lagrangian bound and covers of the unicost set cover of ``matrix`` (rows must be covered).

    Parameters
    ----------
    matrix : (r, c) sparse bool; every row has at least one column
    iterations : int
        Subgradient iterations (a deterministic limit).
    primal_every : int
        A cover is built from the multipliers every this many iterations.
    upper_bound : int, optional
        A known cover size (steers the first steps); default: c.

    Returns
    -------
    LagrangianResult
    """
    a = sp.csc_array(matrix)
    a.sort_indices()
    r, c = a.shape
    if iterations < 1 or primal_every < 1:
        raise ValueError("iterations and primal_every must be >= 1")
    if r == 0:
        return LagrangianResult(0.0, 0, np.zeros(0, dtype=np.int64), np.zeros(0), 0)
    csr = sp.csr_array(a)
    csr.sort_indices()
    if np.any(np.diff(csr.indptr) == 0):
        raise ValueError("every row must have at least one column")
    col_ptr, col_idx = a.indptr.astype(np.int64), a.indices.astype(np.int64)
    row_ptr, row_idx = csr.indptr.astype(np.int64), csr.indices.astype(np.int64)
    # start: each row's share of its cheapest covering (1 / row length)
    u0 = 1.0 / np.diff(row_ptr).astype(np.float64)
    ub0 = float(c if upper_bound is None else upper_bound)
    best_l, best_u, cover, done = _subgradient(col_ptr, col_idx, row_ptr, row_idx, int(iterations), int(primal_every), ub0, u0)
    lb = int(math.ceil(best_l - _INTEGRAL_TOL)) if best_l > -1e299 else 0
    return LagrangianResult(float(best_l), max(lb, 0), np.sort(cover).astype(np.int64), best_u, int(done))


# --- the Lagrangian bound by smoothed dual ascent ---------------------------------------------
#
# L(u) above is concave and piecewise linear in u.  Replacing each column's min(0, 1 - a_j.u) by
# -mu * softplus((a_j.u - 1) / mu) makes it smooth (and at most c * mu * log 2 lower), so that a
# quasi-Newton method climbs it far faster than subgradient steps: on the bunny's reduced cover
# (59,806 x 4,002, 2.9 M nonzeros) 300 evaluations reach 132 of the LP's 134, where 1,000
# subgradient iterations reach 118.  mu decreases in stages; every stage's end point is valued
# with the exact L, and the best is the bound, so the smoothing never enters the proof.

#: smoothing of each stage (reduced-cost units) and its share of the evaluation budget
_SMOOTHING = (0.1, 0.03, 0.01, 0.003, 0.001)
_STAGE_SHARE = (1, 1, 1, 1, 2)
#: curvature pairs the quasi-Newton direction keeps
_MEMORY = 10
#: sufficient decrease of the projected line search (Armijo)
_ARMIJO = 1e-4
#: a column whose smoothed reduced-cost excess z is below this adds nothing to the gradient
_NEGLIGIBLE = -40.0


@numba.njit(cache=True, nogil=True)
def _dual_value(u, col_ptr, col_idx):
    """The exact Lagrangian value L(u) (the proof: any u >= 0 gives a lower bound)."""
    s = 0.0
    for i in range(u.shape[0]):
        s += u[i]
    for j in range(col_ptr.shape[0] - 1):
        t = 1.0
        for q in range(col_ptr[j], col_ptr[j + 1]):
            t -= u[col_idx[q]]
        if t < 0.0:
            s += t
    return s


@numba.njit(cache=True, nogil=True)
def _smoothed(v, scale, mu, col_ptr, col_idx, grad):
    """Minus the smoothed L at u = scale * v, and its gradient in v (written into ``grad``)."""
    r = v.shape[0]
    val = 0.0
    for i in range(r):
        val += scale[i] * v[i]
        grad[i] = -1.0
    for j in range(col_ptr.shape[0] - 1):
        s = -1.0
        for q in range(col_ptr[j], col_ptr[j + 1]):
            i = col_idx[q]
            s += scale[i] * v[i]
        z = s / mu
        if z > 0.0:
            e = math.exp(-z)
            soft, sig = z + math.log1p(e), 1.0 / (1.0 + e)
        else:
            e = math.exp(z)
            soft, sig = math.log1p(e), e / (1.0 + e)
        val -= mu * soft
        if z > _NEGLIGIBLE:  # below, the column's share of the gradient is under 1e-17
            for q in range(col_ptr[j], col_ptr[j + 1]):
                grad[col_idx[q]] += sig
    for i in range(r):
        grad[i] *= scale[i]
    return -val


@numba.njit(cache=True, nogil=True)
def _direction(g, free, s_mem, y_mem, rho, newest, stored, d):
    """-H g on the free variables by the two-loop recursion over the ``stored`` newest pairs."""
    r = g.shape[0]
    for i in range(r):
        d[i] = g[i] if free[i] else 0.0
    alpha = np.zeros(s_mem.shape[0])
    for k in range(stored):
        m = (newest - k) % s_mem.shape[0]
        a = 0.0
        for i in range(r):
            a += s_mem[m, i] * d[i]
        alpha[m] = rho[m] * a
        for i in range(r):
            if free[i]:
                d[i] -= alpha[m] * y_mem[m, i]
    gamma = 1.0
    if stored > 0:
        sy = yy = 0.0
        for i in range(r):
            sy += s_mem[newest, i] * y_mem[newest, i]
            yy += y_mem[newest, i] * y_mem[newest, i]
        gamma = sy / yy
    for i in range(r):
        d[i] *= gamma
    for k in range(stored - 1, -1, -1):
        m = (newest - k) % s_mem.shape[0]
        b = 0.0
        for i in range(r):
            b += y_mem[m, i] * d[i]
        b *= rho[m]
        for i in range(r):
            if free[i]:
                d[i] += (alpha[m] - b) * s_mem[m, i]
    for i in range(r):
        d[i] = -d[i]


@numba.njit(cache=True, nogil=True)
def _climb(v, scale, mu, evaluations, memory, col_ptr, col_idx, progress):
    """Projected quasi-Newton (L-BFGS on the free variables, v >= 0) on the smoothed dual, for at
    most ``evaluations`` function evaluations; ``v`` is moved in place.  ``progress[0]`` (int64)
    is advanced by one at every evaluation (for a progress line; never read here)."""
    r = v.shape[0]
    g, gn, d, vn = np.empty(r), np.empty(r), np.empty(r), np.empty(r)
    free = np.empty(r, dtype=np.bool_)
    s_mem, y_mem, rho = np.zeros((memory, r)), np.zeros((memory, r)), np.zeros(memory)
    f = _smoothed(v, scale, mu, col_ptr, col_idx, g)
    # an int64, not the literal 0: a callee typed with a literal argument is compiled a second time
    used, newest, stored = 1, memory - 1, np.int64(0)
    while used < evaluations:
        for i in range(r):
            free[i] = v[i] > 0.0 or g[i] < 0.0
        _direction(g, free, s_mem, y_mem, rho, newest, stored, d)
        gd = 0.0
        for i in range(r):
            gd += g[i] * d[i]
        if gd >= 0.0 or stored == 0:  # no curvature yet, or not a descent: a scaled gradient step
            gn2 = vv = 0.0
            for i in range(r):
                d[i] = -g[i] if free[i] else 0.0
                gn2 += d[i] * d[i]
                vv += v[i] * v[i]
            if gn2 == 0.0:
                break
            step = 0.1 * math.sqrt(vv / gn2) if vv > 0.0 else 1.0 / math.sqrt(gn2)
            for i in range(r):
                d[i] *= step
            stored = 0
        t, fn = 1.0, f
        while used < evaluations:
            decrease = 0.0
            for i in range(r):
                x = v[i] + t * d[i]
                vn[i] = x if x > 0.0 else 0.0
                decrease += g[i] * (vn[i] - v[i])
            fn = _smoothed(vn, scale, mu, col_ptr, col_idx, gn)
            used += 1
            progress[0] += 1
            if fn <= f + _ARMIJO * decrease:
                break
            t *= 0.5
        if fn > f:  # the budget ended inside a failed line search
            break
        sy = yy = 0.0
        newest = (newest + 1) % memory
        for i in range(r):
            s_mem[newest, i] = vn[i] - v[i]
            y_mem[newest, i] = gn[i] - g[i]
            sy += s_mem[newest, i] * y_mem[newest, i]
            yy += y_mem[newest, i] * y_mem[newest, i]
            v[i] = vn[i]
            g[i] = gn[i]
        f = fn
        if sy > 1e-12 * yy and yy > 0.0:
            rho[newest] = 1.0 / sy
            stored = min(stored + 1, memory)
        else:
            newest = (newest - 1) % memory
    return used


@dataclass
class DualBound:
    """Outcome of `lagrangian_bound`.

    Attributes
    ----------
    bound_value : float
        The exact Lagrangian value L(u) of the best multipliers found (a lower bound on the cover size).
    lower_bound : int
        ``ceil(bound_value)``, proven.
    multipliers : (r,) float64
        Those multipliers u >= 0.
    evaluations : int
        Smoothed-dual evaluations spent (each two passes over the nonzeros).
    stage_values : tuple of float
        L(u) at the start and at the end of every smoothing stage.
    """

    bound_value: float
    lower_bound: int
    multipliers: np.ndarray
    evaluations: int
    stage_values: tuple[float, ...]


def lagrangian_bound(matrix: sp.sparray, *, evaluations: int = 300, progress: np.ndarray | None = None) -> DualBound:
    """A proven lower bound on the unicost set cover of ``matrix``, by smoothed dual ascent.

    The multipliers start at each row's cheapest share of a column (``u_i = min 1/|column|`` over
    the columns covering row i: dual feasible, L(u) = sum u), then climb the smoothed dual (see
    `_SMOOTHING`) with a projected quasi-Newton method, in variables scaled by one over the root
    of each row's column count.  The limit is a number of evaluations, not a time: the same
    instance gives the same bound on any machine (no random numbers, no threads, no BLAS).

    Parameters
    ----------
    matrix : (r, c) sparse bool; every row has at least one column
    evaluations : int
        Smoothed-dual evaluations in all (each two passes over the nonzeros), shared among the
        smoothing stages by `_STAGE_SHARE`.
    progress : (2,) int64, optional
        Written while it runs, for a progress line read from another thread: evaluations done
        (the start's included) and the evaluations planned in all; never read here, so the
        bound is the same with or without.

    Returns
    -------
    DualBound
    """
    if evaluations < len(_SMOOTHING):
        raise ValueError(f"evaluations must be >= {len(_SMOOTHING)}")
    a = sp.csc_array(matrix)
    a.sort_indices()
    r = a.shape[0]
    if r == 0:
        return DualBound(0.0, 0, np.zeros(0), 0, ())
    col_ptr, col_idx = a.indptr.astype(np.int64), a.indices.astype(np.int64)
    row_len = np.bincount(col_idx, minlength=r)
    if np.any(row_len == 0):
        raise ValueError("every row must have at least one column")
    u = np.full(r, np.inf)
    np.minimum.at(u, col_idx, np.repeat(1.0 / np.maximum(np.diff(col_ptr), 1), np.diff(col_ptr)))
    scale = 1.0 / np.sqrt(row_len.astype(np.float64))
    v = u / scale
    best_l, best_u = float(_dual_value(u, col_ptr, col_idx)), u
    values, used = [best_l], 0
    share = np.asarray(_STAGE_SHARE, dtype=np.int64)
    budgets = np.maximum(1, (int(evaluations) * share) // share.sum())
    progress = np.zeros(2, dtype=np.int64) if progress is None else progress
    progress[0], progress[1] = 0, int(budgets.sum())
    for mu, budget in zip(_SMOOTHING, budgets):
        progress[0] = used
        used += int(_climb(v, scale, float(mu), int(budget), _MEMORY, col_ptr, col_idx, progress))
        progress[0] = used
        u = scale * v
        value = float(_dual_value(u, col_ptr, col_idx))
        values.append(value)
        if value > best_l:
            best_l, best_u = value, u.copy()
    lb = int(math.ceil(best_l - _INTEGRAL_TOL))
    return DualBound(best_l, max(lb, 0), best_u, used, tuple(values))
