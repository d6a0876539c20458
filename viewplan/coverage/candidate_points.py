"""Candidate positions from the surface and the camera, not from the face count.

The study seeds one candidate per sampled face, with as many samples as a
fraction of the face count: refine a mesh and the candidates (and with them the
size of every later problem) grow with it, while the surface to cover stays the
same.  Here the candidates are set per unit area instead:

1. the camera's *footprint* at the scanning distance (the side of the square it
   measures on a plane facing it: field of view and glance limit) sets the
   spacing on flat surface, ``spacing_flat_mm`` (a fraction of the footprint);
2. where the normal turns fast (curvature, edges, corners) the spacing shrinks
   towards ``spacing_curved_mm``: the turn is the largest angle between a
   point's normal and the normals of the surface within half the flat spacing
   around it (a resolution-independent measure, found on a dense area-uniform
   sample tied to space, `viewplan.coverage.lattice`, not on the faces), and
   the spacing falls geometrically from the flat to the curved value as the
   turn grows from 0 to ``turn_full_deg``;
3. a variable-radius Poisson-disk thinning of the dense sample (in the order
   of its lattice priorities, a seeded hash of each point's node) keeps points
   no closer than the smaller of their two spacings.

The result depends on the geometry, the camera and the seed only: the same
surface at two tessellations gets the same candidates (within the chord
deviation between them; exactly, to rounding, where one refines the other).

Glossary: n dense samples, s candidate points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import trimesh

from viewplan._sort import stable_argsort
from viewplan.coverage.lattice import lattice_points, spatial_order

__all__ = ["SurfaceSpacing", "footprint_side_mm", "surface_spacing_for", "sample_candidate_points", "thin_faces", "thin_points"]

#: dense pre-sample: this many points per square of the curved spacing
_DENSE_PER_CELL = 4.0
#: never more dense points than this (the spacing is raised instead)
_DENSE_MAX = 3_000_000
#: neighbours at more than this angle (deg) are the other side of a thin wall, not a turn
_OTHER_SIDE_DEG = 120.0
#: a spatial hash grid never has more cells than this (the cell grows instead)
_GRID_CELLS_MAX = 1 << 24


@dataclass(frozen=True)
class SurfaceSpacing:
    """Candidate spacing on the surface, mm.

    Attributes
    ----------
    flat_mm : float
        Spacing where the surface is flat.
    curved_mm : float
        Spacing where the normal turns by ``turn_full_deg`` or more within
        ``flat_mm / 2``.
    turn_full_deg : float
    crease_deg : float
        Neighbours whose normals differ by more than this are across a crease (a
        sharp edge, each side seen from its own side, or the far side of a thin
        wall), not a turn of the surface: they do not count.
    min_count : int
        At least this many candidate points on any part (0: no floor): where the
        spacings give fewer, blue noise at one spacing fills the part up to this
        count around the points they give (`sample_candidate_points`).
    """

    flat_mm: float
    curved_mm: float
    turn_full_deg: float
    crease_deg: float = 180.0
    min_count: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.flat_mm) and math.isfinite(self.curved_mm)) or not 0 < self.curved_mm <= self.flat_mm:
            raise ValueError(
                f"spacing must satisfy 0 < curved ({self.curved_mm}) <= flat ({self.flat_mm}) mm, both finite"
            )
        if not 0 < self.turn_full_deg <= 180:
            raise ValueError(f"turn_full_deg must be in (0, 180], got {self.turn_full_deg}")
        if not 0 < self.crease_deg <= 180:
            raise ValueError(f"crease_deg must be in (0, 180], got {self.crease_deg}")
        if int(self.min_count) != self.min_count or self.min_count < 0:
            raise ValueError(f"min_count must be a non-negative integer, got {self.min_count}")


def footprint_side_mm(scan_distance_mm: float, fov_h_deg: float, fov_v_deg: float, glance_max_deg: float) -> float:
    """Side of the square a camera measures on a plane facing it, mm.

    The smaller of the two field-of-view widths at the scanning distance and the
    diameter within which the glance angle stays under its limit.
    """
    d = float(scan_distance_mm)
    sides = [
        2.0 * d * math.tan(math.radians(fov_h_deg) / 2.0),
        2.0 * d * math.tan(math.radians(fov_v_deg) / 2.0),
        2.0 * d * math.tan(math.radians(min(glance_max_deg, 89.0))),
    ]
    return float(min(sides))


def surface_spacing_for(
    footprint_mm: float, *, flat_fraction: float, curved_fraction: float, turn_full_deg: float, crease_deg: float = 180.0
) -> SurfaceSpacing:
    """Spacing from the footprint: ``flat = flat_fraction * footprint``, ``curved = curved_fraction * footprint``."""
    return SurfaceSpacing(flat_fraction * footprint_mm, curved_fraction * footprint_mm, turn_full_deg, crease_deg)


@numba.njit(cache=True, nogil=True)
def _cell_keys(points, origin, cell, dims):
    n = points.shape[0]
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        ix = min(max(int((points[i, 0] - origin[0]) / cell), 0), dims[0] - 1)
        iy = min(max(int((points[i, 1] - origin[1]) / cell), 0), dims[1] - 1)
        iz = min(max(int((points[i, 2] - origin[2]) / cell), 0), dims[2] - 1)
        keys[i] = (ix * dims[1] + iy) * dims[2] + iz
    return keys


@numba.njit(cache=True, nogil=True)
def _max_turn(points, normals, order, keys_sorted, dims, radius, cos_other, share_lo, share_span, share):
    """Largest angle (rad) between each point's normal and its neighbours' within ``radius``.

    Points are bucketed in cells of side >= radius (``order`` sorts them by cell,
    ``keys_sorted`` are the cells in that order).  ``share[0]`` goes from ``share_lo`` by
    ``share_span`` as the points are done (a progress line reads it; nothing here does).
    """
    n = points.shape[0]
    r2 = radius * radius
    out = np.zeros(n)
    ny, nz = dims[1], dims[2]
    for a in range(n):
        i = order[a]
        k = keys_sorted[a]
        ix = k // (ny * nz)
        iy = (k // nz) % ny
        iz = k % nz
        lowest = 1.0
        for dx in range(-1, 2):
            jx = ix + dx
            if jx < 0 or jx >= dims[0]:
                continue
            for dy in range(-1, 2):
                jy = iy + dy
                if jy < 0 or jy >= ny:
                    continue
                for dz in range(-1, 2):
                    jz = iz + dz
                    if jz < 0 or jz >= nz:
                        continue
                    c = (jx * ny + jy) * nz + jz
                    lo = np.searchsorted(keys_sorted, c)
                    b = lo
                    while b < n and keys_sorted[b] == c:
                        j = order[b]
                        b += 1
                        d0 = points[j, 0] - points[i, 0]
                        d1 = points[j, 1] - points[i, 1]
                        d2 = points[j, 2] - points[i, 2]
                        if d0 * d0 + d1 * d1 + d2 * d2 > r2:
                            continue
                        cs = normals[i, 0] * normals[j, 0] + normals[i, 1] * normals[j, 1] + normals[i, 2] * normals[j, 2]
                        if cs < cos_other:
                            continue
                        if cs < lowest:
                            lowest = cs
        out[i] = math.acos(min(1.0, max(-1.0, lowest)))
        share[0] = share_lo + share_span * (a + 1) / n
    return out


@numba.njit(cache=True, nogil=True)
def _poisson_thin(points, spacing, visit, origin, cell, dims):
    """Variable-radius Poisson-disk thinning: keep a point unless a kept one is closer than min(spacings).

    ``cell`` >= the largest spacing, so the 27 cells around a point hold every
    kept point that can reject it.  Returns (n,) bool.
    """
    n = points.shape[0]
    ncell = dims[0] * dims[1] * dims[2]
    head = np.full(ncell, -1, dtype=np.int64)
    nxt = np.full(n, -1, dtype=np.int64)
    kept = np.zeros(n, dtype=np.bool_)
    ny, nz = dims[1], dims[2]
    for a in range(n):
        i = visit[a]
        ix = min(max(int((points[i, 0] - origin[0]) / cell), 0), dims[0] - 1)
        iy = min(max(int((points[i, 1] - origin[1]) / cell), 0), ny - 1)
        iz = min(max(int((points[i, 2] - origin[2]) / cell), 0), nz - 1)
        ok = True
        for dx in range(-1, 2):
            jx = ix + dx
            if jx < 0 or jx >= dims[0] or not ok:
                continue
            for dy in range(-1, 2):
                jy = iy + dy
                if jy < 0 or jy >= ny or not ok:
                    continue
                for dz in range(-1, 2):
                    jz = iz + dz
                    if jz < 0 or jz >= nz or not ok:
                        continue
                    j = head[(jx * ny + jy) * nz + jz]
                    while j >= 0:
                        h = min(spacing[i], spacing[j])
                        d0 = points[j, 0] - points[i, 0]
                        d1 = points[j, 1] - points[i, 1]
                        d2 = points[j, 2] - points[i, 2]
                        if d0 * d0 + d1 * d1 + d2 * d2 < h * h:
                            ok = False
                            break
                        j = nxt[j]
        if ok:
            kept[i] = True
            c = (ix * ny + iy) * nz + iz
            nxt[i] = head[c]
            head[c] = i
    return kept


def _grid(points: np.ndarray, cell: float) -> tuple[np.ndarray, float, np.ndarray]:
    lo = points.min(axis=0)
    extent = points.max(axis=0) - lo
    while True:
        dims = np.maximum(1, np.ceil(extent / cell).astype(np.int64) + 1)
        if int(np.prod(dims)) <= _GRID_CELLS_MAX:
            return lo, cell, dims
        cell *= 1.5


def sample_candidate_points(
    mesh: trimesh.Trimesh, spacing: SurfaceSpacing, *, seed: int | None = None, share: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Candidate points on the surface at a spacing set by the camera and the curvature.

    Where the spacings give fewer than ``spacing.min_count`` points (a part a few
    footprints across), the part is filled up to that count with blue noise at one
    spacing, ``fill_mm``, around the points already kept (`_fill_to`): on a small
    part the candidates, not the coverage samples, decide the count (the 2,694 mm^2
    turbine blade: 203 candidates select 22-26 viewpoints by seed, about 3,000 select
    17-18 on either tessellation), and there the extra candidates cost little.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm, outward normals
    spacing : SurfaceSpacing
    seed : int, optional
    share : (1,) float64, optional
        Written as the sampling runs: the share (0 .. 1) of its estimated work done (its steps
        weighed by `_STEP_SHARE`; the fill, where a part needs one, is not in it), for a progress
        line that reads it from another thread; nothing here depends on it.

    Returns
    -------
    points : (s, 3) float64, mm, on the surface
    face_index : (s,) int64, the face each point lies on
    info : dict
        ``dense`` (points of the dense sample), ``curved_mm`` / ``flat_mm`` (the
        spacings used: the curved one raised if the dense sample would exceed its
        cap), ``density_per_mm2`` (s / area), ``turn_deg_median``, ``min_count``,
        ``fill_mm`` (spacing of the fill; 0.0 without one) and ``filled`` (its points).
    """
    points, face_index, local, info = _sample_at(mesh, spacing, seed, share)
    floor = int(spacing.min_count)
    fill_mm, filled = 0.0, 0
    if face_index.size < floor:
        before = face_index.size
        points, face_index, fill_mm = _fill_to(mesh, points, face_index, local, floor, seed)
        filled = int(face_index.size - before)
        area = float(mesh.area)
        info["density_per_mm2"] = float(face_index.size / area) if area > 0 else 0.0
    info.update(min_count=floor, fill_mm=fill_mm, filled=filled)
    return points, face_index, info


