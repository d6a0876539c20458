"""Numba kernels of paths on an occupancy grid: line of sight, descent of a distance field, string pulling.

Shared by the tour's distance matrix (`viewplan.ordering.distances`) and the local re-planning of
a leg (`viewplan.ordering.replan`).  A segment is *clear* when every sample of it (at most
``step`` apart) has a free nearest grid point.  The sight-line kernels read the grid as its room
(`free_room`: each point's distance to the nearest occupied one), which lets a walk step over the
samples it proves free; a room of 1 at every free point is the plain walk.

Glossary: w waypoints of one polyline.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import scipy.ndimage as ndi

#: the kernels and parameters its two users take (private to viewplan.ordering)
__all__ = ["PULL_SWEEPS", "PULL_BISECTIONS", "REFINE_ROUNDS", "SPLIT_TURN_DEG", "free_room", "_los", "_los_batch", "_descend", "_taut", "_pull"]

#: corner-pulling sweeps and bisection steps per corner after string pulling
PULL_SWEEPS = 2
PULL_BISECTIONS = 5
#: rounds of splitting the segments at corners sharper than SPLIT_TURN_DEG, then pulling again
REFINE_ROUNDS = 2
SPLIT_TURN_DEG = 10.0


def free_room(occupied: np.ndarray) -> np.ndarray:
    """(nx, ny, nz) uint8: each grid point's chessboard distance (in grid points) to the nearest occupied
    point or the grid's outside, capped at 255; 0 where occupied.

    Every point within ``room - 1`` of a point (max norm over the indices) is free and inside the
    grid: `_los` steps over the samples that stay within it without reading them.
    """
    occupied = np.asarray(occupied, dtype=bool)
    if occupied.ndim != 3:
        raise ValueError(f"the occupancy must be a 3-D array, got shape {occupied.shape}")
    if occupied.all():
        return np.zeros(occupied.shape, dtype=np.uint8)
    inside = np.pad(~occupied, 1, constant_values=False)  # the outside counts as occupied
    room = ndi.distance_transform_cdt(inside, metric="chessboard")[1:-1, 1:-1, 1:-1]
    return np.ascontiguousarray(np.minimum(room, 255).astype(np.uint8))


@nb.njit(nogil=True, cache=True)
def _los(room, origin, spacing, step, a, b):
    """True when every sample of segment a-b (<= step apart) has a free nearest grid point.

    ``room`` is `free_room` of the occupancy.  The samples are those of a plain walk from a to b,
    at the same parameters.  A sample (within 1/2 of its grid point i on every axis) whose point
    has room r >= 2 proves free the samples after it that stay within ``r - 1`` of it (their
    nearest points are within r - 1 of i): those are not read.  A margin of 1e-6 grid points
    covers the rounding of their coordinates (about 1e-13), so the answer is the plain walk's,
    exactly.
    """
    nx, ny, nz = room.shape
    d0 = b[0] - a[0]
    d1 = b[1] - a[1]
    d2 = b[2] - a[2]
    length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    n = int(math.ceil(length / step))
    if n < 1:
        n = 1
    # samples per grid point moved along the axis that moves most (0: one point, every sample on it)
    per = max(abs(d0) / spacing[0], abs(d1) / spacing[1], abs(d2) / spacing[2]) / n
    gap = 1.0 / per if per > 0.0 else float(n + 1)
    s = 0
    while s <= n:
        t = s / n
        i = int(math.floor((a[0] + t * d0 - origin[0]) / spacing[0] + 0.5))
        j = int(math.floor((a[1] + t * d1 - origin[1]) / spacing[1] + 0.5))
        k = int(math.floor((a[2] + t * d2 - origin[2]) / spacing[2] + 0.5))
        if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
            return False
        r = room[i, j, k]
        if r == 0:
            return False
        s += 1
        if r >= 2:
            s += int(min((r - 1.0 - 1e-6) * gap, float(n + 1)))
    return True


@nb.njit(nogil=True, cache=True)
def _los_batch(room, origin, spacing, step, a, b):
    out = np.empty(a.shape[0], dtype=np.bool_)
    for m in range(a.shape[0]):
        out[m] = _los(room, origin, spacing, step, a[m], b[m])
    return out


@nb.njit(nogil=True, cache=True)
def _descend(field, cspacing, start):
    """Coarse grid path from ``start`` down the distance field to its source (field 0).

    Returns (k, 3) int64 indices, start first; empty when unreachable.
    """
    nx, ny, nz = field.shape
    if not np.isfinite(field[start[0], start[1], start[2]]):
        return np.empty((0, 3), dtype=np.int64)
    cap = nx * ny * nz
    path = np.empty((64, 3), dtype=np.int64)
    count = 0
    ci, cj, ck = start[0], start[1], start[2]
    while True:
        if count == path.shape[0]:
            grown = np.empty((2 * path.shape[0], 3), dtype=np.int64)
            for q in range(count):
                for a in range(3):
                    grown[q, a] = path[q, a]
            path = grown
        path[count, 0] = ci
        path[count, 1] = cj
        path[count, 2] = ck
        count += 1
        here = field[ci, cj, ck]
        if here <= 0.0 or count > cap:
            break
        best = np.inf
        bi, bj, bk = -1, -1, -1
        for di in range(-1, 2):
            ii = ci + di
            if ii < 0 or ii >= nx:
                continue
            for dj in range(-1, 2):
                jj = cj + dj
                if jj < 0 or jj >= ny:
                    continue
                for dk in range(-1, 2):
                    kk = ck + dk
                    if kk < 0 or kk >= nz or (di == 0 and dj == 0 and dk == 0):
                        continue
                    f = field[ii, jj, kk]
                    if not f < here:
                        continue
                    w = math.sqrt((di * cspacing[0]) ** 2 + (dj * cspacing[1]) ** 2 + (dk * cspacing[2]) ** 2)
                    if f + w < best:
                        best = f + w
                        bi, bj, bk = ii, jj, kk
        if bi < 0:
            break
        ci, cj, ck = bi, bj, bk
    return path[:count]


@nb.njit(nogil=True, cache=True)
def _taut(v, protect, room, origin, spacing, step, sweeps, bisections):
    """Pull each interior vertex towards its neighbours' chord while both segments stay clear.

    Vertices flagged in ``protect`` stay put during the first sweep (fresh midpoints,
    so their corners get pulled towards them before they may go).
    """
    # the arithmetic on 3-vectors is written out per coordinate, into these (the same operations as
    # numpy's array expressions, so the same values; far less for numba to compile)
    chord, rel, target, x = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    for sweep in range(sweeps):
        if v.shape[0] <= 2:
            break
        alive = np.ones(v.shape[0], dtype=np.bool_)
        prev = 0
        moved = False
        for i in range(1, v.shape[0] - 1):
            if sweep == 0 and protect[i]:
                prev = i
                continue
            p = v[prev]
            nxt = v[i + 1]
            if _los(room, origin, spacing, step, p, nxt):
                alive[i] = False
                moved = True
                continue
            for a in range(3):
                chord[a] = nxt[a] - p[a]
                rel[a] = v[i, a] - p[a]
            cc = np.dot(chord, chord)
            t = 0.0
            if cc > 0.0:
                t = min(max(np.dot(rel, chord) / cc, 0.0), 1.0)
            for a in range(3):
                target[a] = p[a] + t * chord[a]
            lo = 0.0
            hi = 1.0
            for _b in range(bisections):
                mid = 0.5 * (lo + hi)
                for a in range(3):
                    x[a] = v[i, a] + mid * (target[a] - v[i, a])
                if _los(room, origin, spacing, step, p, x) and _los(room, origin, spacing, step, x, nxt):
                    lo = mid
                else:
                    hi = mid
            if lo > 0.0:
                for a in range(3):
                    v[i, a] = v[i, a] + lo * (target[a] - v[i, a])
                moved = True
            # slide along each segment towards a neighbour: that segment stays clear
            # and the length cannot grow (triangle inequality); check only the other
            for side in range(2):
                anchor = p if side == 0 else nxt
                other = nxt if side == 0 else p
                lo = 0.0
                hi = 1.0
                for _b in range(bisections):
                    mid = 0.5 * (lo + hi)
                    for a in range(3):
                        x[a] = v[i, a] + mid * (anchor[a] - v[i, a])
                    if _los(room, origin, spacing, step, x, other):
                        lo = mid
                    else:
                        hi = mid
                if lo > 0.0:
                    for a in range(3):
                        v[i, a] = v[i, a] + lo * (anchor[a] - v[i, a])
                    moved = True
            prev = i
        v = _rows_where(v, alive)
        if not moved:
            break
    return v


@nb.njit(nogil=True, cache=True)
def _rows_where(v, keep):
    """The rows of ``v`` (w, 3) where ``keep`` (w,) is True, a new array (``v[keep]`` written out)."""
    out = np.empty((int(keep.sum()), 3))
    q = 0
    for i in range(v.shape[0]):
        if keep[i]:
            for a in range(3):
                out[q, a] = v[i, a]
            q += 1
    return out


@nb.njit(nogil=True, cache=True)
def _pull(chain, room, origin, spacing, step, sweeps, bisections, rounds, cos_split):
    """Shorten a polyline by line of sight on the fine grid; endpoints stay.

    Greedy string pulling keeps a vertex only where the sight line from the last kept
    vertex breaks; then each interior corner moves towards the nearest point of its
    neighbours' chord as far as both adjacent segments stay clear (bisection), and is
    dropped when the chord itself is clear.  Segments next to sharp corners are then
    split and pulled again, so the polyline can wrap a curved obstacle closely.
    Never lengthens the polyline.
    """
    m = chain.shape[0]
    if m <= 2:
        return chain.copy()
    keep = np.zeros(m, dtype=np.bool_)
    keep[0] = True
    anchor = 0
    k = 1
    while k < m - 1:
        if _los(room, origin, spacing, step, chain[anchor], chain[k + 1]):
            k += 1
        else:
            keep[k] = True
            anchor = k
            k = anchor + 1
    keep[m - 1] = True
    v = _rows_where(chain, keep)
    v = _taut(v, np.zeros(v.shape[0], dtype=np.bool_), room, origin, spacing, step, sweeps, bisections)
    e0, e1 = np.empty(3), np.empty(3)
    for _round in range(rounds):
        if v.shape[0] <= 2:
            break
        # split the segments next to sharp corners, then pull again
        split = np.zeros(v.shape[0] - 1, dtype=np.bool_)
        for i in range(1, v.shape[0] - 1):
            for a in range(3):
                e0[a] = v[i, a] - v[i - 1, a]
                e1[a] = v[i + 1, a] - v[i, a]
            n0 = math.sqrt(np.dot(e0, e0))
            n1 = math.sqrt(np.dot(e1, e1))
            if n0 > 0.0 and n1 > 0.0:
                cos_turn = np.dot(e0, e1) / (n0 * n1)
                if cos_turn < cos_split:
                    split[i - 1] = True
                    split[i] = True
        n_split = int(split.sum())
        if n_split == 0:
            break
        w = np.empty((v.shape[0] + n_split, 3))
        fresh = np.zeros(v.shape[0] + n_split, dtype=np.bool_)
        q = 0
        for i in range(v.shape[0] - 1):
            for a in range(3):
                w[q, a] = v[i, a]
            q += 1
            if split[i]:
                for a in range(3):
                    w[q, a] = 0.5 * (v[i, a] + v[i + 1, a])
                fresh[q] = True
                q += 1
        for a in range(3):
            w[q, a] = v[v.shape[0] - 1, a]
        v = _taut(w, fresh, room, origin, spacing, step, sweeps, bisections)
    return v
