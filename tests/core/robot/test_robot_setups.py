"""Setups and placement: resting poses, one selection across setups,
the placement search. Known answers on a box and handmade coverage matrices, plus seeded random
properties (brute force on small instances)."""

import itertools
import math

import numpy as np
import pytest
import scipy.sparse as sp
import trimesh

from viewplan.robot.config import pose_from_xyz_rpy
from viewplan.robot.setups import (
    DEFAULT_YAW_TURNS_DEG,
    STABLE_HULL_DIRECTIONS,
    _bounded_hull,
    candidate_setups,
    rpy_from_matrix,
    search_placement,
    select_across_setups,
)


# --- rpy_from_matrix ---------------------------------------------------------------------------


def test_rpy_round_trips_through_pose_from_xyz_rpy():
    rng = np.random.default_rng(0)
    for rpy in rng.uniform([-179, -89, -179], [179, 89, 179], (200, 3)):
        back = rpy_from_matrix(pose_from_xyz_rpy((0, 0, 0), rpy))
        np.testing.assert_allclose(back, rpy, atol=1e-7)
    for _ in range(200):  # any rotation, gimbal lock included: matrix -> rpy -> the same matrix
        R = trimesh.transformations.random_rotation_matrix(rng.uniform(size=3))[:3, :3]
        np.testing.assert_allclose(pose_from_xyz_rpy((0, 0, 0), rpy_from_matrix(R))[:3, :3], R, atol=1e-7)
    for pitch in (90.0, -90.0):
        R = pose_from_xyz_rpy((0, 0, 0), (25.0, pitch, 40.0))[:3, :3]
        rpy = rpy_from_matrix(R)
        assert rpy[0] == 0.0 and rpy[1] == pitch
        np.testing.assert_allclose(pose_from_xyz_rpy((0, 0, 0), rpy)[:3, :3], R, atol=1e-9)
    assert tuple(rpy_from_matrix(np.diag([1.0, -1.0, -1.0]))) == (180.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="rotation"):
        rpy_from_matrix(np.eye(2))


# --- candidate_setups ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def box():
    return trimesh.creation.box((100.0, 60.0, 20.0))


def _rests_on_a_face(R, vertices):
    z = (vertices @ R.T)[:, 2]
    return np.count_nonzero(z <= z.min() + 1e-6) >= 3


def test_box_setups_the_given_pose_first_then_every_face(box):
    setups = candidate_setups(box.vertices, box.faces, max_candidates=100)
    first = setups[0]
    assert first.label == "as given" and first.part_rpy_deg == (0.0, 0.0, 0.0)
    np.testing.assert_array_equal(first.rotation, np.eye(3))
    # the box lies on its largest face: the most probable pose, shared with the face opposite
    assert first.probability == pytest.approx(max(s.probability for s in setups)) and first.probability > 0.3
    unturned = [s for s in setups if "turned" not in s.label]
    ups = {tuple(np.round(s.rotation[2], 6) + 0.0) for s in unturned}
    assert ups == {(0, 0, 1), (0, 0, -1), (0, 1, 0), (0, -1, 0), (1, 0, 0), (-1, 0, 0)}
    assert len(setups) == 6 * len(DEFAULT_YAW_TURNS_DEG)
    assert [s.label for s in setups[:6]] == ["as given"] + [f"stable pose {k}" for k in range(2, 7)]
    probs = [round(s.probability, 9) for s in unturned[1:]]  # ties (to rounding) go by up direction
    assert probs == sorted(probs, reverse=True)
    for s in setups:
        assert np.linalg.det(s.rotation) == pytest.approx(1.0)
        np.testing.assert_allclose(s.rotation @ s.rotation.T, np.eye(3), atol=1e-9)
        np.testing.assert_allclose(pose_from_xyz_rpy((0, 0, 0), s.part_rpy_deg)[:3, :3], s.rotation, atol=1e-9)
        assert _rests_on_a_face(s.rotation, box.vertices), s.label
    turned = setups[6]
    assert turned.label == "as given, turned 90 deg" and turned.part_rpy_deg == (0.0, 0.0, 90.0)


