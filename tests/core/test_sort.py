"""The compiled stable argsort is numpy's stable argsort, permutation for permutation."""

from __future__ import annotations

import numpy as np
import pytest

from viewplan._sort import stable_argsort


@pytest.mark.parametrize("dtype", [np.uint64, np.int64, np.int32, np.uint8])
def test_the_radix_argsort_is_numpys_stable_argsort(dtype):
    rng = np.random.default_rng(11)
    info = np.iinfo(dtype)
    for trial in range(30):
        n = int(rng.integers(0, 2500))
        if trial % 3 == 0:  # the whole range, the extremes included
            values = rng.integers(info.min, info.max, n, dtype=dtype, endpoint=True)
            values[rng.random(n) < 0.05] = info.min
            values[rng.random(n) < 0.05] = info.max
        elif trial % 3 == 1:  # a few values: long runs of ties
            values = rng.integers(0, 7, n).astype(dtype)
        else:  # a small range far from zero (the passes whose digit every key shares are skipped)
            values = (rng.integers(0, 5000, n) + (info.max // 3)).astype(dtype)
        assert np.array_equal(stable_argsort(values), np.argsort(values, kind="stable")), (dtype, trial)


def test_the_input_is_left_as_it_was_and_floats_are_refused():
    values = np.array([3, -1, 2, -1], dtype=np.int64)
    before = values.copy()
    assert stable_argsort(values).tolist() == [1, 3, 2, 0]
    assert np.array_equal(values, before)
    unsigned = np.array([5, 1], dtype=np.uint64)
    stable_argsort(unsigned)
    assert unsigned.tolist() == [5, 1]
    with pytest.raises(TypeError, match="integer keys"):
        stable_argsort(np.array([0.5, 0.1]))
