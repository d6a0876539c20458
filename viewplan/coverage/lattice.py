"""Dense surface points that do not depend on the tessellation: a jittered lattice projected on the surface.

Area-uniform random points drawn face by face (pick a face by its area, then a
point inside it) are a different set on every tessellation of the same surface:
re-export a part with a finer chord tolerance and every sample, every candidate
and with them the plan change, within sampling noise, which on a small part is
a viewpoint or two.  Here the dense points are tied to space instead:

1. a lattice of cubic cells of side ``h`` in the part frame holds one node per
   cell, at a jittered position inside it (a hash of the cell's integer
   coordinates and the seed: no random stream, nothing that depends on the
   order in which faces are visited);
2. every node within ``h / 2`` of the surface is kept, *projected* on the
   surface (its closest point, the face it lies on): a band of thickness ``h``
   around the surface holds ``1 / h^2`` nodes per mm^2 of surface, so the
   points are area-uniform (stratified in 3-D) at the density asked for;
   a node gets one point per side of the surface it lies on (the sign of its
   offset along the closest face's normal), so both faces of a wall thinner
   than the band keep their density;
3. each point carries a priority, a second hash of its node and side: the
   thinning that makes samples and candidates visits the points in that order.

On two tessellations of one surface the nodes in the band, their projections
(within the chord deviation) and their priorities are the same, so the
thinning keeps the same points and the plans agree; on the same surface
refined without moving it (`viewplan.mesh` with ``max_edge_mm``) they are the
same points to rounding.  The cost is proportional to the area over ``h^2``
plus a few node tests per face, whatever the face count.

Glossary: f faces, d dense points.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import trimesh

from viewplan._sort import stable_argsort

__all__ = ["lattice_points", "lattice_spacing_mm", "spatial_order"]

#: the lattice's integer coordinates are packed in 21 bits each (with the side bit: 64 bits)
_COORD_BITS = 21
_COORD_HALF = 1 << (_COORD_BITS - 1)
#: hash-table slots per expected point, before the load limit (the table doubles if the estimate falls short: a
#: wall thinner than the band gives more points); 32 bytes a slot, 44-88 bytes a point while the band is found
_SLOTS_PER_POINT = 1.1
_MAX_LOAD = 0.8
_EMPTY = np.uint64(0xFFFFFFFFFFFFFFFF)


def lattice_spacing_mm(area_mm2: float, count: int) -> float:
    """The lattice side ``h`` (mm) that puts about ``count`` points on ``area_mm2`` (``h = sqrt(A / count)``)."""
    return math.sqrt(float(area_mm2) / max(int(count), 1))


@numba.njit(cache=True, nogil=True)
def _mix(x):
    """splitmix64's finaliser: a well-spread 64-bit hash of ``x`` (uint64).

    `viewplan.coverage.reduction._splitmix64` is the same finaliser after its golden-ratio step
    (``_splitmix64(x) == _mix(x + 0x9E3779B97F4A7C15)``); kept apart so that neither module's
    hashes, and the plans they order, change with the other's."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@numba.njit(cache=True, nogil=True)
def _node_key(i, j, k):
    half = np.int64(_COORD_HALF)
    return ((np.uint64(i + half) << np.uint64(2 * _COORD_BITS)) | (np.uint64(j + half) << np.uint64(_COORD_BITS))
            | np.uint64(k + half))


