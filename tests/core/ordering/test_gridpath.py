"""The sight-line kernel: stepping over the samples its room proves free gives the plain walk's answer."""

import math

import numpy as np
import pytest
import scipy.ndimage as ndi

from viewplan.ordering._gridpath import _los, _los_batch, free_room


def _plain_walk(occ, origin, spacing, step, a, b):
    """Every sample of a-b read, as the kernel's samples are placed (the reference)."""
    d = b - a
    n = max(1, int(math.ceil(math.sqrt(float(d @ d)) / step)))
    for s in range(n + 1):
        t = s / n
        idx = [int(math.floor((a[q] + t * d[q] - origin[q]) / spacing[q] + 0.5)) for q in range(3)]
        if any(i < 0 or i >= m for i, m in zip(idx, occ.shape)) or occ[tuple(idx)]:
            return False
    return True


def _blobs(rng, shape, count, radius):
    occ = np.zeros(shape, dtype=bool)
    centres = rng.uniform(0, 1, size=(count, 3)) * np.array(shape)
    ii = np.stack(np.meshgrid(*[np.arange(m) for m in shape], indexing="ij"), axis=-1)
    for q, c in enumerate(centres):  # cubes and balls
        if q % 2:
            occ |= np.abs(ii - c).max(axis=-1) < rng.uniform(1, radius)
        else:
            occ |= np.linalg.norm(ii - c, axis=-1) < rng.uniform(1, radius)
    return occ


def test_the_room_is_the_chessboard_distance_to_the_nearest_occupied_point_or_the_outside():
    rng = np.random.default_rng(0)
    occ = rng.random((9, 11, 7)) < 0.04
    room = free_room(occ)
    blocked = np.argwhere(np.pad(occ, 1, constant_values=True))  # the outside is blocked
    for idx in np.ndindex(occ.shape):
        want = 0 if occ[idx] else int(np.abs(blocked - (np.array(idx) + 1)).max(axis=1).min())
        assert room[idx] == min(want, 255)
    assert room.dtype == np.uint8 and free_room(np.ones((3, 3, 3), bool)).max() == 0
    with pytest.raises(ValueError, match="3-D"):
        free_room(np.zeros((4, 4), bool))


@pytest.mark.parametrize("seed", range(6))
def test_the_sight_line_kernel_answers_as_the_plain_walk(seed):
    rng = np.random.default_rng(seed)
    shape = tuple(int(x) for x in rng.integers(20, 48, size=3))
    occ = _blobs(rng, shape, int(rng.integers(2, 9)), float(rng.uniform(2, 8)))
    if seed == 0:
        occ = ndi.binary_dilation(occ, iterations=2)
    spacing = rng.uniform(0.5, 2.0, size=3)
    origin = rng.uniform(-20, 20, size=3)
    room = free_room(occ)
    step = 0.5 * float(spacing.min()) * (1.0 if seed % 2 else rng.uniform(0.3, 1.5))
    extent = origin + (np.array(shape) - 1) * spacing
    free = np.argwhere(~occ)
    m = 2000
    # ends: free points (jittered), anywhere in the box and a little outside, axis-aligned and zero-length legs
    a = origin + free[rng.integers(0, len(free), m)] * spacing + rng.uniform(-0.5, 0.5, (m, 3)) * spacing
    b = rng.uniform(origin - 2 * spacing, extent + 2 * spacing, size=(m, 3))
    b[: m // 10] = a[: m // 10]
    axis = rng.integers(0, 3, m // 10)
    b[m // 10 : m // 5] = a[m // 10 : m // 5]
    b[np.arange(m // 10, m // 5), axis] += rng.uniform(-30, 30, m // 10)
    half = free[rng.integers(0, len(free), m // 5)] * spacing + origin  # grid points exactly, and half-way
    b[m // 5 : 2 * m // 5] = half + 0.5 * spacing * rng.integers(-1, 2, (m // 5, 3))
    got = _los_batch(room, origin, spacing, step, np.ascontiguousarray(a), np.ascontiguousarray(b))
    want = np.array([_plain_walk(occ, origin, spacing, step, a[q], b[q]) for q in range(m)])
    assert np.array_equal(got, want)
    assert 0.05 < want.mean() < 0.95  # both answers are well represented
    assert _los(room, origin, spacing, step, a[0], a[0]) == (not occ[tuple(np.floor((a[0] - origin) / spacing + 0.5).astype(int))])
