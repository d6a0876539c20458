"""The default lower bound (smoothed dual ascent): never above an optimum, never above the LP, deterministic."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import Bounds, LinearConstraint, milp

from viewplan.selection.lagrangian import _dual_value, lagrangian_bound
from viewplan.selection.exact import compute_lower_bound


def _random_cover(seed: int, rows: int, cols: int, density: float) -> sp.csc_array:
    rng = np.random.default_rng(seed)
    dense = rng.random((rows, cols)) < density
    dense[np.arange(rows), rng.integers(0, cols, rows)] = True  # every row coverable
    return sp.csc_array(dense)


def _optimum(a: sp.csc_array, *, integral: bool) -> float:
    """The set cover's optimum (integral: a MIP by HiGHS) or its LP relaxation's."""
    c = a.shape[1]
    res = milp(np.ones(c), constraints=LinearConstraint(a.astype(float), lb=1.0), bounds=Bounds(0, 1),
               integrality=np.ones(c) if integral else np.zeros(c))
    assert res.status == 0, res.message
    return float(res.fun)


@pytest.mark.parametrize("seed", range(8))
def test_the_bound_is_never_above_the_mip_optimum_nor_the_lp(seed):
    rng = np.random.default_rng(100 + seed)
    rows, cols = int(rng.integers(30, 200)), int(rng.integers(10, 60))
    a = _random_cover(seed, rows, cols, float(rng.uniform(0.03, 0.2)))
    lag = lagrangian_bound(a, evaluations=200)
    lp, mip = _optimum(a, integral=False), _optimum(a, integral=True)
    assert lag.bound_value <= lp + 1e-9
    assert lag.lower_bound <= round(mip)
    assert np.all(lag.multipliers >= 0)
    # the value reported is the exact Lagrangian of the multipliers reported: the proof is checkable
    col_ptr, col_idx = a.indptr.astype(np.int64), a.indices.astype(np.int64)
    assert lag.bound_value == _dual_value(lag.multipliers, col_ptr, col_idx)
    assert lag.bound_value >= 0.9 * lp  # and it is close to the LP (a weak but nonzero floor)


def test_the_bound_is_deterministic_and_at_most_the_lp_bound_of_compute_lower_bound():
    a = _random_cover(3, 400, 120, 0.05)
    one, two = lagrangian_bound(a, evaluations=300), lagrangian_bound(a, evaluations=300)
    assert one.bound_value == two.bound_value and one.lower_bound == two.lower_bound
    assert np.array_equal(one.multipliers, two.multipliers) and one.stage_values == two.stage_values
    default, lp = compute_lower_bound(a), compute_lower_bound(a, method="lp")
    assert default["method"] == "lagrangian" and lp["method"] == "lp"
    assert default["lower_bound"] <= lp["lower_bound"]
    assert default["lower_bound"] >= lp["lower_bound"] - 2


def test_the_reduction_keeps_the_bound_valid_and_the_budget_is_a_work_limit():
    a = _random_cover(5, 300, 80, 0.06)
    mip = round(_optimum(a, integral=True))
    small = compute_lower_bound(a, lagrangian_work=1)  # the work limit leaves the fewest evaluations
    full = compute_lower_bound(a)
    assert small["lagrangian_evaluations"] <= full["lagrangian_evaluations"]
    assert small["lower_bound"] <= full["lower_bound"] <= mip


def test_bad_arguments_are_named():
    a = _random_cover(0, 20, 8, 0.2)
    with pytest.raises(ValueError, match="evaluations"):
        lagrangian_bound(a, evaluations=2)
    with pytest.raises(ValueError, match="at least one column"):
        lagrangian_bound(sp.csc_array(np.zeros((3, 4), dtype=bool)), evaluations=50)
    with pytest.raises(ValueError, match="method"):
        compute_lower_bound(a, method="simplex")
    empty = lagrangian_bound(sp.csc_array(np.zeros((0, 4), dtype=bool)))
    assert empty.lower_bound == 0 and empty.multipliers.shape == (0,)


def test_the_bound_calls_its_kernels_with_the_types_the_warm_up_lists():
    from viewplan.selection import lagrangian
    from viewplan.warmup import DEFAULT_PLAN_KERNELS, kernel_signature

    listed = {name: kernel_signature(types) for module, name, types in DEFAULT_PLAN_KERNELS
              if module == "viewplan.selection.lagrangian"}
    assert set(listed) == {"_climb", "_dual_value"}
    compute_lower_bound(_random_cover(1, 60, 20, 0.1))
    for name, signature in listed.items():
        assert signature in getattr(lagrangian, name).signatures, name