def test_setups_are_deterministic_cut_and_filtered(box):
    a = candidate_setups(box.vertices, box.faces, max_candidates=9)
    b = candidate_setups(box.vertices, box.faces, max_candidates=9)
    assert len(a) == 9
    assert [s.label for s in a] == [s.label for s in b]
    assert all(np.array_equal(x.rotation, y.rotation) and x.probability == y.probability for x, y in zip(a, b))
    # only the two poses on the largest faces are at least 10 % probable
    few = candidate_setups(box.vertices, box.faces, max_candidates=100, min_probability=0.1, yaw_turns_deg=(0,))
    assert [s.label for s in few] == ["as given", "stable pose 2"]
    assert candidate_setups(box.vertices, box.faces, max_candidates=1)[0].label == "as given"


def test_given_rpy_is_setup_0_and_not_offered_twice(box):
    setups = candidate_setups(box.vertices, box.faces, max_candidates=100, given_rpy_deg=(90.0, 0.0, 0.0),
                              yaw_turns_deg=(0,))
    assert setups[0].part_rpy_deg == (90.0, 0.0, 0.0)
    np.testing.assert_allclose(setups[0].rotation, pose_from_xyz_rpy((0, 0, 0), (90, 0, 0))[:3, :3])
    assert 0.05 < setups[0].probability < 0.2  # on a 100 x 20 side: one of the middle poses
    assert len(setups) == 6
    ups = [tuple(np.round(s.rotation[2], 6) + 0.0) for s in setups]
    assert len(set(ups)) == 6
    # tilted 30 deg, the box does not rest as given: setup 0 anyway, probability 0, plus all 6 faces
    tilted = candidate_setups(box.vertices, box.faces, max_candidates=100, given_rpy_deg=(30.0, 0.0, 0.0),
                              yaw_turns_deg=(0,))
    assert tilted[0].probability == 0.0 and len(tilted) == 7


def test_a_large_part_gets_a_bounded_hull_and_its_stable_poses():
    ellipsoid = trimesh.creation.icosphere(subdivisions=7)  # 163 k vertices, all on the hull
    ellipsoid.vertices *= np.array([50.0, 30.0, 20.0])
    assert len(_bounded_hull(np.asarray(ellipsoid.vertices)).vertices) <= STABLE_HULL_DIRECTIONS
    setups = candidate_setups(ellipsoid.vertices, ellipsoid.faces, max_candidates=3, yaw_turns_deg=(0,))
    # it rests on its flattest sides, z down (as given) or z up; the hull's facets near each pole
    # (2 and 9 deg off the axis) are one resting pose; on its sides (< 2 %) it is not offered
    assert [s.label for s in setups] == ["as given", "stable pose 2"]
    assert setups[0].probability == pytest.approx(0.5, abs=0.05)
    assert sum(s.probability for s in setups) > 0.99
    assert setups[1].rotation[2] @ [0, 0, 1] < -0.99


def test_a_flat_part_has_only_the_given_setup_and_bad_input_is_named():
    flat = trimesh.creation.box((10.0, 10.0, 1.0))
    vertices = np.asarray(flat.vertices).copy()
    vertices[:, 2] = 0.0
    setups = candidate_setups(vertices, flat.faces, max_candidates=10)
    assert [s.label for s in setups][:1] == ["as given"] and all(s.probability == 0.0 for s in setups)
    with pytest.raises(ValueError, match="vertices_mm"):
        candidate_setups(np.zeros((3, 3)), [[0, 1, 2]], max_candidates=2)
    with pytest.raises(ValueError, match="faces"):
        candidate_setups(flat.vertices, [[0, 1, 99]], max_candidates=2)
    with pytest.raises(ValueError, match="max_candidates"):
        candidate_setups(flat.vertices, flat.faces, max_candidates=0)


# --- select_across_setups -------------------------------------------------------------------------


def _cover(u, columns):
    """(u, c) bool csc whose column j measures the units ``columns[j]``."""
    rows = [r for col in columns for r in col]
    cols = [j for j, col in enumerate(columns) for _ in col]
    return sp.csc_matrix((np.ones(len(rows), bool), (rows, cols)), shape=(u, len(columns)))


