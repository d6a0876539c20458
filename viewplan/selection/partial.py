"""Partial covers: the fewest viewpoints that measure a given share of the measurable area.

The coverage-cost curve asks, for a target share ``t`` of the measurable area ``A``, for the
fewest viewpoints whose measured area is at least ``t A``.  A cover is built from a pool of
viewpoints in a priority order (a method's full cover ordered by area added, or every
viewpoint by Method 1's greedy): the shortest prefix of the greedy order that reaches the
target, then stripped of every viewpoint the target does not need (last picked first).

The proven lower bound is the Lagrangian relaxation of the partial cover

    min sum_j x_j  s.t.  sum_i a_i y_i >= t A,  y_i <= sum_{j in i} x_j,  x binary, 0 <= y <= 1,

relaxing the coupling rows with multipliers ``u >= 0``:

    L(u) = sum_j min(0, 1 - sum_{i in j} u_i) + min { sum_i u_i y_i : sum_i a_i y_i >= t A, 0 <= y <= 1 },

the second term a fractional knapsack (rows by ``u_i / a_i`` ascending).  Every
``ceil(L(u))`` is a proven lower bound; the multipliers follow the subgradient method for a
fixed number of iterations (deterministic, no time limit).

Glossary: e elements (rows), p viewpoints (columns), k selected.
"""

from __future__ import annotations

import math
from typing import Callable
from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp

from viewplan._sort import float_order
from viewplan.selection.greedy import SelectionResult, as_measurable, coverage_counts, select_greedy

__all__ = ["CURVE_TARGETS", "CurvePoint", "curve_bound_iterations", "curve_progress_total", "select_partial_cover", "greedy_order_of", "bound_partial_cover", "coverage_curve"]

#: the target shares of the measurable area the curve reports (fractions)
CURVE_TARGETS: tuple[float, ...] = (0.90, 0.95, 0.98, 0.99, 0.995, 1.0)

#: a covered area within this share of the measurable area counts as reaching the target
_AREA_TOL = 1e-12
#: a Lagrangian value within this of an integer still rounds down to it when taking the ceiling
_INTEGRAL_TOL = 1e-6


def _check_target(target_area_fraction: float) -> float:
    t = float(target_area_fraction)
    if not (math.isfinite(t) and 0.0 < t <= 1.0):
        raise ValueError(f"target_area_fraction must be in (0, 1], got {target_area_fraction!r}")
    return t


def _prune(m: sp.csc_array, area: np.ndarray, chosen: np.ndarray, need: float) -> np.ndarray:
    """``chosen`` without every viewpoint whose own area the target does not need (last first)."""
    counts = coverage_counts(m, chosen).astype(np.int64)
    covered = float(area[counts > 0].sum())
    keep = np.ones(chosen.size, dtype=bool)
    for t in range(chosen.size - 1, -1, -1):
        j = chosen[t]
        rows = m.indices[m.indptr[j]: m.indptr[j + 1]]
        alone = float(area[rows[counts[rows] == 1]].sum())
        if covered - alone >= need:
            keep[t] = False
            counts[rows] -= 1
            covered -= alone
    return chosen[keep]


def select_partial_cover(
    measurable: sp.sparray,
    element_area: np.ndarray,
    target_area_fraction: float,
    *,
    pool_index: np.ndarray | None = None,
    greedy_order: tuple[np.ndarray, np.ndarray] | None = None,
) -> SelectionResult:
    """The fewest viewpoints of a pool (greedy, then pruned) measuring ``target_area_fraction`` of the area.

    Parameters
    ----------
    measurable : (e, p) sparse bool
    element_area : (e,) float, mm^2
    target_area_fraction : float in (0, 1], share of the measurable area (what any viewpoint measures)
    pool_index : (q,) int, optional
        The viewpoints to choose from (e.g. a method's full cover); None: all p.
    greedy_order : ((q,) int, (q,) float), optional
        The pool's greedy order and the area covered after each pick (`greedy_order`), computed
        once for several targets; None: computed here.

    Returns
    -------
    SelectionResult
        ``selected_index`` (k,) in greedy order; ``info`` has ``covered_area_mm2``,
        ``measurable_area_mm2``, ``target_area_mm2`` and ``reached`` (the pool reaches the target).
    """
    t = _check_target(target_area_fraction)
    m = as_measurable(measurable)
    area = np.asarray(element_area, dtype=np.float64)
    pool = np.arange(m.shape[1], dtype=np.int64) if pool_index is None else np.asarray(pool_index, dtype=np.int64)
    measured = np.zeros(m.shape[0], dtype=bool)
    measured[m.indices] = True
    total = float(area[measured].sum())
    need = t * total * (1.0 - _AREA_TOL)
    order, covered_after = greedy_order if greedy_order is not None else greedy_order_of(m, area, pool)
    reach = np.flatnonzero(covered_after >= need)
    k = int(reach[0]) + 1 if reach.size else int(order.size)
    chosen = _prune(m, area, order[:k], need)
    covered = float(area[coverage_counts(m, chosen) > 0].sum())
    return SelectionResult(
        selected_index=chosen,
        trace={},
        info={"count": int(chosen.size), "covered_area_mm2": covered, "measurable_area_mm2": total,
              "target_area_mm2": t * total, "reached": bool(covered >= need)},
    )


