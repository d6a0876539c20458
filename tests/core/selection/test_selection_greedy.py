"""The greedy selection by area added (the study's Method 1) against a direct implementation of the study's description."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from viewplan.selection.greedy import coverage_counts, select_greedy


def _random_instance(f: int, p: int, density: float, seed: int):
    rng = np.random.default_rng(seed)
    m = sp.random_array((f, p), density=density, rng=rng, format="csc").astype(bool)
    area = rng.uniform(0.5, 2.0, size=f)
    return sp.csc_array(m), area


def _naive(m: sp.csc_array, area: np.ndarray) -> list[int]:
    """The study's loop: pick the column with the largest measurable area, zero its rows, repeat."""
    c = m.toarray().astype(bool)
    out = []
    while c.any():
        gain = (c * area[:, None]).sum(axis=0)
        j = int(np.argmax(gain))
        out.append(j)
        c[c[:, j], :] = False
    return out


@pytest.mark.parametrize("seed", range(6))
def test_lazy_greedy_equals_the_direct_loop(seed):
    m, area = _random_instance(300, 80, 0.05, seed)
    res = select_greedy(m, area)
    assert list(res.selected_index) == _naive(m, area)


def test_ties_go_to_the_lowest_index():
    m = sp.csc_array(np.array([[1, 1, 0], [0, 0, 1]], dtype=bool))
    res = select_greedy(m, np.array([1.0, 1.0]))
    assert list(res.selected_index) == [0, 2]


def test_covers_every_measurable_face_and_traces_add_up():
    m, area = _random_instance(500, 120, 0.03, 9)
    res = select_greedy(m, area)
    counts = coverage_counts(m, res.selected_index)
    measurable = np.asarray(m.sum(axis=1)).ravel() > 0
    assert np.all(counts[measurable] > 0)
    assert np.all(counts[~measurable] == 0)
    total = area[measurable].sum()
    np.testing.assert_allclose(res.trace["area_added"].sum(), total)
    np.testing.assert_allclose(res.trace["missing_area"][-1], 0.0, atol=1e-9)
    assert np.all(np.diff(res.trace["area_added"]) <= 1e-12)  # gains never grow
    np.testing.assert_allclose(total - np.cumsum(res.trace["area_added"]), res.trace["missing_area"], atol=1e-9)


def test_same_input_same_plan_and_empty_input():
    m, area = _random_instance(200, 50, 0.05, 1)
    a = select_greedy(m, area)
    b = select_greedy(m, area)
    np.testing.assert_array_equal(a.selected_index, b.selected_index)
    empty = select_greedy(sp.csc_array((5, 3), dtype=bool), np.ones(5))
    assert empty.selected_index.dtype == np.int64 and empty.selected_index.size == 0


def test_rejects_wrong_area_shape():
    m, area = _random_instance(20, 5, 0.2, 0)
    with pytest.raises(ValueError, match="face_area"):
        select_greedy(m, area[:-1])