def test_the_bottom_only_setup_1_measures_opens_it():
    # units 0-5 the top and sides, 6-7 the bottom: only setup 1 (turned over) sees the bottom
    covers = [_cover(8, [[0, 1, 2], [3, 4, 5], [0, 3]]), _cover(8, [[0, 1], [6, 7], [2, 6]])]
    sel = select_across_setups(covers, np.ones(8), setup_cost=100.0, max_setups=3, min_gain_fraction=0.05)
    assert list(sel.setup_index) == [0, 1]
    assert [list(c) for c in sel.columns] == [[0, 1], [1]]
    np.testing.assert_array_equal(sel.area_added, [6.0, 2.0])
    assert sel.unmeasured_index.size == 0 and sel.measured_area == 8.0
    assert sel.cost == pytest.approx(3 * 1.0 + 100.0)
    # one setup allowed: the bottom stays unmeasured
    one = select_across_setups(covers, np.ones(8), setup_cost=0.0, max_setups=1, min_gain_fraction=0.0)
    assert list(one.setup_index) == [0] and list(one.unmeasured_index) == [6, 7] and len(one.columns[1]) == 0


def test_a_gain_below_min_gain_fraction_never_opens_a_setup_and_one_above_always_does():
    weight = np.array([10.0] * 9 + [0.5])  # unit 9: 0.5 of 90.5 mm^2, 0.55 %
    covers = [_cover(10, [list(range(9))]), _cover(10, [[9]])]
    tiny = select_across_setups(covers, weight, setup_cost=0.0, max_setups=2, min_gain_fraction=0.01)
    assert list(tiny.setup_index) == [0] and list(tiny.unmeasured_index) == [9]
    # above the fraction, coverage first: however dear the setup, it is opened
    kept = select_across_setups(covers, weight, setup_cost=1e9, max_setups=2, min_gain_fraction=0.005)
    assert list(kept.setup_index) == [0, 1] and kept.unmeasured_index.size == 0


def test_setup_cost_trades_setups_against_viewpoints_not_area():
    # units 4-7 unseen from setup 0: setup 1 measures them one per viewpoint (4 viewpoints), setups
    # 2 and 3 two each with one viewpoint (2 setups, 2 viewpoints)
    covers = [_cover(8, [[0, 1, 2, 3]]), _cover(8, [[4], [5], [6], [7]]), _cover(8, [[4, 5]]), _cover(8, [[6, 7]])]
    w = np.ones(8)
    dear = select_across_setups(covers, w, setup_cost=10.0, max_setups=3, min_gain_fraction=0.0)
    assert list(dear.setup_index) == [0, 1] and dear.cost == pytest.approx(5 + 10)
    cheap = select_across_setups(covers, w, setup_cost=0.5, max_setups=3, min_gain_fraction=0.0)
    assert sorted(cheap.setup_index) == [0, 2, 3] and cheap.cost == pytest.approx(3 + 2 * 0.5)
    assert dear.measured_area == cheap.measured_area == 8.0


def test_redundant_columns_are_dropped_and_first_selection_kept():
    # greedy takes column 0 (4 units), then 1 and 2 (one new unit each), which cover column 0's
    covers = [_cover(6, [[0, 1, 2, 3], [0, 1, 4], [2, 3, 5]])]
    sel = select_across_setups(covers, np.ones(6), setup_cost=0.0, max_setups=1, min_gain_fraction=0.0)
    assert list(sel.columns[0]) == [1, 2]
    fixed = select_across_setups(covers, np.ones(6), setup_cost=0.0, max_setups=1, min_gain_fraction=0.0,
                                 first_selection=[0])
    assert list(fixed.columns[0]) == [0, 1, 2]
    # ties go to the lowest index: two identical columns
    twin = select_across_setups([_cover(2, [[0, 1], [0, 1]])], np.ones(2), setup_cost=0, max_setups=1,
                                min_gain_fraction=0)
    assert list(twin.columns[0]) == [0]