#: blue noise at spacing r fills about this many points per r^2 of surface (random sequential packing, 2-D)
_FILL_PER_R2 = 0.69
#: tries at a smaller fill spacing to meet ``SurfaceSpacing.min_count``; each aims this much below the last count's
_FLOOR_TRIES = 4
_FLOOR_MARGIN = 0.95


def _fill_to(
    mesh: trimesh.Trimesh, points: np.ndarray, face_index: np.ndarray, local: np.ndarray, floor: int,
    seed: int | None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """``points`` (k, 3) with spacings ``local`` (k,) mm, filled with blue noise to at least ``floor`` points.

    An area-uniform pool at `_DENSE_PER_CELL` points per fill cell is thinned after
    the kept points (which all stay: they already keep their spacings), every pool
    point at the one spacing ``fill``, first from the count the area asks for, then
    smaller by the square root of the shortfall.  Returns the points, their faces
    and ``fill`` in mm.
    """
    area = float(mesh.area)
    fill = math.sqrt(_FILL_PER_R2 * area / floor) * _FLOOR_MARGIN
    k = face_index.size
    for attempt in range(_FLOOR_TRIES):
        count = int(min(_DENSE_MAX, max(floor, math.ceil(_DENSE_PER_CELL * area / fill**2))))
        pool, pool_face, pool_visit = lattice_points(mesh, count, seed=seed, stream=1 + attempt)
        count = pool_face.size
        allp = np.concatenate([points, pool])
        # a kept point's spacing above the fill's changes no test (every pair with a pool point takes the smaller),
        # so cap it: the grid's cell is then the fill spacing
        spacing = np.concatenate([np.minimum(local, fill), np.full(count, fill)])
        visit = np.concatenate([np.arange(k), k + pool_visit]).astype(np.int64)
        origin, cell, dims = _grid(allp, fill)
        keep = np.flatnonzero(_poisson_thin(allp, spacing, visit, origin, cell, dims))
        if keep.size >= floor or attempt == _FLOOR_TRIES - 1:
            break
        fill *= math.sqrt(keep.size / floor) * _FLOOR_MARGIN
    return allp[keep], np.concatenate([face_index, pool_face])[keep], fill


#: the shares of the adaptive sampling's time in its steps (the dense points, their cells, the normal
#: turn, the thinning), measured on the bunny and CTC-01: only for its progress, never for a result
_STEP_SHARE = {"lattice": 0.22, "cells": 0.02, "turn": 0.6, "thin": 0.16}


def _sample_at(
    mesh: trimesh.Trimesh, spacing: SurfaceSpacing, seed: int | None, share: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """The curvature-adaptive sampling of `sample_candidate_points`: points, faces, their spacings (mm), info."""
    area = float(mesh.area)
    curved = float(spacing.curved_mm)
    count = int(math.ceil(_DENSE_PER_CELL * area / curved**2))
    if count > _DENSE_MAX:
        curved = math.sqrt(_DENSE_PER_CELL * area / _DENSE_MAX)
        count = _DENSE_MAX
    flat = max(float(spacing.flat_mm), curved)
    count = max(count, 1)
    share = np.zeros(1) if share is None else share
    at = np.cumsum([0.0] + [_STEP_SHARE[k] for k in ("lattice", "cells", "turn", "thin")])  # where each step begins
    points, face_index, visit = lattice_points(mesh, count, seed=seed, share=share, share_range=(at[0], at[1]))
    count = face_index.size
    normals = np.asarray(mesh.face_normals, dtype=np.float64)[face_index]
    # (n,) normal turn within half the flat spacing
    radius = flat / 2.0
    origin, cell, dims = _grid(points, radius)
    keys = _cell_keys(points, origin, cell, dims)
    order = stable_argsort(keys)
    share[0] = at[2]
    crease = min(float(spacing.crease_deg), _OTHER_SIDE_DEG)
    turn = _max_turn(points, normals, order, keys[order], dims, min(radius, cell), math.cos(math.radians(crease)),
                     at[2], at[3] - at[2], share)
    # spacing falls geometrically from flat to curved as the turn reaches turn_full_deg
    t = np.clip(np.degrees(turn) / spacing.turn_full_deg, 0.0, 1.0)
    local = flat * (curved / flat) ** t  # (n,) mm
    origin, cell, dims = _grid(points, flat)
    kept = _poisson_thin(points, local, visit, origin, cell, dims)
    keep = np.flatnonzero(kept)
    share[0] = at[4]
    info = {
        "dense": int(count),
        "curved_mm": curved,
        "flat_mm": flat,
        "density_per_mm2": float(keep.size / area) if area > 0 else 0.0,
        "turn_deg_median": float(np.degrees(np.median(turn))) if turn.size else 0.0,
    }
    return points[keep], face_index[keep], local[keep], info


def thin_faces(
    mesh: trimesh.Trimesh, face_index: np.ndarray, spacing_mm: float, *, seed: int | None = None
) -> np.ndarray:
    """Faces whose centroids are at least ``spacing_mm`` apart (Poisson-disk, seeded order), increasing.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
    face_index : (m,) int, candidate faces
    spacing_mm : float, > 0

    Returns
    -------
    (t,) int64, a subset of ``face_index``
    """
    face_index = np.unique(np.asarray(face_index, dtype=np.int64))
    if face_index.size == 0:
        return face_index
    if not spacing_mm > 0:
        raise ValueError(f"spacing_mm must be positive, got {spacing_mm}")
    points = np.asarray(mesh.triangles_center, dtype=np.float64)[face_index]
    return face_index[thin_points(points, spacing_mm, seed=seed)]


def thin_points(points: np.ndarray, spacing_mm: float, *, seed: int | None = None) -> np.ndarray:
    """Which points to keep so that no two kept are closer than ``spacing_mm`` (Poisson-disk, seeded order).

    The order is a seeded hash of the cell (side ``spacing_mm / 8``) each point lies in,
    ties in the order given: the same points, moved a little or given in another order
    (the unmeasured samples of the same surface at another tessellation), are visited
    alike, and a point that moves to another cell changes its own place only.

    Parameters
    ----------
    points : (m, 3) float, mm
    spacing_mm : float, > 0

    Returns
    -------
    (m,) bool
    """
    points = np.asarray(points, dtype=np.float64)
    if points.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    if not spacing_mm > 0:
        raise ValueError(f"spacing_mm must be positive, got {spacing_mm}")
    origin, cell, dims = _grid(points, float(spacing_mm))
    local = np.full(points.shape[0], float(spacing_mm))
    return _poisson_thin(points, local, spatial_order(points, spacing_mm / 8.0, seed=seed), origin, cell, dims)
