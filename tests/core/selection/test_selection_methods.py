"""Selection methods 1-3 and the exact set cover on small instances with known optima."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp

from viewplan.selection.annealing import CoverageProblem, _add_faces, _counts_of, _remove_faces, anneal_trial, remove_redundant, select_annealing
from viewplan.selection.features import face_moments, patch_features, viewpoint_features
from viewplan.selection.greedy import coverage_counts, select_greedy
from viewplan.selection.weighted import GREEDY_AREA_WEIGHTS, select_weighted, select_with_weights
from viewplan.selection.exact import lower_bound, reduce_set_cover, select_exact


# ---------------------------------------------------------------- instances


def _grid_mesh(n: int, rng: np.random.Generator) -> np.ndarray:
    """(2 n^2, 3, 3) triangles of a bumpy height field over [0, n]^2 (mm)."""
    x, y = np.meshgrid(np.arange(n + 1.0), np.arange(n + 1.0), indexing="ij")
    z = 0.3 * np.sin(x) * np.cos(0.7 * y) + 0.1 * rng.standard_normal(x.shape)
    v = np.stack([x, y, z], axis=-1)
    a, b, c, d = v[:-1, :-1], v[1:, :-1], v[1:, 1:], v[:-1, 1:]
    t1 = np.stack([a, b, c], axis=2).reshape(-1, 3, 3)
    t2 = np.stack([a, c, d], axis=2).reshape(-1, 3, 3)
    return np.concatenate([t1, t2])


def _area(triangles: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1)


def make_instance(seed: int, *, n: int = 5, p: int = 14, density: float = 0.25):
    """Small random instance: a grid mesh and random patches of faces (some faces unmeasurable)."""
    rng = np.random.default_rng(seed)
    triangles = _grid_mesh(n, rng)
    f = triangles.shape[0]
    centre = triangles.mean(axis=1)[:, :2]
    cols = []
    for _ in range(p):
        c = rng.uniform(0, n, 2)
        r = rng.uniform(0.8, 2.5)
        patch = (np.linalg.norm(centre - c, axis=1) < r) & (rng.random(f) < 0.5 + density)
        cols.append(patch)
    dense = np.stack(cols, axis=1)
    dense[rng.random(f) < 0.05] = False  # a few faces no candidate measures
    return sp.csc_array(dense), _area(triangles), triangles


def brute_force_optimum(measurable: sp.csc_array) -> int:
    dense = measurable.toarray()
    rows = dense[dense.any(axis=1)]
    if rows.shape[0] == 0:
        return 0
    for k in range(1, dense.shape[1] + 1):
        for cols in itertools.combinations(range(dense.shape[1]), k):
            if rows[:, cols].any(axis=1).all():
                return k
    raise AssertionError("unreachable")


SEEDS = list(range(6))


def _sa_kwargs(iterations: int = 20_000) -> dict:
    return dict(iterations=iterations, decay=5.0 / iterations * 3, temperature0=1.0, max_trials=6, workers=2)


# ---------------------------------------------------------------- one signature for all


def _methods():
    return {
        "greedy": lambda m, a, t, s: select_greedy(m, a, seed=s),
        "weighted": lambda m, a, t, s: select_with_weights(m, a, triangles=t, weights=(0.7, 0.1, 0.3, 0.2, 0.1, 0.5), seed=s),
        "weighted": lambda m, a, t, s: select_weighted(m, a, triangles=t, evaluations=16, workers=2, seed=s),
        "annealing": lambda m, a, t, s: select_annealing(m, a, seed=s, **_sa_kwargs()),
        "exact": lambda m, a, t, s: select_exact(m, a, time_limit_s=30, seed=s),
    }


@pytest.mark.parametrize("name", list(_methods()))
@pytest.mark.parametrize("seed", SEEDS[:3])
def test_every_method_covers_what_it_claims(name, seed):
    m, area, tri = make_instance(seed)
    res = _methods()[name](m, area, tri, seed)
    sel = res.selected_index
    assert sel.dtype == np.int64 and sel.ndim == 1
    assert np.unique(sel).size == sel.size
    assert res.info["count"] == sel.size
    assert all(isinstance(v, np.ndarray) and v.ndim == 1 for v in res.trace.values())
    # recount from the matrix, not from the method's bookkeeping
    counts = coverage_counts(m, sel)
    measurable_faces = np.asarray(m.sum(axis=1)).ravel() > 0
    missing = float(area[measurable_faces & (counts == 0)].sum())
    if name == "annealing":
        assert res.info["valid"] == (missing <= res.info["limit_area"] + 1e-9)
        assert res.info["missing_area"] == pytest.approx(missing, abs=1e-9)
    else:
        assert res.info["valid"]
        positive = measurable_faces & (area > 0)
        assert np.all(counts[positive] > 0)
    # never below the proven bound (SA may, within its relaxed area limit, miss faces)
    lb = lower_bound(m)
    if name != "annealing" or missing == 0:
        assert sel.size >= lb


# ---------------------------------------------------------------- exact set cover and bounds


@pytest.mark.parametrize("seed", SEEDS)
def test_exact_finds_and_proves_the_optimum(seed):
    m, area, _ = make_instance(seed)
    best = brute_force_optimum(m)
    res = select_exact(m, area, time_limit_s=30)
    assert res.info["count"] == best
    assert res.info["lower_bound"] == best
    assert res.info["gap"] == 0.0 and res.info["optimal"]
    assert not res.info["time_limited"]
    assert lower_bound(m) <= best


@pytest.mark.parametrize("seed", range(40))
def test_reduction_keeps_the_optimum(seed):
    rng = np.random.default_rng(1000 + seed)
    dense = rng.random((22, 9)) < rng.uniform(0.1, 0.45)
    m = sp.csc_array(dense)
    red = reduce_set_cover(m)
    reduced_opt = brute_force_optimum(red.matrix) if red.matrix.shape[0] else 0
    assert reduced_opt + red.fixed_index.size == brute_force_optimum(m)
    # any cover maps to a cover of the reduced rows
    full = np.arange(dense.shape[1])
    mapped = red.map_cover(full)
    if red.matrix.shape[0]:
        assert np.all(red.matrix[:, mapped].toarray().any(axis=1))


def test_exact_warm_start_and_empty_rows():
    m, area, _ = make_instance(3)
    greedy = select_greedy(m, area)
    res = select_exact(m, area, warm_start=[greedy.selected_index], node_limit=1000)
    assert res.info["warm_start_count"] <= greedy.info["count"]
    assert res.info["count"] == brute_force_optimum(m)
    empty = sp.csc_array((4, 3), dtype=bool)
    res = select_exact(empty, np.ones(4))
    assert res.info["count"] == 0 and res.info["valid"] and lower_bound(empty) == 0


def test_bad_inputs_name_what_is_wrong():
    m, area, tri = make_instance(0)
    with pytest.raises(ValueError, match="face_area"):
        select_exact(m, area[:-1])
    with pytest.raises(ValueError, match="triangles"):
        select_with_weights(m, area, triangles=tri[:-1])
    with pytest.raises(ValueError, match="weights"):
        select_with_weights(m, area, triangles=tri, weights=(1.0, -1.0, 0, 0, 0, 0))
    with pytest.raises(ValueError, match="n0"):
        anneal_trial(CoverageProblem(m, area), 0, limit_area=0.0)


# ---------------------------------------------------------------- greedy and weighted


@pytest.mark.parametrize("seed", SEEDS)
def test_greedy_and_weighted_never_below_the_optimum(seed):
    m, area, tri = make_instance(seed)
    best = brute_force_optimum(m)
    assert select_greedy(m, area).info["count"] >= best
    for w in [(0.0, 1.0, 0.0, 0.0, 0.0, 0.0), (0.2, 0.0, 1.0, 0.3, 0.0, 1.0), (0, 0, 0, 0, 0, 0)]:
        assert select_with_weights(m, area, triangles=tri, weights=w).info["count"] >= best


@pytest.mark.parametrize("seed", SEEDS + [100, 101])
def test_area_weights_reproduce_the_greedy(seed):
    m, area, tri = make_instance(seed, n=8, p=40)
    g = select_greedy(m, area)
    w = select_with_weights(m, area, triangles=tri, weights=GREEDY_AREA_WEIGHTS)
    np.testing.assert_array_equal(w.selected_index, g.selected_index)
    np.testing.assert_allclose(w.trace["area_added"], g.trace["area_added"], rtol=1e-12)


def test_area_weights_break_ties_by_lowest_index():
    # columns 0 and 2 identical, 1 a different set of exactly the same area: ties everywhere
    dense = np.array([[1, 1, 1, 0], [1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 0, 1]], dtype=bool)
    area = np.ones(4)
    tri = _grid_mesh(2, np.random.default_rng(0))[:4]
    g = select_greedy(sp.csc_array(dense), area)
    w = select_with_weights(sp.csc_array(dense), area, triangles=tri)
    np.testing.assert_array_equal(w.selected_index, g.selected_index)
    assert g.selected_index[0] == 0


def test_weighted_is_deterministic_and_no_worse_than_greedy():
    m, area, tri = make_instance(4, n=8, p=40)
    a = select_weighted(m, area, triangles=tri, evaluations=24, workers=2, seed=7)
    b = select_weighted(m, area, triangles=tri, evaluations=24, workers=2, seed=7)
    np.testing.assert_array_equal(a.selected_index, b.selected_index)
    np.testing.assert_array_equal(a.trace["cost"], b.trace["cost"])
    assert a.info["weights"] == b.info["weights"]
    g = select_greedy(m, area).info["count"]
    assert a.trace["cost"][0] == g  # the first particle is the greedy's weights
    assert a.info["count"] <= g
    assert np.all(np.diff(a.trace["best_cost"]) <= 0)
    assert a.trace["cost"].size == 24 and a.trace["weight_area"].size == 24


# ---------------------------------------------------------------- features


def test_face_moments_match_sampling():
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(1, 3, 3))
    area, first, second = face_moments(tri)
    u = rng.random((400_000, 2))
    flip = u.sum(axis=1) > 1
    u[flip] = 1 - u[flip]
    pts = tri[0, 0] + u[:, :1] * (tri[0, 1] - tri[0, 0]) + u[:, 1:] * (tri[0, 2] - tri[0, 0])
    np.testing.assert_allclose(first[0] / area[0], pts.mean(axis=0), atol=5e-3)
    np.testing.assert_allclose(second[0] / area[0], pts.T @ pts / len(pts), atol=1e-2)


def _sample_faces(tri: np.ndarray, n: int, rng) -> np.ndarray:
    area = _area(tri)
    face = rng.choice(tri.shape[0], size=n, p=area / area.sum())
    u = rng.random((n, 2))
    flip = u.sum(axis=1) > 1
    u[flip] = 1 - u[flip]
    t = tri[face]
    return t[:, 0] + u[:, :1] * (t[:, 1] - t[:, 0]) + u[:, 1:] * (t[:, 2] - t[:, 0])


def _features_of_points(pts: np.ndarray) -> np.ndarray:
    lam = np.sort(np.linalg.eigvalsh(np.cov(pts.T, bias=True)))[::-1]
    e1, e2, e3 = lam / lam.sum()
    return np.array([1.0, (e2 - e3) / e1, e3 / e1, (e1 * e2 * e3) ** (1 / 3), (e1 - e3) / e1, e3])


@pytest.mark.parametrize("shape", ["bumpy", "box", "sphere"])
def test_pca_features_match_sampled_points(shape):
    rng = np.random.default_rng(1)
    if shape == "bumpy":
        tri = _grid_mesh(6, rng)
    else:
        import trimesh

        mesh = trimesh.creation.box(extents=(3.0, 2.0, 1.0)) if shape == "box" else trimesh.creation.icosphere(3)
        tri = np.asarray(mesh.triangles)
    exact = patch_features(tri)
    sampled = _features_of_points(_sample_faces(tri, 300_000, rng))
    np.testing.assert_allclose(exact, sampled, atol=0.01, rtol=0.02)
    if shape == "sphere":
        assert exact[2] == pytest.approx(1.0, abs=0.02)  # sphericity of a sphere


def test_viewpoint_features_leave_covered_faces_out():
    m, area, tri = make_instance(2)
    covered = np.zeros(m.shape[0], dtype=bool)
    covered[::3] = True
    feats = viewpoint_features(m, tri, area, covered=covered)
    total = float(area[np.asarray(m.sum(axis=1)).ravel() > 0].sum())
    for j in range(m.shape[1]):
        faces = m[:, [j]].toarray().ravel() & ~covered
        if area[faces].sum() == 0:
            assert np.all(feats[j] == 0)
            continue
        np.testing.assert_allclose(feats[j], patch_features(tri[faces], area[faces], total_area=total), atol=1e-9)


def test_incremental_features_match_direct_during_greedy():
    m, area, tri = make_instance(5, n=8, p=40)
    w = (0.5, 0.2, 0.7, 0.1, 0.4, 0.9)
    res = select_with_weights(m, area, triangles=tri, weights=w)
    covered = np.zeros(m.shape[0], dtype=bool)
    for step, j in enumerate(res.selected_index):
        direct = viewpoint_features(m, tri, area, covered=covered)
        positive = np.asarray(m.T @ (~covered & (area > 0)).astype(float)).ravel() > 0
        score = np.where(positive, direct @ np.asarray(w), -np.inf)
        # omnivariance is a cube root: on a flat patch (e3 ~ 1e-16 rounding noise) it is only good to ~1e-5
        assert score[j] == pytest.approx(score.max(), abs=1e-5)
        got = np.array([res.trace[f"feature_{n}"][step] for n in ("area", "planarity", "sphericity", "omnivariance", "anisotropy", "curvature")])
        np.testing.assert_allclose(got, direct[j], atol=2e-5)
        covered |= m[:, [j]].toarray().ravel()


# ---------------------------------------------------------------- annealing


def test_incremental_coverage_equals_recount():
    m, area, _ = make_instance(0, n=8, p=40)
    prob = CoverageProblem(m, area)
    rng = np.random.default_rng(3)
    sel = rng.choice(40, 12, replace=False).astype(np.int64)
    counts = _counts_of(sel, prob.col_ptr, prob.col_idx, prob.shape[0])
    missing = prob.missing_q(sel)
    for _ in range(2000):
        out_pos = rng.integers(sel.size)
        unused = np.setdiff1d(np.arange(40), sel)
        new = unused[rng.integers(unused.size)]
        missing = _add_faces(new, prob.col_ptr, prob.col_idx, counts, prob.area_q, missing)
        missing = _remove_faces(sel[out_pos], prob.col_ptr, prob.col_idx, counts, prob.area_q, missing)
        sel[out_pos] = new
    np.testing.assert_array_equal(counts, coverage_counts(m, sel))
    assert missing == prob.missing_q(sel)
    assert missing * prob.unit_area == pytest.approx(prob.total_area - float(area[coverage_counts(m, sel) > 0].sum()), abs=1e-9)


def test_anneal_trial_best_matches_recount_and_trace_is_small():
    m, area, _ = make_instance(1, n=8, p=40)
    prob = CoverageProblem(m, area)
    trial = anneal_trial(prob, 8, limit_area=0.0, iterations=50_000, decay=1e-4, temperature0=0.1, stop_at_zero=False, seed=2, trace_points=500)
    assert trial.missing_area == pytest.approx(prob.missing_q(trial.selected_index) * prob.unit_area)
    assert trial.iterations == 50_000
    assert all(v.size <= 501 for v in trial.trace.values())
    assert np.all(np.diff(trial.trace["best_cost"]) <= 0)
    assert trial.trace["n_swap"].min() >= 1


@pytest.mark.parametrize("seed", SEEDS)
def test_annealing_reaches_the_optimum(seed):
    m, area, _ = make_instance(seed)
    best = brute_force_optimum(m)
    res = select_annealing(m, area, seed=seed, **_sa_kwargs())
    assert res.info["valid"] and res.info["count"] <= best  # may go lower only by missing area within the limit
    if res.info["missing_area"] == 0:
        assert res.info["count"] == best
    # one trial at the optimal size, with no missing area allowed, finds a full cover
    prob = CoverageProblem(m, area)
    trial = anneal_trial(prob, best, limit_area=0.0, iterations=20_000, decay=1e-3, temperature0=1.0, seed=seed)
    assert trial.valid and trial.missing_area == 0.0


def test_annealing_is_deterministic():
    m, area, _ = make_instance(3, n=8, p=40)
    a = select_annealing(m, area, seed=11, **_sa_kwargs(5000))
    b = select_annealing(m, area, seed=11, **_sa_kwargs(5000))
    np.testing.assert_array_equal(a.selected_index, b.selected_index)
    np.testing.assert_array_equal(a.trace["trial_n0"], b.trace["trial_n0"])
    for k in a.trace:
        np.testing.assert_array_equal(a.trace[k], b.trace[k])
    c = select_annealing(m, area, seed=11, **{**_sa_kwargs(5000), "workers": 1})
    np.testing.assert_array_equal(a.selected_index, c.selected_index)


def test_remove_redundant_keeps_coverage():
    m, area, _ = make_instance(2, n=8, p=40)
    prob = CoverageProblem(m, area)
    everything = np.arange(40)
    kept = remove_redundant(prob, everything)
    assert kept.size < 40
    assert prob.missing_q(kept) == 0
    for j in kept:  # every kept viewpoint is needed
        assert prob.missing_q(np.setdiff1d(kept, [j])) > 0 or area[m[:, [j]].toarray().ravel()].sum() == 0


def test_duplicate_rows_are_found_as_the_plain_rule_finds_them():
    """The compiled duplicate-row pass keeps the first of each group of equal rows, as a dict of
    each row's stored indices does (empty rows, repeated rows, rows of one length)."""
    from viewplan.selection.exact import _unique_rows

    rng = np.random.default_rng(5)
    for trial in range(60):
        r, c = int(rng.integers(0, 300)), int(rng.integers(1, 12))
        dense = rng.random((r, c)) < rng.uniform(0.0, 0.6)
        if r > 4:
            dense[rng.integers(0, r, r // 3)] = dense[rng.integers(0, r, r // 3)]
        a = sp.csr_array(dense)
        a.sort_indices()
        first: dict[bytes, int] = {}
        for i in range(r):
            first.setdefault(a.indices[a.indptr[i]:a.indptr[i + 1]].tobytes(), i)
        assert _unique_rows(a).tolist() == sorted(first.values()), trial