def test_select_rejects_bad_input():
    good = [_cover(3, [[0, 1, 2]])]
    with pytest.raises(ValueError, match="weight"):
        select_across_setups(good, [1.0, -1.0, 1.0], setup_cost=0, max_setups=1, min_gain_fraction=0)
    with pytest.raises(ValueError, match=r"covers\[1\]"):
        select_across_setups(good + [_cover(4, [[0]])], np.ones(3), setup_cost=0, max_setups=2, min_gain_fraction=0)
    with pytest.raises(ValueError, match="covers is empty"):
        select_across_setups([], np.ones(3), setup_cost=0, max_setups=1, min_gain_fraction=0)
    with pytest.raises(ValueError, match="max_setups"):
        select_across_setups(good, np.ones(3), setup_cost=0, max_setups=0, min_gain_fraction=0)
    with pytest.raises(ValueError, match="min_gain_fraction"):
        select_across_setups(good, np.ones(3), setup_cost=0, max_setups=1, min_gain_fraction=1.0)
    with pytest.raises(ValueError, match="first_selection"):
        select_across_setups(good, np.ones(3), setup_cost=0, max_setups=1, min_gain_fraction=0, first_selection=[1])


def _measured(covers, columns, u):
    out = np.zeros(u, bool)
    for cover, cols in zip(covers, columns):
        for j in cols:
            out[cover[:, j].indices] = True
    return out


@pytest.mark.parametrize("seed", range(6))
def test_selection_properties_on_random_instances(seed):
    rng = np.random.default_rng(seed)
    for _ in range(40):
        u, n = int(rng.integers(1, 14)), int(rng.integers(1, 5))
        covers = [sp.csc_matrix(rng.uniform(size=(u, int(rng.integers(0, 6)))) < rng.uniform(0.1, 0.5))
                  for _ in range(n)]
        w = rng.uniform(0.1, 2.0, u)
        max_setups, fraction = int(rng.integers(1, 4)), float(rng.choice([0.0, 0.05, 0.2]))
        first = None
        if rng.uniform() < 0.3 and covers[0].shape[1]:
            first = np.flatnonzero(rng.uniform(size=covers[0].shape[1]) < 0.5)
        sel = select_across_setups(covers, w, setup_cost=float(rng.uniform(0, 5)), max_setups=max_setups,
                                   min_gain_fraction=fraction, first_selection=first)
        measured = _measured(covers, sel.columns, u)
        alone = np.diff(covers[0].tocsr().indptr) > 0
        assert sel.measured_area >= w[alone].sum() - 1e-9  # never less than setup 0 alone
        assert sel.measured_area == pytest.approx(w[measured].sum())
        np.testing.assert_array_equal(sel.unmeasured_index, np.flatnonzero(~measured))
        assert sel.area_added.sum() == pytest.approx(sel.measured_area)
        assert sel.setup_index[0] == 0 and len(sel.setup_index) <= max_setups
        assert all(a >= fraction * w.sum() - 1e-9 for a in sel.area_added[1:])
        used = set(sel.setup_index.tolist())
        assert all(len(c) == 0 for k, c in enumerate(sel.columns) if k not in used)
        assert all(len(sel.columns[k]) for k in sel.setup_index[1:])
        fixed = set() if first is None else set(first.tolist())
        for k, cols in enumerate(sel.columns):  # every selected column is needed
            for j in cols:
                if k == 0 and j in fixed:
                    continue
                fewer = [c if i != k else c[c != j] for i, c in enumerate(sel.columns)]
                assert _measured(covers, fewer, u).sum() < measured.sum()
        if fraction == 0.0:  # coverage first: the most area any max_setups setups can measure
            coverable = np.stack([np.diff(c.tocsr().indptr) > 0 for c in covers])
            best = max(w[coverable[[0, *extra]].any(axis=0)].sum()
                       for j in range(max_setups) for extra in itertools.combinations(range(1, n), j))
            assert sel.measured_area == pytest.approx(best)


def test_selection_is_deterministic():
    rng = np.random.default_rng(7)
    covers = [sp.csc_matrix(rng.uniform(size=(200, 40)) < 0.05) for _ in range(4)]
    w = rng.uniform(0.5, 1.5, 200)
    a, b = (select_across_setups(covers, w, setup_cost=3.0, max_setups=3, min_gain_fraction=0.01) for _ in range(2))
    assert list(a.setup_index) == list(b.setup_index)
    assert all(np.array_equal(x, y) for x, y in zip(a.columns, b.columns))


