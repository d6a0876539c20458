"""Partial covers and the coverage-cost curve: targets reached, counts monotone, bounds proven."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import linprog

from viewplan.selection.greedy import coverage_counts, select_greedy
from viewplan.selection.partial import (BOUND_SETUP_ITERATIONS, CURVE_TARGETS, ORDER_ITERATIONS, TRY_ITERATIONS,
                                        bound_partial_cover, coverage_curve,
                                        curve_bound_iterations, curve_progress_total,
                                        select_partial_cover)


def _instance(seed: int = 0, rows: int = 600, cols: int = 80):
    rng = np.random.default_rng(seed)
    m = sp.random(rows, cols, density=0.05, random_state=seed, format="csc").astype(bool)
    return m, rng.random(rows)


def _partial_lp(m, area, target):
    """The LP relaxation of the partial cover (x columns, y rows), solved by HiGHS: the bound's ceiling."""
    e, p = m.shape
    measured = np.asarray(m.sum(axis=1)).ravel() > 0
    a = np.where(measured, area, 0.0)
    A = sp.vstack([sp.hstack([-m.astype(float), sp.eye(e)]), sp.hstack([sp.csr_matrix((1, p)), sp.csr_matrix(-a[None])])])
    res = linprog(np.r_[np.ones(p), np.zeros(e)], A_ub=A.tocsr(), b_ub=np.r_[np.zeros(e), -target * a.sum()],
                  bounds=[(0, 1)] * (p + e), method="highs")
    return res.fun


@pytest.mark.parametrize("target", [0.5, 0.9, 0.99, 1.0])
def test_a_partial_cover_measures_its_target_and_needs_every_viewpoint(target):
    m, area = _instance()
    res = select_partial_cover(m, area, target)
    counts = coverage_counts(m, res.selected_index)
    total = area[np.asarray(m.sum(axis=1)).ravel() > 0].sum()
    assert area[counts > 0].sum() >= target * total * (1 - 1e-12)
    for j in range(res.selected_index.size):  # pruned: dropping any one viewpoint misses the target
        rest = np.delete(res.selected_index, j)
        assert area[coverage_counts(m, rest) > 0].sum() < target * total * (1 - 1e-12)


def test_at_the_whole_area_the_partial_cover_is_method_1():
    m, area = _instance(1)
    greedy = select_greedy(m, area).selected_index
    full = select_partial_cover(m, area, 1.0).selected_index
    assert set(full) <= set(greedy) and coverage_counts(m, full).min(initial=1) >= 0
    assert np.all(coverage_counts(m, full)[np.asarray(m.sum(axis=1)).ravel() > 0] > 0)


@pytest.mark.parametrize("target", [0.9, 1.0])
def test_the_lagrangian_bound_is_below_the_lp_and_close_to_it(target):
    m, area = _instance(2)
    bound, value, _ = bound_partial_cover(m, area, target, iterations=300)
    lp = _partial_lp(m, area, target)
    assert value <= lp + 1e-6  # a Lagrangian value never exceeds the LP optimum
    assert value >= 0.9 * lp  # and gets close to it in a fixed budget
    assert bound <= select_partial_cover(m, area, target).selected_index.size


def test_the_curve_never_rises_as_the_target_falls_and_bounds_hold():
    m, area = _instance(3)
    greedy = select_greedy(m, area).selected_index
    points = coverage_curve(m, area, {"greedy": greedy}, greedy, targets=CURVE_TARGETS)
    counts = [p.selected_index.size for p in points]
    plan = [p.plan_subset_index.size for p in points]
    assert counts == sorted(counts) and plan == sorted(plan)  # targets ascend: counts never fall
    bounds = [p.lower_bound for p in points]
    assert bounds == sorted(bounds)  # a smaller share's bound holds for the larger ones
    for p in points:
        assert p.lower_bound <= p.selected_index.size
        assert set(p.plan_subset_index) <= set(greedy)
        assert p.covered_area_mm2 >= p.target_area_fraction * p.measurable_area_mm2 * (1 - 1e-12)


