"""The lower bound's LP by row generation: a proven bound at every round, the full LP's at the end."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from scipy.optimize import linprog

from viewplan.config import ExactConfig, PlanConfig
from viewplan.selection.exact import _lp_bound, compute_lower_bound, reduce_set_cover, select_exact


def _band_cover(seed: int = 2, rows: int = 700, cols: int = 40, reach: int = 6) -> sp.csc_array:
    """Faces on a ring, each viewpoint measuring an arc of them with holes (a surface seen by
    cameras around it): many rows of many columns, which the first row subset leaves out."""
    rng = np.random.default_rng(seed)
    centre = np.sort(rng.random(cols)) * rows  # (c,) face index each viewpoint faces
    face = np.arange(rows)[:, None]
    distance = np.abs((face - centre[None, :] + rows / 2) % rows - rows / 2)  # (r, c) along the ring
    span = rows / cols * reach * (0.5 + rng.random(cols))  # (c,) arc half-widths
    dense = (distance < span[None, :]) & (rng.random((rows, cols)) < 0.7)
    dense = dense[dense.any(axis=1)]
    return sp.csc_array(dense)


@pytest.fixture(scope="module")
def instance() -> dict:
    m = _band_cover()
    red = reduce_set_cover(m)
    assert red.matrix.shape[0] > 200  # enough rows left for row generation to matter
    full = compute_lower_bound(m, reduction=red, lp_row_generation_nnz=10**9, method="lp")  # the full LP, one solve
    exact = select_exact(m, np.ones(m.shape[0]), reduction=red)
    assert exact.info["optimal"]
    return {"m": m, "red": red, "full": full, "optimum": int(exact.selected_index.size)}


def _generated(instance: dict, **kw) -> dict:
    """The bound by row generation, forced on (every instance is above 0 nonzeros), from 5 % of the rows,
    never switching to the full LP unless asked."""
    return compute_lower_bound(instance["m"], reduction=instance["red"], method="lp", lp_row_generation_nnz=0, lp_rows_start=0.05,
                               **{"lp_full_fraction": 1.0, **kw})


def test_row_generation_reaches_the_full_lp(instance):
    full, gen = instance["full"], _generated(instance, lp_until_converged=True)
    assert full["lp_rounds"] == 1 and full["lp_converged"] and full["lp_rows"] == full["lp_rows_total"]
    assert gen["lp_rounds"] >= 3  # built so that one round does not reach it
    assert gen["lp_converged"] and gen["lp_full_bound"] and "converged: the full LP's optimum" in gen["lp_status"]
    assert gen["lp_rows"] < gen["lp_rows_total"] == full["lp_rows_total"]
    assert gen["lp_value"] == pytest.approx(full["lp_value"], rel=1e-6)
    assert gen["lower_bound"] == full["lower_bound"] <= instance["optimum"]
    assert list(gen["lp_round_rows"]) == sorted(gen["lp_round_rows"])  # rows are only ever added
    assert gen["lp_round_rows"][-1] == gen["lp_rows"] and len(gen["lp_round_values"]) == gen["lp_rounds"]


def test_row_generation_stops_once_its_bound_is_proven_the_full_lps(instance):
    full, converged, gen = instance["full"], _generated(instance, lp_until_converged=True), _generated(instance)
    assert gen["lp_full_bound"] and gen["lower_bound"] == full["lower_bound"]
    assert gen["lp_rounds"] < converged["lp_rounds"]  # here it stops rounds before converging
    assert gen["lp_round_values"] == converged["lp_round_values"][: gen["lp_rounds"]]  # the same path
    # the repaired solution bounds the full LP from above, within the bound's ceiling
    assert full["lp_value"] - 1e-6 <= gen["lp_upper"] <= gen["lower_bound"] + 1e-6
    assert not gen["lp_converged"] and "rows left uncovered, but the full LP is at most" in gen["lp_status"]


def test_every_round_is_a_proven_bound_and_a_work_limit_says_it_stopped(instance):
    gen = _generated(instance, lp_until_converged=True)
    for value in gen["lp_round_values"]:
        assert value <= instance["full"]["lp_value"] + 1e-6 and np.ceil(value - 1e-6) <= instance["optimum"]
    for rounds in range(1, gen["lp_rounds"]):
        cut = _generated(instance, lp_max_rounds=rounds, lp_until_converged=True)
        assert cut["lp_rounds"] == rounds and not cut["lp_converged"]
        assert cut["lp_full_bound"] or "stopped by exact.lp_max_rounds" in cut["lp_status"]
        assert "rows left uncovered" in cut["lp_status"]
        assert cut["lp_round_values"] == gen["lp_round_values"][:rounds]  # the same path, cut short
        assert cut["lower_bound"] <= gen["lower_bound"] <= instance["optimum"]
        assert cut["method"] == "lp"
    assert not _generated(instance, lp_max_rounds=1)["lp_full_bound"]  # one round is not enough here


def test_most_violated_rows_first_reaches_the_same_bound(instance):
    gen = _generated(instance, lp_until_converged=True)
    capped = _generated(instance, lp_rows_per_round=20, lp_until_converged=True)
    assert capped["lp_converged"] and capped["lp_rounds"] > gen["lp_rounds"]
    assert np.all(np.diff(capped["lp_round_rows"]) <= 20)
    assert capped["lp_value"] == pytest.approx(instance["full"]["lp_value"], rel=1e-6)
    assert capped["lower_bound"] == instance["full"]["lower_bound"]


def test_a_round_as_large_as_the_full_lp_solves_the_full_lp(instance):
    gen = _generated(instance, lp_until_converged=True)
    fraction = gen["lp_round_rows"][1] / gen["lp_rows_total"]  # the second round's share of the rows
    switched = _generated(instance, lp_full_fraction=fraction * 0.99)
    assert switched["lp_round_rows"] == [gen["lp_round_rows"][0], gen["lp_rows_total"]]
    assert switched["lp_converged"] and switched["lp_value"] == pytest.approx(instance["full"]["lp_value"], rel=1e-6)
    assert switched["lower_bound"] == instance["full"]["lower_bound"]


def test_row_generation_is_deterministic(instance):
    one, two = _generated(instance), _generated(instance)
    for out in (one, two):
        out.pop("lp_seconds"), out.pop("seconds")
    assert one == two


@pytest.mark.parametrize("seed", [1, 3])
def test_the_certified_bound_is_the_lps_optimum_where_columns_sit_at_one(seed):
    """Columns alone on a row of their own sit at x = 1, where their reduced costs push A^T y above 1:
    the bound from the duals must still be the LP's optimum (scaling the duals alone gave 11.5 for
    14.6 on seed 3, 443 for 654 on NIST CTC-05), and never above it."""
    rng = np.random.default_rng(seed)
    dense = rng.random((300, 40)) < 0.08
    dense[np.arange(300), rng.integers(0, 40, 300)] = True
    for j in range(5):
        dense[299 - j] = False
        dense[299 - j, j] = True  # column j alone covers row 299 - j
        dense[rng.random(300) < 0.3, j] = True
    a = sp.csc_array(dense)
    optimum = linprog(np.ones(40), A_ub=-dense.astype(float), b_ub=-np.ones(300), bounds=(0, 1), method="highs").fun
    bound, x, optimal, _ = _lp_bound(a, ipm_iteration_limit=400, time_limit_s=None, seed=0)
    assert optimal and np.sum(x > 1 - 1e-6) >= 3
    assert optimum - 1e-6 <= bound <= optimum + 1e-9


def test_the_old_round_count_is_refused_naming_the_new_field():
    with pytest.raises(ValueError, match="exact.lp_max_rounds"):
        ExactConfig(lp_row_rounds=1)
    with pytest.raises(ValueError, match="lp_row_rounds was replaced"):
        PlanConfig.model_validate({"selection": {"exact": {"lp_row_rounds": 3}}})
    assert ExactConfig().lp_max_rounds >= 2 and ExactConfig().lp_rows_per_round is None


def test_the_reduction_reports_its_work_from_its_start_without_changing_it():
    import threading

    from viewplan.selection.exact import ReductionProgress

    rng = np.random.default_rng(5)
    dense = np.unique(rng.random((30_000, 60)) < 0.15, axis=0)  # distinct rows, as the visibility stage merges them
    m = sp.csc_array(dense[dense.sum(axis=1) >= 2])  # no row forces a column: the subset check does the work
    seen: list[tuple[int, int]] = []
    progress = ReductionProgress()
    stop = threading.Event()

    def watch() -> None:
        while not stop.wait(0.001):
            seen.append(progress.read())

    thread = threading.Thread(target=watch)
    thread.start()
    told = reduce_set_cover(m, progress=progress)
    stop.set()
    thread.join()
    quiet = reduce_set_cover(m)
    assert (told.matrix != quiet.matrix).nnz == 0 and np.array_equal(told.column_index, quiet.column_index)
    assert np.array_equal(told.fixed_index, quiet.fixed_index) and np.array_equal(told.dominator, quiet.dominator)
    done, total = progress.read()
    assert done > 0 and seen and all(dn <= t for dn, t in seen)
    first = next(t for dn, t in seen if dn > 0)
    assert 0.5 * done <= first <= 2.0 * done  # the first total shown is within 2x of the work done in all
    again = ReductionProgress()
    reduce_set_cover(m, progress=again)
    assert again.read()[0] == done  # the same instance, the same count