def greedy_order_of(measurable: sp.csc_array, element_area: np.ndarray, pool_index: np.ndarray,
                    on_pick: Callable[[int], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Method 1's order over a pool: (q,) viewpoint indices and (q,) area covered after each pick (mm^2).

    A pool of every viewpoint in order is the matrix itself (no copy of its columns).  ``on_pick(done)``
    is called after each pick (for a progress line; nothing here depends on it).
    """
    pool = np.asarray(pool_index, dtype=np.int64)
    every = pool.size == measurable.shape[1] and np.array_equal(pool, np.arange(pool.size))
    picked = None if on_pick is None else (lambda step, _values: on_pick(step + 1))  # select_greedy's steps count from 0
    sub = select_greedy(measurable if every else measurable[:, pool], element_area, on_iteration=picked)
    return pool[sub.selected_index], np.cumsum(sub.trace["area_added"])


@numba.njit(cache=True, nogil=True)
def _knapsack_into(u: np.ndarray, rows: np.ndarray, row_area: np.ndarray, need: float,
                   y: np.ndarray) -> None:  # pragma: no cover - compiled
    """`_knapsack`'s y into ``y`` (zeros on entry): the rows by ``u / a`` ascending (stable), whole
    until the next would pass ``need``, then that one in part; the same operations as numpy's
    (a sequential cumulative sum, a left search), so the same values."""
    r = rows.size
    ratio = np.empty(r)
    for i in range(r):
        ratio[i] = u[rows[i]] / row_area[i]
    order = float_order(ratio)
    cum = np.empty(r)
    total = 0.0
    for i in range(r):
        total += row_area[order[i]]
        cum[i] = total
    # np.searchsorted(cum, need) (side "left": the first cum[i] >= need), by bisection
    lo, hi = 0, r
    while lo < hi:
        mid = (lo + hi) >> 1
        if cum[mid] < need:
            lo = mid + 1
        else:
            hi = mid
    full = lo
    for i in range(full):
        y[rows[order[i]]] = 1.0
    if full < r:
        done = cum[full - 1] if full else 0.0
        y[rows[order[full]]] = min(1.0, max(0.0, (need - done) / row_area[order[full]]))


def _knapsack(u: np.ndarray, area: np.ndarray, need: float,
              rows: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, float]:
    """min sum u_i y_i s.t. sum a_i y_i >= need, 0 <= y <= 1 (rows of zero area stay 0).

    ``rows`` : ((r,) int64, (r,) float64), the rows of positive area and their areas (given by a
    caller that solves many knapsacks over one ``area``; computed here when None).
    """
    y = np.zeros(u.size)
    if rows is None:
        index = np.flatnonzero(area > 0).astype(np.int64)
        rows = (index, np.ascontiguousarray(area[index], dtype=np.float64))
    _knapsack_into(np.ascontiguousarray(u, dtype=np.float64), rows[0], rows[1], float(need), y)
    return y, float(u @ y)


@numba.njit(cache=True, nogil=True)
def _subgradient_products(indptr: np.ndarray, indices: np.ndarray, u: np.ndarray, reduced: np.ndarray,
                          counts: np.ndarray) -> None:  # pragma: no cover - compiled
    """One pass over the (e, p) matrix's columns: ``reduced = 1 - M^T u`` (each column's sum in its
    stored order, as scipy's product adds it) and ``counts = M x`` for ``x = reduced < 0`` (sums of
    ones: exact).  ``counts`` is zeros on entry."""
    for j in range(indptr.size - 1):
        s = 0.0
        for k in range(indptr[j], indptr[j + 1]):
            s += u[indices[k]]
        reduced[j] = 1.0 - s
        if reduced[j] < 0.0:
            for k in range(indptr[j], indptr[j + 1]):
                counts[indices[k]] += 1.0


_FLOAT_VIEWS: dict[int, tuple] = {}


def _float_views(m: sp.csc_array) -> sp.csr_array:
    """The (p, e) float copy of the matrix for the subgradient's reduced costs (kept for the last matrix)."""
    hit = _FLOAT_VIEWS.get(id(m))
    if hit is None or hit[0] is not m:
        _FLOAT_VIEWS.clear()
        hit = (m, m.T.astype(np.float64).tocsr())
        _FLOAT_VIEWS[id(m)] = hit
    return hit[1]


def bound_partial_cover(
    measurable: sp.sparray,
    element_area: np.ndarray,
    target_area_fraction: float,
    *,
    upper: int | None = None,
    iterations: int = 150,
    start: np.ndarray | None = None,
    on_iteration: Callable[[int], None] | None = None,
) -> tuple[int, float, np.ndarray]:
    """A proven lower bound on the viewpoints any partial cover of the target needs.

    Parameters
    ----------
    measurable : (e, p) sparse bool
    element_area : (e,) float, mm^2
    target_area_fraction : float in (0, 1]
    upper : a known cover's size (steers the step length), optional
    iterations : subgradient iterations (a fixed budget: the same bound on any machine)
    start : (e,) float, multipliers to start from (e.g. a neighbouring target's), optional
    on_iteration : callable(done), optional
        Called with 0 once the set-up is made, then with the number of iterations done after
        each (for a progress line; nothing here depends on it).

    Returns
    -------
    bound : int, ceil of the best Lagrangian value
    value : float, that value
    multipliers : (e,) float, the best multipliers (a warm start for another target)
    """
    t = _check_target(target_area_fraction)
    m = as_measurable(measurable)
    area = np.asarray(element_area, dtype=np.float64)
    measured = np.zeros(m.shape[0], dtype=bool)
    measured[m.indices] = True
    area = np.where(measured, area, 0.0)
    need = t * float(area.sum())
    if need <= 0.0:
        return 0, 0.0, np.zeros(m.shape[0])
    col_area = np.asarray(_float_views(m) @ area).ravel()
    if start is None:
        # feasible start: every column's multipliers sum to at most 1
        heaviest = np.zeros(m.shape[0])
        for j in np.flatnonzero(col_area > 0):
            rows = m.indices[m.indptr[j]: m.indptr[j + 1]]
            np.maximum.at(heaviest, rows, col_area[j])
        u = np.divide(area, heaviest, out=np.zeros_like(area), where=heaviest > 0)
    else:
        u = np.asarray(start, dtype=np.float64).copy()
    indptr = np.ascontiguousarray(m.indptr, dtype=np.int64)
    indices = np.ascontiguousarray(m.indices, dtype=np.int64)
    positive = np.flatnonzero(area > 0).astype(np.int64)
    rows = (positive, np.ascontiguousarray(area[positive]))
    reduced, counts = np.empty(m.shape[1]), np.empty(m.shape[0])
    best, best_u, step, stall = -np.inf, u.copy(), 2.0, 0
    ub = float(upper) if upper is not None else float(m.shape[1])
    if on_iteration is not None:
        on_iteration(0)
    for done in range(1, int(iterations) + 1):
        counts[:] = 0.0
        # (p,) reduced cost of each column, and (e,) how many columns of negative cost hold each row
        _subgradient_products(indptr, indices, u, reduced, counts)
        y, knap = _knapsack(u, area, need, rows)
        value = float(np.minimum(reduced, 0.0).sum()) + knap
        if value > best + 1e-9:
            best, best_u, stall = value, u.copy(), 0
        else:
            stall += 1
            if stall >= 10:
                step, stall = step / 2.0, 0
        g = y - counts  # (e,) subgradient
        norm = float(g @ g)
        if norm <= 0.0 or step < 1e-4 or math.ceil(best - _INTEGRAL_TOL) >= ub:
            break
        u = np.maximum(0.0, u + step * max(ub - value, 1e-3) / norm * g)
        if on_iteration is not None:
            on_iteration(done)
    return int(math.ceil(max(best, 0.0) - _INTEGRAL_TOL)), float(best), best_u


@dataclass(frozen=True)
class CurvePoint:
    """One point of the coverage-cost curve.

    Attributes
    ----------
    target_area_fraction : share of the measurable area asked for
    selected_index : (k,) int, the smallest partial cover found (viewpoint indices)
    method : the pool it came from (``"greedy"``: every viewpoint by Method 1's order; a
        method name: that method's full cover)
    lower_bound : proven minimum number of viewpoints for the target
    covered_area_mm2, measurable_area_mm2 : float
    plan_subset_index : (kp,) int, the smallest partial cover within the plan's own stops
    """

    target_area_fraction: float
    selected_index: np.ndarray
    method: str
    lower_bound: int
    covered_area_mm2: float
    measurable_area_mm2: float
    plan_subset_index: np.ndarray


def _target_budget(bound_iterations: int, *, first: bool) -> int:
    """Subgradient iterations of one target's bound: the whole budget for the first (largest)
    target, 30 % of it for each next one (warm-started from the larger target's multipliers)."""
    return int(bound_iterations) if first else max(1, int(bound_iterations) * 3 // 10)


def curve_bound_iterations(targets: tuple[float, ...] = CURVE_TARGETS, bound_iterations: int = 80) -> int:
    """The bound iterations `coverage_curve` budgets for ``targets``."""
    n = len({_check_target(x) for x in targets})
    return _target_budget(bound_iterations, first=True) + (n - 1) * _target_budget(bound_iterations, first=False) if n else 0


#: what the curve's steps besides the bound iterations cost, in bound iterations (measured on the bunny
#: and CTC-01 at loads 1-7; only for the progress, never for a result): one pool's greedy order, for a
#: pool of every viewpoint (a smaller pool in proportion to its size; 6.4-16.7), one partial cover
#: tried from one pool at one target (0.7-1.2), and a bound's set-up before its first iteration (2-5)
ORDER_ITERATIONS = 12.0
TRY_ITERATIONS = 1.0
BOUND_SETUP_ITERATIONS = 3.0


def _curve_pools(columns: int, pools: dict[str, np.ndarray], plan_index: np.ndarray) -> dict[str, np.ndarray]:
    """The pools `coverage_curve` tries, by name: every viewpoint (``"greedy"``), each method's full cover, the plan."""
    return {"greedy": np.arange(columns, dtype=np.int64),
            **{n: np.asarray(i, np.int64) for n, i in pools.items() if n != "greedy" and len(i)},
            "plan": np.asarray(plan_index, dtype=np.int64)}


def _order_units(size: int, columns: int) -> float:
    return ORDER_ITERATIONS * size / max(columns, 1)


def curve_progress_total(columns: int, pools: dict[str, np.ndarray], plan_index: np.ndarray,
                         targets: tuple[float, ...] = CURVE_TARGETS, bound_iterations: int = 80) -> int:
    """The units of `coverage_curve`'s ``on_progress`` (its progress line's total): its bound iterations
    and its other steps in bound iterations (`ORDER_ITERATIONS`, `TRY_ITERATIONS`,
    `BOUND_SETUP_ITERATIONS`), rounded up."""
    named = _curve_pools(columns, pools, plan_index)
    steps = sum(_order_units(len(i), columns) for i in named.values())
    steps += len({_check_target(x) for x in targets}) * (len(named) * TRY_ITERATIONS + BOUND_SETUP_ITERATIONS)
    return curve_bound_iterations(targets, bound_iterations) + int(math.ceil(steps))


def coverage_curve(
    measurable: sp.sparray,
    element_area: np.ndarray,
    pools: dict[str, np.ndarray],
    plan_index: np.ndarray,
    *,
    targets: tuple[float, ...] = CURVE_TARGETS,
    bound_iterations: int = 80,
    on_progress: Callable[[int], None] | None = None,
) -> list[CurvePoint]:
    """The curve: per target the smallest partial cover over the pools, its bound, and the plan's subset.

    Parameters
    ----------
    measurable : (e, p) sparse bool
    element_area : (e,) float, mm^2
    pools : method name -> (q,) int, its full cover; ``"greedy"`` (all viewpoints) is always tried
    plan_index : (k,) int, the plan's selection (the stops the tour visits)
    targets : shares in (0, 1], any order (computed from the largest down, bounds warm-started)
    bound_iterations : subgradient iterations per target
    on_progress : callable(done), optional
        Called with the work done in bound iterations (`curve_progress_total` in all): each pool's
        greedy order once made (`ORDER_ITERATIONS` in proportion to its size; the order of every
        viewpoint also pick by pick, out of as many as ``pools["greedy"]`` has), then per target each
        pool's partial cover (`TRY_ITERATIONS`), the bound's set-up (`BOUND_SETUP_ITERATIONS`) and
        each bound iteration of the budget, and after each target (a bound that ends before its
        budget counts it whole); the bounds take most of the curve's time (for a progress line;
        nothing here depends on it).

    Returns
    -------
    list of CurvePoint, in the order of ``targets``; at each target the count is at most the
    count of any larger target (a cover of a larger share is one of the smaller).
    """
    m = as_measurable(measurable)
    plan_index = np.asarray(plan_index, dtype=np.int64)
    points: dict[float, CurvePoint] = {}
    previous: CurvePoint | None = None
    start = None
    spent = 0.0  # work done, in bound iterations
    area = np.asarray(element_area, dtype=np.float64)
    named = _curve_pools(m.shape[1], pools, plan_index)
    orders = {}
    picks = len(pools.get("greedy", ()))  # Method 1's cover: as many picks as the order of every viewpoint makes
    for n, idx in named.items():  # each pool's order, once
        units = _order_units(idx.size, m.shape[1])
        counted = (None if on_progress is None or n != "greedy" or picks == 0
                   else (lambda done, base=spent, u=units: on_progress(base + u * min(done, picks) / picks)))
        orders[n] = greedy_order_of(m, area, idx, on_pick=counted)
        spent += units
        if on_progress is not None:
            on_progress(spent)
    for t in sorted({_check_target(x) for x in targets}, reverse=True):
        tries = {}
        for n in named:
            tries[n] = select_partial_cover(m, area, t, pool_index=named[n], greedy_order=orders[n])
            spent += TRY_ITERATIONS
            if on_progress is not None:
                on_progress(spent)
        plan = tries["plan"]
        reached = {n: r for n, r in tries.items() if r.info["reached"]} or tries
        name = min(reached, key=lambda n: (reached[n].info["count"], list(tries).index(n)))
        best = reached[name]
        if previous is not None and previous.selected_index.size < best.selected_index.size:
            best, name = SelectionResult(previous.selected_index, {}, {"covered_area_mm2": previous.covered_area_mm2,
                                                                        "count": previous.selected_index.size}), previous.method
        plan_sub = plan.selected_index
        if previous is not None and previous.plan_subset_index.size < plan_sub.size:
            plan_sub = previous.plan_subset_index
        # warm-started from the larger target's multipliers: 30 % of the budget
        budget = _target_budget(bound_iterations, first=start is None)
        counted = None if on_progress is None else (lambda i, base=spent: on_progress(base + BOUND_SETUP_ITERATIONS + i))
        bound, _, start = bound_partial_cover(m, area, t, upper=int(best.selected_index.size),
                                              iterations=budget, start=start, on_iteration=counted)
        spent += BOUND_SETUP_ITERATIONS + budget
        previous = CurvePoint(t, best.selected_index, name, min(bound, int(best.selected_index.size)),
                              float(best.info["covered_area_mm2"]), float(plan.info["measurable_area_mm2"]), plan_sub)
        points[t] = previous
        if on_progress is not None:
            on_progress(spent)
    # a bound for a smaller share holds for every larger one (a cover of more is a cover of less)
    carried = 0
    for t in sorted(points):
        p = points[t]
        carried = max(carried, p.lower_bound)
        points[t] = CurvePoint(p.target_area_fraction, p.selected_index, p.method, min(carried, int(p.selected_index.size)),
                               p.covered_area_mm2, p.measurable_area_mm2, p.plan_subset_index)
    return [points[_check_target(x)] for x in targets]