def test_the_curves_progress_counts_its_bound_iterations_and_changes_nothing():
    m, area = _instance(3)
    greedy = select_greedy(m, area).selected_index
    seen = []
    plain = coverage_curve(m, area, {"greedy": greedy}, greedy, bound_iterations=40)
    counted = coverage_curve(m, area, {"greedy": greedy}, greedy, bound_iterations=40, on_progress=seen.append)
    assert curve_bound_iterations(CURVE_TARGETS, 40) == 40 + (len(CURVE_TARGETS) - 1) * 12
    # the bounds' iterations, the two pools' greedy orders (every viewpoint: ORDER_ITERATIONS; the plan's, its share),
    # at each target the two pools' tries and the bound's set-up
    total = curve_progress_total(m.shape[1], {"greedy": greedy}, greedy, CURVE_TARGETS, 40)
    steps = ORDER_ITERATIONS * (1 + greedy.size / m.shape[1]) + len(CURVE_TARGETS) * (2 * TRY_ITERATIONS + BOUND_SETUP_ITERATIONS)
    assert total == 40 + (len(CURVE_TARGETS) - 1) * 12 + math.ceil(steps)
    # the order of every viewpoint counts pick by pick (as many as Method 1's cover has), ORDER_ITERATIONS once made
    before = [x for x in seen if x < ORDER_ITERATIONS - 1e-9]
    assert len(before) == greedy.size - 1 and seen[len(before)] == pytest.approx(ORDER_ITERATIONS)
    assert seen == sorted(seen) and seen[-1] <= total and total - seen[-1] < 1  # the orders' share, rounded up
    assert len(seen) > len(CURVE_TARGETS) + 2  # finer than per target
    for a, b in zip(plain, counted):
        assert a.lower_bound == b.lower_bound and np.array_equal(a.selected_index, b.selected_index)


def test_bad_targets_are_refused_by_name():
    m, area = _instance()
    for bad in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="target_area_fraction"):
            select_partial_cover(m, area, bad)


def _knapsack_reference(u, area, need):
    """The fractional knapsack as numpy writes it (a stable argsort of u / a), the kernel's reference."""
    y = np.zeros(u.size)
    rows = np.flatnonzero(area > 0)
    order = rows[np.argsort(u[rows] / area[rows], kind="stable")]
    cum = np.cumsum(area[order])
    full = int(np.searchsorted(cum, need, side="left"))
    y[order[:full]] = 1.0
    if full < order.size:
        done = cum[full - 1] if full else 0.0
        y[order[full]] = min(1.0, max(0.0, (need - done) / area[order[full]]))
    return y, float(u @ y)


def test_the_radix_argsort_is_numpys_stable_argsort():
    from viewplan._sort import float_order as _stable_argsort

    rng = np.random.default_rng(7)
    for trial in range(60):
        n = int(rng.integers(1, 2000))
        values = [rng.random(n), rng.normal(size=n), np.round(rng.random(n) * 4) / 4, np.zeros(n)][trial % 4].copy()
        for special, share in ((-0.0, 0.1), (np.inf, 0.03), (-np.inf, 0.03), (5e-324, 0.03), (-5e-324, 0.03)):
            values[rng.random(n) < share] = special
        assert np.array_equal(_stable_argsort(values), np.argsort(values, kind="stable")), trial


def test_the_knapsack_and_the_subgradient_products_equal_numpys_bit_for_bit():
    from viewplan.selection.partial import _knapsack, _subgradient_products

    rng = np.random.default_rng(3)
    for seed in range(12):
        m, area = _instance(seed, rows=400, cols=60)
        area[rng.random(area.size) < 0.1] = 0.0
        u = np.maximum(0.0, rng.normal(size=area.size))
        u[rng.random(u.size) < 0.2] = 0.0  # ties at zero, as the subgradient leaves them
        need = rng.uniform(0.5, 1.0) * area.sum()
        y, value = _knapsack(u, area, need)
        ref_y, ref_value = _knapsack_reference(u, area, need)
        assert np.array_equal(y, ref_y) and value == ref_value, seed
        reduced, counts = np.empty(m.shape[1]), np.zeros(m.shape[0])
        _subgradient_products(m.indptr.astype(np.int64), m.indices.astype(np.int64), u, reduced, counts)
        expected = 1.0 - m.T.astype(np.float64).tocsr() @ u
        assert np.array_equal(reduced, expected), seed
        assert np.array_equal(counts, m.astype(np.float64) @ (expected < 0.0).astype(np.float64)), seed