@numba.njit(cache=True, nogil=True)
def _unit(x):
    """A float in [0, 1) from the top 53 bits of ``x``."""
    return float(x >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@numba.njit(cache=True, nogil=True)
def _closest_on_triangle(px, py, pz, t):
    """The closest point of triangle ``t`` (3, 3) to (px, py, pz), as a tuple (Ericson, *Real-Time
    Collision Detection*, 5.1.5), without allocating."""
    ax, ay, az = t[0, 0], t[0, 1], t[0, 2]
    abx, aby, abz = t[1, 0] - ax, t[1, 1] - ay, t[1, 2] - az
    acx, acy, acz = t[2, 0] - ax, t[2, 1] - ay, t[2, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx, bpy, bpz = px - t[1, 0], py - t[1, 1], pz - t[1, 2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return t[1, 0], t[1, 1], t[1, 2]
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        s = d1 / (d1 - d3)
        return ax + s * abx, ay + s * aby, az + s * abz
    cpx, cpy, cpz = px - t[2, 0], py - t[2, 1], pz - t[2, 2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return t[2, 0], t[2, 1], t[2, 2]
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        s = d2 / (d2 - d6)
        return ax + s * acx, ay + s * acy, az + s * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        s = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return (t[1, 0] + s * (t[2, 0] - t[1, 0]), t[1, 1] + s * (t[2, 1] - t[1, 1]),
                t[1, 2] + s * (t[2, 2] - t[1, 2]))
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w


@numba.njit(cache=True, nogil=True)
def _node(base, salt, i, j, k, h):
    """The jittered node of cell (i, j, k): its position inside the cell from a hash of the cell."""
    hx = _mix(base ^ salt)
    x = (i + _unit(hx)) * h
    hx = _mix(hx)
    y = (j + _unit(hx)) * h
    hx = _mix(hx)
    z = (k + _unit(hx)) * h
    return x, y, z


@numba.njit(cache=True, nogil=True)
def _row_span(t, u, v, lo, hi):
    """The range of coordinate ``v`` over the part of triangle ``t`` (3, 3) whose coordinate ``u``
    lies in [lo, hi] (projected along the third axis); (inf, -inf) if none does."""
    vmin = np.inf
    vmax = -np.inf
    for e in range(3):
        pu, pv = t[e, u], t[e, v]
        qu, qv = t[(e + 1) % 3, u], t[(e + 1) % 3, v]
        du = qu - pu
        if du == 0.0:
            if lo <= pu <= hi:
                vmin = min(vmin, pv, qv)
                vmax = max(vmax, pv, qv)
            continue
        a = (lo - pu) / du
        b = (hi - pu) / du
        t0 = max(0.0, min(a, b))
        t1 = min(1.0, max(a, b))
        if t0 > t1:
            continue
        v0 = pv + t0 * (qv - pv)
        v1 = pv + t1 * (qv - pv)
        vmin = min(vmin, v0, v1)
        vmax = max(vmax, v0, v1)
    return vmin, vmax


@numba.njit(cache=True, nogil=True)
def _band(tri, normals, h, salt, cap, area_done, share_lo, share_span, share, x_lo, x_hi):
    """Nodes within h/2 of the faces, those with a first lattice index in [``x_lo``, ``x_hi``): per
    (node, side) the closest face and its distance.

    Returns (keys, dist, face, filled); ``filled`` < 0 if the table of ``cap``
    slots (a power of two) reached its load limit (call again with more).  After face f,
    ``share[0]`` is ``share_lo + share_span * area_done[f]`` (``area_done`` (f,): the share of
    the area in faces 0..f), for a progress line that reads it; nothing here does.  A node's
    result depends on the faces only (visited in their order), not on the index range: two
    calls on two ranges give the nodes of one call on both.
    """
    keys = np.full(cap, _EMPTY, dtype=np.uint64)
    dist = np.empty(cap, dtype=np.float64)
    face = np.empty(cap, dtype=np.int64)
    align = np.empty(cap, dtype=np.float64)
    tie = 1e-9 * h
    mask = np.uint64(cap - 1)
    limit = int(cap * _MAX_LOAD)
    filled = 0
    r = 0.5 * h
    lo_c = np.empty(3, dtype=np.int64)
    hi_c = np.empty(3, dtype=np.int64)
    idx = np.empty(3, dtype=np.int64)
    for f in range(tri.shape[0]):
        t = tri[f]
        n = normals[f]
        for ax in range(3):
            lo_c[ax] = int(math.floor((min(t[0, ax], t[1, ax], t[2, ax]) - r) / h))
            hi_c[ax] = int(math.floor((max(t[0, ax], t[1, ax], t[2, ax]) + r) / h))
        lo_c[0] = max(lo_c[0], x_lo)
        hi_c[0] = min(hi_c[0], x_hi - 1)
        if lo_c[0] > hi_c[0]:
            share[0] = share_lo + share_span * area_done[f]
            continue
        # walk columns along the normal's dominant axis: only the cells near the face's plane
        w = 0
        if abs(n[1]) > abs(n[w]):
            w = 1
        if abs(n[2]) > abs(n[w]):
            w = 2
        u = (w + 1) % 3
        v = (w + 2) % 3
        nw = n[w]
        off = n[0] * t[0, 0] + n[1] * t[0, 1] + n[2] * t[0, 2]
        reach = r / abs(nw) if abs(nw) > 1e-12 else 1e300
        for iu in range(lo_c[u], hi_c[u] + 1):
            # only the columns over the face's own shadow on this row (a long sliver's box is mostly empty)
            vmin, vmax = _row_span(t, u, v, iu * h - r, (iu + 1) * h + r)
            if vmin > vmax:
                continue
            for iv in range(max(lo_c[v], int(math.floor((vmin - r) / h))),
                            min(hi_c[v], int(math.floor((vmax + r) / h))) + 1):
                # the plane's coordinate along w over this column's square, widened by the band
                zmin = 1e300
                zmax = -1e300
                for cu in range(2):
                    for cv in range(2):
                        xu = (iu + cu) * h
                        xv = (iv + cv) * h
                        z = (off - n[u] * xu - n[v] * xv) / nw if abs(nw) > 1e-12 else 0.0
                        zmin = min(zmin, z)
                        zmax = max(zmax, z)
                k0 = max(lo_c[w], int(math.floor((zmin - reach) / h)))
                k1 = min(hi_c[w], int(math.floor((zmax + reach) / h)))
                for iw in range(k0, k1 + 1):
                    idx[u] = iu
                    idx[v] = iv
                    idx[w] = iw
                    base = _node_key(idx[0], idx[1], idx[2])
                    x, y, z = _node(base, salt, idx[0], idx[1], idx[2], h)
                    if abs(n[0] * x + n[1] * y + n[2] * z - off) >= r:  # farther from the plane than the band
                        continue
                    qx, qy, qz = _closest_on_triangle(x, y, z, t)
                    ex, ey, ez = x - qx, y - qy, z - qz
                    d = math.sqrt(ex * ex + ey * ey + ez * ez)
                    if d >= r:
                        continue
                    en = ex * n[0] + ey * n[1] + ez * n[2]
                    side = np.uint64(1) if en < 0.0 else np.uint64(0)
                    # on an edge or a corner several faces are as near: the one facing the node wins (the
                    # same face on any tessellation, not the lowest index), then the lowest index
                    facing = abs(en) / d if d > 0.0 else 1.0
                    filled += _keep(keys, dist, face, align, mask, (base << np.uint64(1)) | side, d, f, facing, tie)
                    if filled >= limit:
                        return keys, dist, face, -1
        share[0] = share_lo + share_span * area_done[f]
    return keys, dist, face, filled


@numba.njit(cache=True, nogil=True)
def _keep(keys, dist, face, align, mask, key, d, f, facing, tie):
    """Keep face ``f`` at distance ``d`` for ``key`` in the open-addressing table if it is the nearest
    (on a tie the one facing the node, then the lowest index); 1 if the key is new, else 0."""
    slot = _mix(key) & mask
    while True:
        kk = keys[slot]
        if kk == _EMPTY:
            keys[slot] = key
            dist[slot] = d
            face[slot] = f
            align[slot] = facing
            return 1
        if kk == key:
            near = dist[slot]
            if d < near - tie or (d <= near + tie and (facing > align[slot] + 1e-12 or (
                    facing >= align[slot] - 1e-12 and f < face[slot]))):
                dist[slot] = d
                face[slot] = f
                align[slot] = facing
            return 0
        slot = (slot + np.uint64(1)) & mask


@numba.njit(cache=True, nogil=True)
def _project(keys, face, tri, h, salt):
    """Each kept (node, side): its node's closest point on its face (d, 3) and its priority (d,) uint64."""
    m = keys.shape[0]
    out = np.empty((m, 3))
    prio = np.empty(m, dtype=np.uint64)
    lowmask = np.uint64((1 << _COORD_BITS) - 1)
    half = np.int64(_COORD_HALF)
    for s in range(m):
        base = keys[s] >> np.uint64(1)
        i = np.int64((base >> np.uint64(2 * _COORD_BITS)) & lowmask) - half
        j = np.int64((base >> np.uint64(_COORD_BITS)) & lowmask) - half
        k = np.int64(base & lowmask) - half
        x, y, z = _node(base, salt, i, j, k, h)
        out[s, 0], out[s, 1], out[s, 2] = _closest_on_triangle(x, y, z, tri[face[s]])
        prio[s] = _mix(_mix(keys[s] ^ salt) + np.uint64(0x9E3779B97F4A7C15))
    return out, prio


def _salt(seed: int | None, stream: int) -> np.uint64:
    if seed is None:
        return np.uint64(np.random.default_rng().integers(0, 2**63))
    return np.uint64(np.random.default_rng([int(seed) & 0xFFFFFFFFFFFFFFFF, 0x1A77, int(stream)]).integers(0, 2**63))


#: the share of `lattice_points`' time that its band of nodes near the faces takes (the rest sorts and
#: projects them), measured in the coverage samples of default plans of the bunny (0.75 and 0.72) and
#: CTC-01 from STEP (0.66 and 0.59): only for its progress, never for a result
_BAND_SHARE = 0.68


#: lattice points asked for from which the band is found on two threads, each for the nodes on
#: one side of a plane x = const (the faces' area split in two): same nodes, same faces
BAND_SPLIT_MIN_COUNT = 200_000
_HALF_SHARE = 0.6


def _band_table(tri, normals, h, salt, count, area_done, share, share_lo, share_span, x_lo, x_hi):
    """The band's used keys (unsorted) and their faces for the nodes with a first index in [x_lo, x_hi),
    in a table sized for ``count`` points (doubled until it holds them)."""
    cap = 1 << max(10, math.ceil(math.log2(_SLOTS_PER_POINT * count / _MAX_LOAD + 1)))
    while True:
        keys, dist, face, filled = _band(tri, normals, h, salt, cap, area_done, share_lo, share_span, share, x_lo, x_hi)
        if filled >= 0:
            break
        del keys, dist, face
        cap *= 2
    del dist
    used = np.flatnonzero(keys != _EMPTY)
    return keys[used], face[used]


def _band_nodes(tri, normals, h, salt, count, area_done, share, share_lo, share_span):
    """(d,) keys of the band's (node, side) pairs in key order and (d,) the face of each.

    Above `BAND_SPLIT_MIN_COUNT` points on two threads (the kernel drops Python's lock), split at
    the lattice index below which half of the faces' area lies (by centroid): the halves hold
    disjoint nodes, and sorted by key they are the one call's, so the same arrays.
    """
    full = (np.iinfo(np.int64).min, np.iinfo(np.int64).max)
    if count < BAND_SPLIT_MIN_COUNT:
        parts = [_band_table(tri, normals, h, salt, count, area_done, share, share_lo, share_span, *full)]
    else:
        from concurrent.futures import ThreadPoolExecutor

        weight = np.diff(np.r_[0.0, area_done])  # the faces' area shares
        x = tri[:, :, 0].mean(axis=1)
        by_x = np.argsort(x, kind="stable")
        mid = by_x[min(int(np.searchsorted(np.cumsum(weight[by_x]), 0.5)), by_x.size - 1)]
        cut = int(math.floor(x[mid] / h))
        # each half's table for 0.6 of the points (the split by centroid is not exact); the first half
        # alone writes the progress's share (two writers would move it back and forth)
        halves = ((full[0], cut, share), (cut, full[1], np.zeros(1)))
        with ThreadPoolExecutor(2, thread_name_prefix="lattice-band") as pool:
            parts = list(pool.map(lambda r: _band_table(tri, normals, h, salt, int(_HALF_SHARE * count), area_done, r[2],
                                                        share_lo, share_span, r[0], r[1]), halves))
    keys, face = (np.concatenate(a) for a in zip(*parts))
    order = stable_argsort(keys)  # the nodes' order: independent of the faces' and of the split
    return keys[order], face[order]


def lattice_points(
    mesh: trimesh.Trimesh, count: int, *, seed: int | None = 0, stream: int = 0,
    share: np.ndarray | None = None, share_range: tuple[float, float] = (0.0, 1.0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """About ``count`` area-uniform points on the surface, the same on any tessellation of it (see the module).

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm, non-zero area
    count : int, > 0, the points wanted (the lattice side is ``sqrt(area / count)``)
    seed : int, optional
        The jitter and the priorities (same seed, surface and count: the same
        points, byte for byte; None: fresh ones).
    stream : int
        A second, independent lattice for the same seed (another use of it).
    share : (1,) float64, optional
        Written as the points are made: the share of the caller's estimated work done, from
        ``share_range[0]`` to ``share_range[1]`` over this call (the band face by face, by area;
        for a progress line that reads it from another thread: nothing here depends on it).

    Returns
    -------
    points : (d, 3) float64, mm, on the surface, in the order of their nodes
    face : (d,) int64, the face each lies on
    visit : (d,) int64, a permutation of the points: their priority order

    Raises
    ------
    ValueError
        No area, or a part so large against the lattice that its cells cannot be numbered.
    """
    # writable C arrays: trimesh's cached arrays are read-only, and a read-only argument is another
    # signature for numba to compile (the one the warm-up compiles is writable)
    tri = np.require(mesh.triangles, dtype=np.float64, requirements=("C", "W"))
    area = float(mesh.area)
    if not (math.isfinite(area) and area > 0):
        raise ValueError("the mesh has no surface area to sample")
    h = lattice_spacing_mm(area, count)
    extent = float(np.abs(np.asarray(mesh.bounds, dtype=np.float64)).max())
    if extent / h + 2 >= _COORD_HALF:
        raise ValueError(f"the part reaches {extent:.0f} mm from its origin: more than {_COORD_HALF - 2} lattice cells "
                         f"of {h:.4g} mm (ask for fewer points or move the part near its origin)")
    normals = np.require(mesh.face_normals, dtype=np.float64, requirements=("C", "W"))
    salt = _salt(seed, stream)
    share = np.zeros(1) if share is None else share
    lo, hi = (float(x) for x in share_range)
    area_done = np.cumsum(np.asarray(mesh.area_faces, dtype=np.float64)) / area  # (f,)
    keys, face = _band_nodes(tri, normals, h, salt, count, area_done, share, lo, _BAND_SHARE * (hi - lo))
    points, prio = _project(keys, face, tri, h, salt)
    visit = stable_argsort(prio)  # ties (improbable) by node
    share[0] = hi
    return points, face, visit


@numba.njit(cache=True, nogil=True)
def _cell_priority(points, cell, salt):
    """(m,) uint64: a seeded hash of the cell of side ``cell`` each point lies in (any coordinate range)."""
    out = np.empty(points.shape[0], dtype=np.uint64)
    for s in range(points.shape[0]):
        i = np.int64(math.floor(points[s, 0] / cell))
        j = np.int64(math.floor(points[s, 1] / cell))
        k = np.int64(math.floor(points[s, 2] / cell))
        key = (np.uint64(i) * np.uint64(0x9E3779B97F4A7C15)) ^ (np.uint64(j) * np.uint64(0xC2B2AE3D27D4EB4F)) \
            ^ (np.uint64(k) * np.uint64(0x165667B19E3779F9))
        out[s] = _mix(key ^ salt)
    return out


def spatial_order(points: np.ndarray, cell_mm: float, *, seed: int | None = 0) -> np.ndarray:
    """A seeded order of ``points`` (m, 3) mm by a hash of the cell of side ``cell_mm`` each lies in, (m,) int64.

    Ties (points in one cell) keep the order given.  The same points moved within their
    cells, or with others added or removed, keep their order among themselves: a
    thinning visiting them so keeps the same ones, but where points differ.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if not (math.isfinite(cell_mm) and cell_mm > 0):
        raise ValueError(f"cell_mm must be positive, got {cell_mm}")
    prio = _cell_priority(pts, float(cell_mm), _salt(seed, 0x7417))
    return stable_argsort(prio)
