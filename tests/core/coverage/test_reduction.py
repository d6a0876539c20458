"""Merged faces (elements): the reduced problem gives every method the same answer as the faces."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from viewplan.selection.annealing import select_annealing
from viewplan.coverage.reduction import SignatureAccumulator, quantize_area, reduce_chunks, reduce_matrix
from viewplan.selection.greedy import coverage_counts, select_greedy
from viewplan.selection.weighted import select_with_weights
from viewplan.selection.exact import compute_lower_bound, complete_cover, select_exact


def _instance(seed: int = 0, faces: int = 1500, groups: int = 160, viewpoints: int = 120, density: float = 0.06):
    """Faces in groups that share their viewpoint sets (as neighbouring faces of a fine mesh do)."""
    rng = np.random.default_rng(seed)
    group = rng.integers(0, groups, faces)
    sets = rng.random((groups, viewpoints)) < density
    sets[np.arange(groups), rng.integers(0, viewpoints, groups)] = True  # every group is measurable
    dense = sets[group]
    dense[rng.integers(0, faces, 40)] = False  # a few unmeasurable faces
    m = sp.csc_array(dense)
    area = quantize_area(rng.random(faces) * 2.0 + 0.01)
    triangles = rng.random((faces, 3, 3)) * 50.0
    return m, area, triangles


def test_quantized_areas_sum_exactly_in_any_order():
    rng = np.random.default_rng(3)
    a = quantize_area(rng.random(10_000) ** 3 * 7.3)
    forward = 0.0
    for x in a:
        forward += x
    backward = 0.0
    for x in a[::-1]:
        backward += x
    assert forward == backward == float(np.sum(a[rng.permutation(a.size)]))
    assert np.allclose(a, quantize_area(a)) and np.max(np.abs(a - quantize_area(a))) == 0.0


def test_reduction_round_trips_and_merges():
    m, area, _ = _instance()
    red = reduce_matrix(m, area, chunk=17)
    assert red.stats["elements"] <= 160 < m.shape[0]
    assert (red.expand() != sp.csc_array(m.astype(bool))).nnz == 0
    assert red.element_area.sum() == area[red.face_element >= 0].sum()
    cols = red.expand_columns(np.arange(m.shape[1]))
    for j, faces in enumerate(cols):
        assert np.array_equal(faces, m.indices[m.indptr[j] : m.indptr[j + 1]])
    # elements are numbered by their lowest face, and that face is the representative
    assert np.all(np.diff(red.representative) > 0)
    assert np.array_equal(red.face_element[red.representative], np.arange(red.representative.size))


def test_signature_collisions_are_caught(monkeypatch):
    """A forced collision of two different viewpoint sets is detected and redone with other keys."""
    m = sp.csc_array(np.array([[1, 0], [0, 1], [1, 1]], dtype=bool))
    original = SignatureAccumulator.elements
    calls = {"n": 0}

    def colliding(self):
        calls["n"] += 1
        face_element, rep = original(self)
        if calls["n"] == 1:  # pretend faces 0 and 1 (different sets) got one signature
            face_element = face_element.copy()
            face_element[1] = face_element[0]
            keep = np.unique(face_element)
            remap = {int(e): i for i, e in enumerate(keep)}
            face_element = np.asarray([remap[int(e)] for e in face_element], dtype=np.int32)
            rep = np.asarray([np.flatnonzero(face_element == i)[0] for i in range(keep.size)])
        return face_element, rep

    monkeypatch.setattr(SignatureAccumulator, "elements", colliding)
    red = reduce_matrix(m, np.ones(3))
    assert calls["n"] == 2
    assert (red.expand() != m).nnz == 0


def test_streaming_matches_in_memory():
    m, area, _ = _instance(seed=5)
    chunks = [(sp.csc_array(m[:, s : s + 25]).indptr, sp.csc_array(m[:, s : s + 25]).indices) for s in range(0, m.shape[1], 25)]
    streamed = reduce_chunks(lambda: iter(chunks), faces=m.shape[0], face_area=area)
    direct = reduce_matrix(m, area)
    assert np.array_equal(streamed.face_element, direct.face_element)
    assert (streamed.matrix != direct.matrix).nnz == 0


@pytest.mark.parametrize("seed", [0, 1])
def test_every_method_gives_the_unreduced_answer(seed):
    m, area, triangles = _instance(seed=seed)
    red = reduce_matrix(m, area)
    r, ra = red.matrix, red.element_area

    g_full, g_red = select_greedy(m, area), select_greedy(r, ra)
    assert np.array_equal(g_full.selected_index, g_red.selected_index)
    assert np.array_equal(g_full.trace["area_added"], g_red.trace["area_added"])

    kw = dict(iterations=20_000, max_trials=3, workers=1, seed=seed, trace_points=50)
    sa_full, sa_red = select_annealing(m, area, **kw), select_annealing(r, ra, **kw)
    assert np.array_equal(np.sort(sa_full.selected_index), np.sort(sa_red.selected_index))

    w = (0.6, 0.1, 0.1, 0.1, 0.05, 0.05)
    p_full = select_with_weights(m, area, triangles=triangles, weights=w)
    p_red = select_with_weights(r, area, triangles=triangles, face_row=red.face_element, weights=w)
    assert np.array_equal(p_full.selected_index, p_red.selected_index)

    e_full, e_red = select_exact(m, area), select_exact(r, ra)
    assert e_full.selected_index.size == e_red.selected_index.size
    assert np.array_equal(e_full.selected_index, e_red.selected_index)
    assert compute_lower_bound(m)["lower_bound"] == compute_lower_bound(r)["lower_bound"]
    # the same coverage of every face
    assert np.array_equal(coverage_counts(m, e_full.selected_index), red.face_counts(coverage_counts(r, e_red.selected_index)))


def test_complete_cover_closes_the_gap_with_the_fewest_viewpoints():
    m, area, _ = _instance(seed=2)
    full = select_exact(m, area).selected_index
    partial = full[:-3]
    added = complete_cover(m, partial)
    covered = coverage_counts(m, np.concatenate([partial, added])) > 0
    measurable = np.diff(sp.csr_array(m).indptr) > 0
    assert np.all(covered[measurable])
    assert 1 <= added.size <= 3
    assert complete_cover(m, full).size == 0


def test_concat_ranges_is_the_ranges_one_after_the_other():
    from viewplan.coverage.reduction import concat_ranges

    rng = np.random.default_rng(3)
    start = rng.integers(0, 50, 40)
    stop = start + rng.integers(-2, 6, 40)  # empty and reversed ranges give nothing
    loop = np.concatenate([np.arange(a, b) for a, b in zip(start, stop)])
    out = concat_ranges(start, stop)
    assert out.dtype == np.int64 and np.array_equal(out, loop)
    assert concat_ranges(np.zeros(0), np.zeros(0)).shape == (0,)