# --- search_placement -------------------------------------------------------------------------------


def _cell(optimum=(-420.0, 35.0), best_yaw=90.0):
    """An analytic cell: area falls off with distance from ``optimum`` and with yaw, in plateaus
    (so the cycle time decides between equal areas); cycle time grows with distance from the base."""
    calls = []

    def evaluate(position_mm, yaw_deg):
        calls.append((position_mm, yaw_deg))
        d = math.hypot(position_mm[0] - optimum[0], position_mm[1] - optimum[1])
        yaw_loss = 0.3 * abs(math.remainder(yaw_deg - best_yaw, 360.0)) / 180.0
        area = 1000.0 * max(0.0, 1.0 - math.floor(d / 10.0) * 0.01 - yaw_loss)
        return area, 60.0 + 0.01 * math.hypot(*position_mm[:2])

    return evaluate, calls


def _search(evaluate, **kw):
    args = dict(default_position_mm=(-450.0, 0.0, 0.0), default_yaw_deg=0.0, x_range_mm=(-700.0, -300.0),
                y_range_mm=(-200.0, 200.0), step_mm=50.0, yaws_deg=(0.0, 90.0, 180.0, 270.0), max_evaluations=200)
    args.update(kw)
    return search_placement(evaluate, **args)


def _not_worse(best, default, tie):
    return best.area > default.area or (best.area >= default.area - tie and best.cycle_time_s <= default.cycle_time_s)


def test_placement_search_finds_the_optimum_within_its_budget():
    evaluate, calls = _cell()
    result = _search(evaluate)
    assert result.default.stage == "default" and result.trials[0] is result.default
    assert result.default.position_mm == (-450.0, 0.0, 0.0) and result.default.yaw_deg == 0.0
    assert len(calls) == len(result.trials) <= 200
    assert len({(t.position_mm, t.yaw_deg % 360) for t in result.trials}) == len(result.trials)  # none twice
    best = result.best
    assert best.yaw_deg == 90.0 and best.position_mm[2] == 0.0
    assert math.hypot(best.position_mm[0] + 420.0, best.position_mm[1] - 35.0) < 10.0  # refined off the grid
    assert {t.stage for t in result.trials} == {"default", "grid", "refine"}
    assert best.area > result.default.area
    again = _search(_cell()[0])
    assert again.trials == result.trials and again.best == result.best


def test_placement_search_never_returns_worse_than_the_default():
    # the default is already the best place: the search keeps it (it wins ties)
    evaluate, _ = _cell(optimum=(-450.0, 0.0), best_yaw=0.0)
    result = _search(evaluate)
    assert result.best.area == result.default.area
    assert _not_worse(result.best, result.default, 1.0)
    rng = np.random.default_rng(3)
    for _ in range(20):  # random bumpy cells, small budgets
        table = rng.uniform(0, 1000, (8, 8))

        def evaluate(position_mm, yaw_deg, table=table):
            i = int(np.clip((position_mm[0] + 700) / 400 * 7.999, 0, 7))
            j = int(np.clip((position_mm[1] + 200) / 400 * 7.999, 0, 7))
            return float(table[i, j] * (1 + 0.1 * math.cos(math.radians(yaw_deg)))), float(table[j, i])

        result = _search(evaluate, max_evaluations=int(rng.integers(1, 40)))
        assert _not_worse(result.best, result.default, 1e-3 * 1100.0)
        assert len(result.trials) <= 40


def test_a_budget_of_one_evaluates_only_the_default_and_bad_input_is_named():
    evaluate, calls = _cell()
    result = _search(evaluate, max_evaluations=1)
    assert len(calls) == 1 and result.best == result.default
    with pytest.raises(ValueError, match="step_mm"):
        _search(evaluate, step_mm=0.0)
    with pytest.raises(ValueError, match="x_range_mm"):
        _search(evaluate, x_range_mm=(0.0, -10.0))
    with pytest.raises(ValueError, match="default_position_mm"):
        _search(evaluate, default_position_mm=(0.0, 0.0))
    with pytest.raises(ValueError, match="area must be finite"):
        _search(lambda p, y: (float("nan"), 1.0))
