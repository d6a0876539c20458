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

__all__ = ["LagrangianResult", "solve_lagrangian"]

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
