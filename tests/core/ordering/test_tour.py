"""Tour ordering: permutations, polish never lengthens, brute-force optimum, determinism."""

import itertools

import numpy as np
import pytest

from viewplan.ordering.tour import order_tour_aco, polish_tour, tour_length


def _points(n, seed):
    rng = np.random.default_rng(seed)
    p = rng.random((n, 3)) * 100.0
    return np.linalg.norm(p[:, None] - p[None], axis=2)


def _brute_force(d, *, closed, start=None):
    n = len(d)
    best = np.inf
    if closed:
        for perm in itertools.permutations(range(1, n)):
            best = min(best, tour_length(d, (0,) + perm, closed=True))
    elif start is not None:
        rest = [i for i in range(n) if i != start]
        for perm in itertools.permutations(rest):
            best = min(best, tour_length(d, (start,) + perm, closed=False))
    else:
        for perm in itertools.permutations(range(n)):
            if perm[0] < perm[-1]:
                best = min(best, tour_length(d, perm, closed=False))
    return best


@pytest.mark.parametrize("closed,start", [(True, None), (True, 3), (False, None), (False, 2)])
def test_small_instances_match_brute_force(closed, start):
    d = _points(8, seed=11)
    res = order_tour_aco(d, ants=10, iterations=20, closed=closed, start_index=start, seed=0)
    assert sorted(res.order.tolist()) == list(range(8))
    if start is not None:
        assert res.order[0] == start
    assert res.length == pytest.approx(tour_length(d, res.order, closed=closed))
    assert res.length == pytest.approx(_brute_force(d, closed=closed, start=start), rel=1e-12)


@pytest.mark.parametrize("closed", [True, False])
def test_permutation_trace_and_polish(closed):
    d = _points(60, seed=5)
    plain = order_tour_aco(d, ants=10, iterations=15, polish=False, closed=closed, seed=1)
    polished = order_tour_aco(d, ants=10, iterations=15, closed=closed, seed=1)
    for res in (plain, polished):
        assert res.order.dtype == np.int64
        assert sorted(res.order.tolist()) == list(range(60))
        assert res.trace["best_length"].shape == (15,)
        assert np.all(np.diff(res.trace["best_length"]) <= 0)
    assert polished.length <= plain.length
    assert plain.info["aco_length"] == pytest.approx(plain.length)


def test_polish_never_lengthens():
    d = _points(40, seed=2)
    rng = np.random.default_rng(0)
    for closed in (True, False):
        for trial in range(5):
            order = rng.permutation(40)
            before = tour_length(d, order, closed=closed)
            for kicks in (0, 50):
                after = polish_tour(d, order, closed=closed, kicks=kicks, seed=trial)
                assert sorted(after.tolist()) == list(range(40))
                assert tour_length(d, after, closed=closed) <= before + 1e-9


def test_same_seed_same_tour():
    d = _points(50, seed=7)
    a = order_tour_aco(d, ants=8, iterations=10, seed=42)
    b = order_tour_aco(d, ants=8, iterations=10, seed=42)
    assert np.array_equal(a.order, b.order) and a.length == b.length
    assert np.array_equal(a.trace["best_length"], b.trace["best_length"])


def test_zero_and_duplicate_distances_and_callback():
    d = _points(12, seed=3)
    d[0, 1] = d[1, 0] = 0.0  # two stops at one place
    seen = []
    res = order_tour_aco(d, ants=5, iterations=4, seed=0, on_iteration=lambda i, v: seen.append((i, v["best_length"])))
    assert sorted(res.order.tolist()) == list(range(12))
    assert [i for i, _ in seen] == [0, 1, 2, 3]


def test_errors():
    with pytest.raises(ValueError, match="square"):
        order_tour_aco(np.zeros((3, 4)))
    bad = _points(5, seed=0)
    bad[0, 1] = np.inf
    with pytest.raises(ValueError, match="finite"):
        order_tour_aco(bad)
    with pytest.raises(ValueError, match="start_index"):
        order_tour_aco(_points(5, seed=0), start_index=7)
    with pytest.raises(ValueError, match="rho"):
        order_tour_aco(_points(5, seed=0), rho=0.0)
    with pytest.raises(ValueError, match="permutation"):
        polish_tour(_points(5, seed=0), np.array([0, 1, 1, 2, 3]))


@pytest.mark.parametrize("closed", [True, False])
def test_benchmark_references_solve_the_same_matrix(closed):
    """LKH-3 (elkai) and OR-Tools (matrix on the C++ side) give tours of the matrix they are handed."""
    pytest.importorskip("elkai")
    pytest.importorskip("ortools")
    from bench.ordering import reference_tour_lkh, reference_tour_ortools

    d = _points(7, 11) * 0.01  # lengths below 1: integer rounding would ruin them without the scale
    best = _brute_force(d, closed=closed)
    ours = order_tour_aco(d, ants=8, iterations=20, closed=closed, seed=0)
    runs = [reference_tour_lkh(d, closed=closed, runs=2, seed=seed) for seed in (0, 1)]
    runs.append(reference_tour_ortools(d, closed=closed, time_limit_s=1, seed=1))  # GLS runs to its limit
    for order, seconds in runs:
        assert sorted(order.tolist()) == list(range(len(d))) and seconds >= 0
        assert tour_length(d, order, closed=closed) == pytest.approx(best, rel=1e-3)
    assert ours.length == pytest.approx(best, rel=1e-6)
