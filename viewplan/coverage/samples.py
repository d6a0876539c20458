"""Coverage samples: the surface itself as the unit of coverage (``coverage.unit = "samples"``).

The study measures a face when its centroid is measured, so what a plan covers
follows the mesher's choices: a coarse face is seen or unseen as a whole, the
same surface in small faces piece by piece.  Here the surface is sampled at a
spacing tied to the camera, independent of the tessellation, and each sample is
what a viewpoint measures or not (the same frustum, depth-of-view, glance and
occlusion tests as a centroid, at the sample's point with its face's normal).

How the samples are made (`sample_coverage`):

1. a dense, area-uniform sample of the surface tied to space, not to the
   faces (`viewplan.coverage.lattice`: a seeded jittered lattice, its nodes
   within half a cell of the surface projected on it): about
   ``DENSE_PER_SAMPLE`` points per sample, the same points on any
   tessellation of the same surface; each dense point carries
   ``area_f / n_f`` of its face's area (n_f points on face f), so the
   dense points carry every face's area exactly (a face that draws none is
   handled in step 4);
2. Poisson-disk thinning of the dense points to ``spacing_mm`` apart, in the
   order of their lattice priorities (a seeded hash of each point's node: the
   same order on any tessellation): the kept points are the samples (blue
   noise: no two closer than the spacing, no gap much wider), each on one
   face, with that face's outward normal.  A point is dropped only by a kept
   point on its own side (normals less than 90 deg apart), so the two sides of
   a wall thinner than the spacing keep their samples;
2b. where the surface turns (a sample's normal and a neighbour's within twice
   the spacing more than ``turn_deg`` apart: fillets, holes, creases, the
   bunny's every curve), the dense points of those samples are thinned again to
   ``curved_spacing_mm``: the measured regions' edges there are where a coarse
   sample misses the slivers a plan must cover (measured on the bunny: the count
   converges as the spacing shrinks, `bench/scale.py` prints the table), while
   a flat face of a machined part is covered alike at the coarser spacing;
3. every dense point gives its area to the sample that dropped it (closer than
   the spacing, on its side, searched from its own grid cell outwards), so a
   sample's area share is the area of the surface around it;
4. a face that drew no dense point (a face far smaller than the dense spacing)
   gives its whole area to the sample nearest its centroid.

The face-sample weights (``face_weight``: the area of face f given to sample s,
mm^2; each face's weights sum to its area) derive every per-face figure by area;
``face_unit`` names the sample holding the largest share of each face, the one a
per-face display (times seen, diagnosis colour) reads.

Glossary: f faces, s samples, d dense points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numba
import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.spatial import cKDTree

from viewplan._sort import stable_argsort
from viewplan.coverage.lattice import lattice_points

__all__ = [
    "DENSE_PER_SAMPLE",
    "SPACING_FRACTION",
    "CURVED_RATIO",
    "TURN_DEG",
    "CoverageSamples",
    "coverage_spacing_mm",
    "estimate_sample_count",
    "sample_coverage",
    "face_values",
]

#: the normal turn (deg) within twice the spacing above which the curved spacing applies
TURN_DEG = 3.0
#: neighbours searched for the turn
_TURN_NEIGHBOURS = 16
#: neighbours further apart than this are the far side of a thin wall (cos 120 deg)
_OTHER_SIDE_COS = -0.5
#: dense points drawn per expected sample (the area a sample carries is counted in dense points)
DENSE_PER_SAMPLE = 12
#: the default flat spacing as a fraction of the camera's footprint side (0.866 mm for the study's camera)
SPACING_FRACTION = 0.0125
#: the default curved spacing as a fraction of the flat one
CURVED_RATIO = 0.5
#: dense points at most (memory: about 120 bytes each while the samples are made)
DENSE_MAX = 8_000_000
#: blue-noise samples per spacing^2 of area (Poisson-disk thinning of a dense sample, measured)
PACKING = 0.59
#: dense points assigned per batch (bounds the neighbour query's memory)
_BATCH = 1 << 19
#: neighbours searched for a sample on the same side
_NEIGHBOURS = 8
#: threads of the neighbour query (the result does not depend on them)
_QUERY_WORKERS = 2
#: hash-table slots per point (cells are fewer than points: a sparse table, short probes)
_TABLE_LOAD = 2


@dataclass(frozen=True)
class CoverageSamples:
    """Samples of a part's surface and the area each stands for.

    Attributes
    ----------
    point : (s, 3) float64, mm, on the surface
    normal : (s, 3) float64, the outward unit normal of the sample's face
    face : (s,) int64, the face each sample lies on
    area : (s,) float64, mm^2, the area each sample stands for (sums to the part's area)
    face_unit : (f,) int64, the sample holding the largest share of each face
    face_indptr : (f + 1,) int64
    face_sample : (w,) int64
    face_weight : (w,) float64, mm^2
        Face f gives ``face_weight[face_indptr[f]:face_indptr[f+1]]`` of its area to
        samples ``face_sample[...]`` (each face's weights sum to its area).
    spacing_mm : float, the Poisson-disk spacing
    dense : int, dense points drawn
    """

    point: np.ndarray
    normal: np.ndarray
    face: np.ndarray
    area: np.ndarray
    face_unit: np.ndarray
    face_indptr: np.ndarray
    face_sample: np.ndarray
    face_weight: np.ndarray
    spacing_mm: float
    dense: int

    @property
    def count(self) -> int:
        """Number of samples, s."""
        return int(self.area.size)

    def weights(self) -> sp.csr_array:
        """The (f, s) face-sample area matrix, mm^2 (CSR)."""
        f = self.face_indptr.size - 1
        return sp.csr_array((self.face_weight, self.face_sample, self.face_indptr), shape=(f, self.count))


def coverage_spacing_mm(footprint_mm: float, fraction: float = SPACING_FRACTION) -> float:
    """The default sample spacing, mm: ``fraction`` of the camera's footprint side.

    Parameters
    ----------
    footprint_mm : float, the side of the square a camera measures on a facing plane
        (`viewplan.coverage.candidate_points.footprint_side_mm`; 69.3 mm for the study's camera)
    fraction : float, dimensionless
    """
    if not (math.isfinite(footprint_mm) and footprint_mm > 0 and fraction > 0):
        raise ValueError(f"footprint ({footprint_mm} mm) and fraction ({fraction}) must be positive")
    return float(footprint_mm * fraction)


def estimate_sample_count(area_mm2: float, spacing_mm: float) -> int:
    """Samples `sample_coverage` makes on ``area_mm2`` at ``spacing_mm``, estimated (count)."""
    return int(math.ceil(PACKING * float(area_mm2) / float(spacing_mm) ** 2))


@numba.njit(cache=True, nogil=True)
def _table_slot(table_key, key, shift):  # pragma: no cover - compiled
    """Open-addressing slot of ``key`` in a table of 2^(64 - shift) slots (-1 keys are empty): Fibonacci hashing,
    the product's high bits (its low bits follow the key's low bits only: grid keys would cluster)."""
    h = (np.uint64(key) * np.uint64(11400714819323198485)) >> np.uint64(shift)
    mask = table_key.size - 1
    slot = np.int64(h) & mask
    while table_key[slot] != -1 and table_key[slot] != key:
        slot = (slot + 1) & mask
    return slot


@numba.njit(cache=True, nogil=True)
def _cell_table(keys, size, shift):  # pragma: no cover - compiled
    """A hash table of the occupied cells: (size,) keys, (size,) cell index; and (n,) cell of each point."""
    table_key = np.full(size, -1, dtype=np.int64)
    table_cell = np.full(size, -1, dtype=np.int64)
    cell_of = np.empty(keys.size, dtype=np.int64)
    cells = 0
    for i in range(keys.size):
        slot = _table_slot(table_key, keys[i], shift)
        if table_key[slot] == -1:
            table_key[slot] = keys[i]
            table_cell[slot] = cells
            cells += 1
        cell_of[i] = table_cell[slot]
    return table_key, table_cell, cell_of, cells


#: the 27 cells around a point's own, nearest first (its own cell holds most of the points that drop it)
_OFFSETS = np.array(sorted(((x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)),
                           key=lambda o: (abs(o[0]) + abs(o[1]) + abs(o[2]), o)), dtype=np.int64)


@numba.njit(cache=True, nogil=True)
def _gather_keys(points, normals, visit, lo, dims, spacing):  # pragma: no cover - compiled
    """The points and normals in the order ``visit`` (contiguous copies) and each one's cell key, in one pass."""
    n = visit.size
    pts = np.empty((n, 3), dtype=np.float64)
    nrm = np.empty((n, 3), dtype=np.float64)
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        v = visit[i]
        for k in range(3):
            pts[i, k] = points[v, k]
            nrm[i, k] = normals[v, k]
        qx = np.int64(np.floor((pts[i, 0] - lo[0]) / spacing))
        qy = np.int64(np.floor((pts[i, 1] - lo[1]) / spacing))
        qz = np.int64(np.floor((pts[i, 2] - lo[2]) / spacing))
        keys[i] = (qx * dims[1] + qy) * dims[2] + qz
    return pts, nrm, keys


@numba.njit(cache=True, nogil=True)
def _neighbour_lists(cell_key, dims, offsets):  # pragma: no cover - compiled
    """The occupied neighbours of every occupied cell, in the order of ``offsets``: CSR over cells.

    ``cell_key`` (c,) sorted, distinct.  One merge sweep per offset (a key plus a constant is
    monotonic in the sorted order), so no hash probe: (c+1,) indptr, neighbour cells (e,) int32,
    the offset index of each (e,) uint8.
    """
    c, m = cell_key.size, offsets.shape[0]
    d1, d2 = dims[1], dims[2]
    delta = np.empty(m, dtype=np.int64)
    for o in range(m):
        delta[o] = (offsets[o, 0] * d1 + offsets[o, 1]) * d2 + offsets[o, 2]
    indptr = np.zeros(c + 1, dtype=np.int64)
    for fill in range(2):
        if fill == 1:
            for r in range(c):
                indptr[r + 1] += indptr[r]
            nbr = np.empty(indptr[c], dtype=np.int32)
            off = np.empty(indptr[c], dtype=np.uint8)
        else:
            nbr = np.empty(0, dtype=np.int32)
            off = np.empty(0, dtype=np.uint8)
        ptr = np.zeros(m, dtype=np.int64)
        for r in range(c):
            key = cell_key[r]
            qz = key % d2
            qy = (key // d2) % d1
            qx = key // (d1 * d2)
            e = indptr[r]
            for o in range(m):
                jx, jy, jz = qx + offsets[o, 0], qy + offsets[o, 1], qz + offsets[o, 2]
                if jx < 0 or jy < 0 or jz < 0 or jx >= dims[0] or jy >= d1 or jz >= d2:
                    continue
                target = key + delta[o]
                p = ptr[o]
                while p < c and cell_key[p] < target:
                    p += 1
                ptr[o] = p
                if p < c and cell_key[p] == target:
                    if fill == 0:
                        indptr[r + 1] += 1
                    else:
                        nbr[e] = p
                        off[e] = o
                        e += 1
    return indptr, nbr, off


@numba.njit(cache=True, nogil=True)
def _thin_and_assign(points, normals, spacing, lo, offsets, cell_of, indptr, nbr, off):  # pragma: no cover - compiled
    """Poisson-disk thinning to ``spacing`` in the points' order: a point is dropped by a kept point closer
    than the spacing on its side (the two sides of a wall thinner than the spacing keep their own samples),
    and that point owns it (a kept point owns itself).  Returns kept (n,) bool, owner (n,) int64.

    ``cell_of`` (n,) is each point's cell, ``indptr``/``nbr``/``off`` the cells' occupied
    neighbours (`_neighbour_lists`).  The neighbours are searched in the order of ``offsets``
    (own cell first), a cell's kept points most recent first; a neighbour whose nearest side
    is a spacing or more away is skipped (1e-6 of margin against rounding: it cannot hold a
    point within the spacing).  The kept points' coordinates and normals are copied into one
    record each (48 bytes, in the order kept), so a cell's walk reads them together.
    """
    n = points.shape[0]
    cells = indptr.size - 1
    head = np.full(cells, -1, dtype=np.int32)
    rec = np.empty((max(1, n // 4), 6), dtype=np.float64)
    rec_next = np.empty(rec.shape[0], dtype=np.int32)
    rec_id = np.empty(rec.shape[0], dtype=np.int64)
    m = 0
    kept = np.zeros(n, dtype=np.bool_)
    owner = np.empty(n, dtype=np.int64)
    frac = np.empty(3, dtype=np.float64)
    s2 = spacing * spacing
    for i in range(n):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        for k in range(3):
            x = (points[i, k] - lo[k]) / spacing
            frac[k] = min(1.0, max(0.0, x - int(x)))
        c = cell_of[i]
        found = -1
        for e in range(indptr[c], indptr[c + 1]):
            o = off[e]
            gap2 = 0.0
            for k in range(3):
                if offsets[o, k] < 0:
                    gap2 += frac[k] * frac[k]
                elif offsets[o, k] > 0:
                    gap2 += (1.0 - frac[k]) * (1.0 - frac[k])
            if gap2 > 1.000001:
                continue
            j = head[nbr[e]]
            while j >= 0:
                d0 = rec[j, 0] - px
                d1 = rec[j, 1] - py
                d2 = rec[j, 2] - pz
                if d0 * d0 + d1 * d1 + d2 * d2 < s2 and rec[j, 3] * nx + rec[j, 4] * ny + rec[j, 5] * nz > 0.0:
                    found = j
                    break
                j = rec_next[j]
            if found >= 0:
                break
        if found < 0:
            if m == rec.shape[0]:
                # element by element (see `viewplan.warmup`)
                grown = np.empty((2 * m, 6), dtype=np.float64)
                g_next = np.empty(2 * m, dtype=np.int32)
                g_id = np.empty(2 * m, dtype=np.int64)
                for q in range(m):
                    for k in range(6):
                        grown[q, k] = rec[q, k]
                    g_next[q] = rec_next[q]
                    g_id[q] = rec_id[q]
                rec, rec_next, rec_id = grown, g_next, g_id
            rec[m, 0], rec[m, 1], rec[m, 2] = px, py, pz
            rec[m, 3], rec[m, 4], rec[m, 5] = nx, ny, nz
            rec_id[m] = i
            rec_next[m] = head[c]
            head[c] = m
            m += 1
            kept[i] = True
            owner[i] = i
        else:
            owner[i] = rec_id[found]
    return kept, owner


def _thin(points: np.ndarray, normals: np.ndarray, spacing: float, visit: np.ndarray):
    """Thin ``points`` to ``spacing`` in the order ``visit`` and give each its owner: (n,) bool, (n,) int64.

    The points are visited in the order ``visit`` (a permutation; copied into that order,
    so the kernel reads them in sequence).  The occupied cells of side ``spacing`` are found
    with a hash table (two slots per point, so memory is O(n) whatever the part's extent),
    then numbered in key order and given the lists of their occupied neighbours (about 12
    on a surface, 5 bytes each), so the thinning probes no table: it reads a cell's list and
    its neighbours' kept points, most of which stay in the cache.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    normals = np.ascontiguousarray(normals, dtype=np.float64)
    visit = np.ascontiguousarray(visit, dtype=np.int64)
    lo = points.min(axis=0)
    dims = np.floor((points.max(axis=0) - lo) / spacing).astype(np.int64) + 1
    pts, nrm, keys = _gather_keys(points, normals, visit, lo, dims, float(spacing))
    bits = int(max(4, math.ceil(math.log2(_TABLE_LOAD * points.shape[0] + 1))))  # at most one cell per point
    table_key, table_cell, cell_of, cells = _cell_table(keys, 1 << bits, 64 - bits)
    del keys
    cell_key = np.empty(cells, dtype=np.int64)
    used = table_cell >= 0
    cell_key[table_cell[used]] = table_key[used]
    del table_key, table_cell, used
    order = stable_argsort(cell_key)
    rank = np.empty(cells, dtype=np.int64)
    rank[order] = np.arange(cells)
    cell_of = rank[cell_of]
    indptr, nbr, off = _neighbour_lists(cell_key[order], dims, _OFFSETS)
    del rank, order, cell_key
    kept_v, owner_v = _thin_and_assign(pts, nrm, float(spacing), lo, _OFFSETS, cell_of, indptr, nbr, off)
    kept = np.zeros(points.shape[0], dtype=bool)
    kept[visit] = kept_v
    owner = np.empty(points.shape[0], dtype=np.int64)
    owner[visit] = visit[owner_v]
    return kept, owner


def _dense_points(mesh: trimesh.Trimesh, count: int, seed: int, share: np.ndarray | None = None,
                  share_range: tuple[float, float] = (0.0, 1.0)):
    """Area-uniform points tied to space, not to the faces (`viewplan.coverage.lattice`).

    Returns (d, 3) points, (d,) face, (d,) area carried (``area_f / n_f``: each face's
    area exactly), (f,) points per face and (d,) the thinning's visiting order.  ``share``
    as in `lattice_points`.
    """
    points, face, visit = lattice_points(mesh, count, seed=seed, share=share, share_range=share_range)
    area = np.asarray(mesh.area_faces, dtype=np.float64)
    per_face = np.bincount(face, minlength=area.size).astype(np.int64)
    carried = (area / np.maximum(per_face, 1))[face]
    return points, face, carried, per_face, visit


def _nearest_same_side(tree: cKDTree, sample_normal: np.ndarray, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(n,) the nearest sample to each point whose normal is within 90 deg of the point's (else the nearest)."""
    out = np.empty(points.shape[0], dtype=np.int64)
    k = min(_NEIGHBOURS, tree.n)
    for lo in range(0, points.shape[0], _BATCH):
        _, idx = tree.query(points[lo : lo + _BATCH], k=k, workers=_QUERY_WORKERS)
        idx = idx.reshape(-1, k)
        dots = np.einsum("nkj,nj->nk", sample_normal[idx], normals[lo : lo + _BATCH])
        ok = dots > 0.0
        first = np.argmax(ok, axis=1)
        first[~ok.any(axis=1)] = 0
        out[lo : lo + _BATCH] = idx[np.arange(idx.shape[0]), first]
    return out


def _face_weights(face: np.ndarray, sample: np.ndarray, weight: np.ndarray, f: int, s: int):
    """Sum the (face, sample, weight) triplets: CSR indptr (f+1,), samples, weights, and face_unit (f,)."""
    w = sp.coo_array((weight, (face, sample)), shape=(f, s)).tocsr()
    w.sum_duplicates()
    w.sort_indices()
    indptr = w.indptr.astype(np.int64)
    cols = w.indices.astype(np.int64)
    vals = w.data.astype(np.float64)
    row = np.repeat(np.arange(f, dtype=np.int64), np.diff(indptr))
    # the largest share of each face (ties: the lowest sample), found by one lexicographic sort
    order = np.lexsort((cols, -vals, row))
    first = np.r_[0, np.flatnonzero(np.diff(row[order])) + 1]
    face_unit = np.zeros(f, dtype=np.int64)
    face_unit[row[order][first]] = cols[order][first]
    return indptr, cols, vals, face_unit


def _turn_deg(point: np.ndarray, normal: np.ndarray, radius: float) -> np.ndarray:
    """(s,) deg: the largest normal turn from each sample to another within ``radius`` on its side.

    Neighbours more than 120 deg apart are the far side of a thin wall, not a turn (as in
    `viewplan.coverage.candidate_points`).
    """
    out = np.zeros(point.shape[0])
    if point.shape[0] < 2:
        return out
    tree = cKDTree(point)
    k = min(_TURN_NEIGHBOURS, point.shape[0])
    for lo in range(0, point.shape[0], _BATCH):
        d, idx = tree.query(point[lo : lo + _BATCH], k=k, distance_upper_bound=radius, workers=_QUERY_WORKERS)
        ok = np.isfinite(d)
        idx = np.where(ok, idx, 0)
        dots = np.einsum("nkj,nj->nk", normal[idx], normal[lo : lo + _BATCH])
        dots = np.where(ok & (dots > _OTHER_SIDE_COS), dots, 1.0)
        out[lo : lo + _BATCH] = np.degrees(np.arccos(np.clip(dots.min(axis=1), -1.0, 1.0)))
    return out


#: the shares of `sample_coverage`'s time that its steps end at (the dense points, the thinning,
#: the curved regions' thinning; the owners take the rest), the means of two default plans each of
#: the bunny (dense 0.53 and 0.61, thin 0.74 and 0.76, curved 0.965 and 0.98) and CTC-01 from STEP
#: (0.46 and 0.51, 0.79 and 0.81, 0.955 and 0.95), the candidate points running beside them: only
#: for its progress, never for a result
_STEP_END_SHARE = {"dense": 0.53, "thin": 0.775, "curved": 0.96}


def _adaptive_samples(points, d_normal, spacing, curved, turn_deg, visit, report=lambda share: None):
    """Samples (indices into the dense points) and each dense point's owner (a dense index).

    Thinned to ``spacing`` in the order ``visit``; where a sample's normal turns by
    ``turn_deg`` or more within twice the spacing, the dense points it owns are thinned
    again to ``curved`` instead, in the same order.  ``report(share)`` after each thinning.
    """
    kept_mask, owner = _thin(points, d_normal, float(spacing), visit)
    report(_STEP_END_SHARE["thin"])
    if curved >= spacing:
        return np.flatnonzero(kept_mask), owner
    coarse = np.flatnonzero(kept_mask)
    is_curved = np.zeros(points.shape[0], dtype=bool)
    is_curved[coarse[_turn_deg(points[coarse], d_normal[coarse], 2.0 * spacing) >= turn_deg]] = True
    region = np.flatnonzero(is_curved[owner])  # dense points of the curved samples
    if region.size == 0:
        return coarse, owner
    rank = np.empty(points.shape[0], dtype=np.int64)
    rank[visit] = np.arange(points.shape[0])
    fine_mask, fine_owner = _thin(points[region], d_normal[region], float(curved),
                                  stable_argsort(rank[region]))
    report(_STEP_END_SHARE["curved"])
    owner = owner.copy()
    owner[region] = region[fine_owner]
    kept = np.zeros(points.shape[0], dtype=bool)
    kept[coarse[~is_curved[coarse]]] = True
    kept[region[fine_mask]] = True
    return np.flatnonzero(kept), owner


def sample_coverage(
    mesh: trimesh.Trimesh, spacing_mm: float, *, curved_spacing_mm: float | None = None,
    turn_deg: float = TURN_DEG, seed: int = 0, on_progress: Callable[[float], None] | None = None,
    share: np.ndarray | None = None,
) -> CoverageSamples:
    """Blue-noise samples of the surface ``spacing_mm`` apart, with their area shares (see the module).

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm, outward normals, non-zero area
    spacing_mm : float, > 0, the least distance between two samples where the surface is flat
    curved_spacing_mm : float, optional, <= spacing_mm
        The spacing where the normal turns by ``turn_deg`` or more within twice ``spacing_mm``
        (None: ``spacing_mm`` everywhere).
    turn_deg : float, deg
    seed : int, the lattice's jitter and priorities (same seed, surface and spacing: same samples,
        byte for byte; the same surface at another tessellation: the same samples within its chord deviation)
    on_progress : callable(share), optional
        Called after each step with the share (0 .. 1) of the estimated work done (the steps
        weighed by `_STEP_END_SHARE`); nothing here depends on it.
    share : (1,) float64, optional
        The same share, written after each step and, in the dense points' step, face by face
        (`lattice_points`): for a progress line that reads it from another thread.

    Returns
    -------
    CoverageSamples

    Raises
    ------
    ValueError
        A non-positive spacing, or a mesh with no area.
    """
    curved = float(spacing_mm if curved_spacing_mm is None else curved_spacing_mm)
    if not (math.isfinite(spacing_mm) and spacing_mm > 0 and math.isfinite(curved) and 0 < curved <= spacing_mm):
        raise ValueError(f"coverage.sample_spacing_mm must be positive (and the curved spacing {curved} "
                         f"within (0, {spacing_mm}]), got {spacing_mm}")
    area = np.asarray(mesh.area_faces, dtype=np.float64)
    total = float(area.sum())
    if not (math.isfinite(total) and total > 0):
        raise ValueError("the mesh has no surface area to sample")
    count = int(min(DENSE_MAX, max(64, math.ceil(DENSE_PER_SAMPLE * estimate_sample_count(total, curved)))))
    share = np.zeros(1) if share is None else share

    def report(done: float) -> None:
        share[0] = done
        if on_progress is not None:
            on_progress(done)

    points, face, carried, per_face, visit = _dense_points(mesh, count, seed, share, (0.0, _STEP_END_SHARE["dense"]))
    report(_STEP_END_SHARE["dense"])
    normals_f = np.asarray(mesh.face_normals, dtype=np.float64)
    # 2. Poisson-disk thinning in a seeded order; 3. every dense point to the nearest sample on its side
    kept, owner_d = _adaptive_samples(points, normals_f[face], float(spacing_mm), curved, float(turn_deg), visit,
                                      report)
    renumber = np.full(points.shape[0], -1, dtype=np.int64)
    renumber[kept] = np.arange(kept.size)
    owner = renumber[owner_d]
    del renumber, owner_d
    s_point, s_face = points[kept], face[kept]
    s_normal = normals_f[s_face]
    # 4. faces without a dense point, by their centroids
    empty = np.flatnonzero(per_face == 0)
    empty_owner = _nearest_same_side(cKDTree(s_point), s_normal, np.asarray(mesh.triangles_center)[empty],
                                     normals_f[empty]) if empty.size else np.zeros(0, dtype=np.int64)
    indptr, cols, vals, face_unit = _face_weights(
        np.concatenate([face, empty]), np.concatenate([owner, empty_owner]),
        np.concatenate([carried, area[empty]]), area.size, kept.size,
    )
    s_area = np.bincount(cols, weights=vals, minlength=kept.size)
    report(1.0)
    return CoverageSamples(
        point=np.ascontiguousarray(s_point), normal=np.ascontiguousarray(s_normal), face=s_face.astype(np.int64),
        area=s_area, face_unit=face_unit, face_indptr=indptr, face_sample=cols, face_weight=vals,
        spacing_mm=float(spacing_mm), dense=int(points.shape[0]),
    )


def face_values(face_indptr: np.ndarray, face_sample: np.ndarray, face_weight: np.ndarray,
                sample_value: np.ndarray) -> np.ndarray:
    """Per-face area integral of a per-sample value: ``(W @ sample_value)`` (f,), mm^2 x value.

    With ``sample_value`` a 0/1 measured flag this is each face's measured area;
    divided by the face areas, its measured fraction.
    """
    f = np.asarray(face_indptr).size - 1
    w = sp.csr_array((np.asarray(face_weight, dtype=np.float64), np.asarray(face_sample), np.asarray(face_indptr)),
                     shape=(f, np.asarray(sample_value).size))
    return w @ np.asarray(sample_value, dtype=np.float64)
