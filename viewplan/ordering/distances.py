"""Collision-free travel distances between viewpoints (study 3.2.3.1), in independent chunks.

A leg from viewpoint a to b is

* the straight segment, with its exact length, when the segment *keeps the clearance*:
  every point sampled along it (at most half a grid step apart) has a free nearest grid
  point, and it does not intersect the mesh (an Open3D ray test, exact);
* otherwise a detour, computed once per pair (from the lexicographically first
  position's row): one dijkstra3d ``euclidean_distance_field`` per source on a
  stride-s subsample of the grid (conservatively eroded so every coarse edge is clear on
  the fine grid) gives the whole row; for each blocked target the grid path is read off
  the field by steepest descent, then shortened by line of sight on the fine grid (each sight
  line's walk steps over the samples the grid's room, `grid_room`, proves free)
  (greedy string pulling; then sweeps that pull each corner towards its neighbours'
  chord or slide it along a segment while the segments stay clear; then the segments
  at sharp corners are split and pulled again, so the polyline can wrap a curved
  part).  Its length is the polyline's, so it approaches the true shortest path rather
  than the 26-connected grid's (on a sphere: 0.4 % above the analytic geodesic on
  average, 3 % at worst).

A viewpoint whose nearest grid point is occupied enters the grid at the nearest free
grid point (the straight leg to it is part of the polyline and of the length).  Entries
off the diagonal are floored at ``MIN_DISTANCE_MM`` (two viewpoints at one position).
Unreachable targets (an enclosed cavity) give ``inf``.

Clearance is the grid's: a point of an accepted segment is at least
``clearance - |spacing| / 2`` from the surface (half a cell diagonal), and no segment
crosses the mesh.  The promise made to the robot cell is tighter, ``clearance - max
spacing / 2`` (half a grid cell), and is kept against the mesh, not the grid:
``enforce_leg_clearance`` samples every leg densely, bounds its distance to the surface
between samples (the distance is 1-Lipschitz), and re-routes a leg that comes closer by
pushing the offending points out along the surface normal (splitting its segments)
until it keeps the clearance, or, where that fails (a wall or edge thinner than a cell),
re-plans it on a fine local grid of the mesh's exact distance (`viewplan.ordering.replan`);
a leg that cannot be re-routed is reported, never passed.
dijkstra3d holds the GIL: run chunks in processes for parallelism.

Glossary: n viewpoints (tour stops), c sources of one chunk, w waypoints of one leg.
"""

from __future__ import annotations

import hashlib
import math
import threading
import weakref
from dataclasses import dataclass
from typing import Callable, Sequence

import numba as nb
import numpy as np
import scipy.ndimage as ndi
import trimesh

import dijkstra3d
from viewplan._open3d import o3d
from viewplan.geometry.grid import OccupancyGrid, mesh_scene
# the kernels and the string pulling's parameters (warmup compiles _los_batch from here)
from viewplan.ordering._gridpath import (  # noqa: F401
    PULL_BISECTIONS, PULL_SWEEPS, REFINE_ROUNDS, SPLIT_TURN_DEG, _descend, _los, _los_batch, _pull, _taut, free_room,
)
from viewplan.ordering.replan import LOCAL_ATTEMPTS, LOCAL_SPACING_FRACTION, replan_leg

__all__ = [
    "MIN_DISTANCE_MM",
    "compute_distance_rows",
    "assemble_distance_matrix",
    "compute_distance_matrix",
    "leg_waypoints",
    "tour_legs",
    "polyline_length",
    "segments_clear",
    "field_stride_for",
    "grid_room",
    "LegClearance",
    "clearance_tolerance_mm",
    "leg_clearance_bounds",
    "enforce_leg_clearance",
]

#: floor of an off-diagonal distance (two viewpoints at one position), mm
MIN_DISTANCE_MM = 1e-3
#: line-of-sight sampling step as a fraction of the smallest grid spacing
LOS_STEP_FRACTION = 0.5
#: the share of a distance-row chunk's time its set-up takes (its straight segments; the entry points
#: are made once per process, `_context`), reported as that share of each of its rows once made:
#: about 0.01 on the bunny's chunks of 32 rows; only for the progress
ROW_SETUP_SHARE = 0.02
#: legs whose straight segments `tour_legs` checks in one call (its progress moves between calls)
STRAIGHT_CHECK_LEGS = 64
#: the shares of making a leg that `tour_legs` reports for its set-up (the entry points: all legs at
#: once) and for the leg's straight-segment check, the rest once the leg is made; measured in CTC-01's
#: plan (for 641 legs: set-up 0.25 s, checks 0.24 s, the legs 1.5 s): only for the progress
LEG_STEP_SHARE = {"setup": 0.15, "straight": 0.15}
#: the coarse grid for distance fields gets at most this many points (sets the stride)
COARSE_POINTS_MAX = 200_000
#: clearance check of exported legs: sample step as a fraction of the smallest grid spacing
CLEARANCE_STEP_FRACTION = 0.1
#: re-routing: rounds of pushing points out, and how far past the clearance they go
#: (a fraction of the smallest grid spacing, so the chords between them keep it too)
REROUTE_ROUNDS = 16
REROUTE_MARGIN_FRACTION = 0.1


# ----------------------------------------------------------------------------- numba kernels


@nb.njit(nogil=True, cache=True)
def _detour_paths(field, stride, cspacing, room, origin, spacing, step, src_xyz, src_entry, tgt_xyz, tgt_entry, tgt_coarse, sweeps, bisections, rounds, cos_split):
    """Polylines from one source to many targets through the source's coarse field.

    Returns lengths (t,), vertices (V, 3) and offsets (t + 1,) into them; an
    unreachable target has length inf and no vertices.
    """
    t_count = tgt_xyz.shape[0]
    lengths = np.empty(t_count)
    offsets = np.zeros(t_count + 1, dtype=np.int64)
    verts = np.empty((max(16 * t_count, 16), 3))
    used = 0
    # rows are copied coordinate by coordinate (no slice assignment: see `viewplan.warmup`)
    head = 0
    for a in range(3):
        if src_xyz[a] != src_entry[a]:
            head = 1
    for t in range(t_count):
        cpath = _descend(field, cspacing, tgt_coarse[t])
        if cpath.shape[0] == 0:
            lengths[t] = np.inf
            offsets[t + 1] = used
            continue
        k = cpath.shape[0]
        # chain source entry -> coarse nodes (reversed descent) -> target entry
        chain = np.empty((k + 2, 3))
        for a in range(3):
            chain[0, a] = src_entry[a]
            chain[k + 1, a] = tgt_entry[t, a]
        for q in range(k):
            node = cpath[k - 1 - q]
            for a in range(3):
                chain[q + 1, a] = origin[a] + node[a] * stride * spacing[a]
        pulled = _pull(chain, room, origin, spacing, step, sweeps, bisections, rounds, cos_split)
        tail = 0
        for a in range(3):
            if tgt_xyz[t, a] != tgt_entry[t, a]:
                tail = 1
        w = pulled.shape[0] + head + tail
        while used + w > verts.shape[0]:
            grown = np.empty((2 * verts.shape[0], 3))
            for q in range(used):
                for a in range(3):
                    grown[q, a] = verts[q, a]
            verts = grown
        for a in range(3):
            if head:
                verts[used, a] = src_xyz[a]
            for q in range(pulled.shape[0]):
                verts[used + head + q, a] = pulled[q, a]
            if tail:
                verts[used + w - 1, a] = tgt_xyz[t, a]
        total = 0.0
        for q in range(used + 1, used + w):
            d0 = verts[q, 0] - verts[q - 1, 0]
            d1 = verts[q, 1] - verts[q - 1, 1]
            d2 = verts[q, 2] - verts[q - 1, 2]
            total += math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        lengths[t] = total
        used += w
        offsets[t + 1] = used
    return lengths, verts[:used], offsets


# ----------------------------------------------------------------------------- helpers


def field_stride_for(grid: OccupancyGrid) -> int:
    """Stride of the coarse grid that carries the distance fields (1 for small grids)."""
    return max(1, int(math.ceil((int(np.prod(grid.shape)) / COARSE_POINTS_MAX) ** (1.0 / 3.0) - 1e-9)))


def _as_scene(mesh_scene_or_mesh):
    if isinstance(mesh_scene_or_mesh, trimesh.Trimesh):
        return mesh_scene(mesh_scene_or_mesh)
    if isinstance(mesh_scene_or_mesh, o3d.t.geometry.RaycastingScene):
        return mesh_scene_or_mesh
    raise TypeError("mesh_scene_or_mesh must be a trimesh.Trimesh or an open3d RaycastingScene")


_COARSE_CACHE: "weakref.WeakKeyDictionary[OccupancyGrid, dict]" = weakref.WeakKeyDictionary()


def _coarse_free(grid: OccupancyGrid, stride: int) -> np.ndarray:
    """Free points of the stride-s subsample, eroded so every coarse edge is clear on the grid.

    A coarse point is free when every grid point within r = ceil(s/2) of it (max norm)
    is: then every point of an edge to a 26-neighbour has a free nearest grid point.
    Cached per grid object (grids are immutable).
    """
    per_grid = _COARSE_CACHE.setdefault(grid, {})
    if stride not in per_grid:
        occ = np.ascontiguousarray(grid.occupied)
        r = 0 if stride == 1 else int(math.ceil(stride / 2))
        eroded = ndi.maximum_filter(occ, size=2 * r + 1, mode="nearest") if r else occ
        per_grid[stride] = np.ascontiguousarray(~eroded[::stride, ::stride, ::stride])
    return per_grid[stride]


_ROOM_CACHE: "weakref.WeakKeyDictionary[OccupancyGrid, np.ndarray]" = weakref.WeakKeyDictionary()
_ROOM_LOCK = threading.Lock()


def grid_room(grid: OccupancyGrid) -> np.ndarray:
    """`free_room` of the grid's occupancy (what the line-of-sight kernels read), made once per grid
    object in a process (grids are immutable; a thread asking while another makes it waits)."""
    with _ROOM_LOCK:
        room = _ROOM_CACHE.get(grid)
        if room is None:
            room = free_room(grid.occupied)
            _ROOM_CACHE[grid] = room
        return room


class _Context:
    """Arrays shared by every source of the viewpoints: fine and coarse grid, entries, scene
    (one per grid, viewpoints, scene and stride in a process: `_context`)."""

    def __init__(self, grid: OccupancyGrid, positions: np.ndarray, scene, stride: int | None):
        self.grid = grid
        self.scene = scene
        self.room = grid_room(grid)
        self.origin = np.asarray(grid.origin_mm, dtype=np.float64)
        self.spacing = np.asarray(grid.spacing_mm, dtype=np.float64)
        self.step = LOS_STEP_FRACTION * float(self.spacing.min())
        self.stride = field_stride_for(grid) if stride is None else int(stride)
        if self.stride < 1:
            raise ValueError(f"field_stride must be >= 1, got {stride}")
        s = self.stride
        self.coarse_free = _coarse_free(grid, s)
        self.cspacing = self.spacing * s
        self.positions = positions
        # entry points: the position itself when its grid point is free, else the nearest free point
        free_here = grid.is_free(positions)
        entry = positions.copy()
        if (~free_here).any():
            entry[~free_here] = grid.nearest_free(positions[~free_here])
        self.entry = entry
        self.coarse_index = self._nearest_coarse(entry)

    def _nearest_coarse(self, xyz: np.ndarray) -> np.ndarray:
        """(m, 3) int64: the free coarse point nearest to each position (local search)."""
        cgrid = OccupancyGrid(~self.coarse_free, self.origin, self.cspacing)
        if not self.coarse_free.any():
            raise ValueError("the coarse distance grid has no free point: grid too tight for the clearance")
        return cgrid.nearest_free(xyz, return_index=True)[1].reshape(-1, 3)

    def straight_clear(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(m,) bool: segments a-b clear on the grid and not crossing the mesh."""
        clear = _los_batch(self.room, self.origin, self.spacing, self.step, a, b)
        if clear.any():
            idx = np.flatnonzero(clear)
            clear[idx] = ~_segments_hit_mesh(self.scene, a[idx], b[idx])
        return clear

    def detours(self, src: int, targets: np.ndarray):
        """Detour polylines from viewpoint ``src`` to each of ``targets``."""
        c = self.coarse_index[src]
        field = dijkstra3d.euclidean_distance_field(
            self.coarse_free, tuple(int(x) for x in c), anisotropy=tuple(float(x) for x in self.cspacing)
        )
        return _detour_paths(
            np.ascontiguousarray(field, dtype=np.float32),
            self.stride,
            self.cspacing,
            self.room,
            self.origin,
            self.spacing,
            self.step,
            self.positions[src],
            self.entry[src],
            np.ascontiguousarray(self.positions[targets]),
            np.ascontiguousarray(self.entry[targets]),
            np.ascontiguousarray(self.coarse_index[targets]),
            PULL_SWEEPS,
            PULL_BISECTIONS,
            REFINE_ROUNDS,
            math.cos(math.radians(SPLIT_TURN_DEG)),
        )


_CONTEXTS: "weakref.WeakKeyDictionary[OccupancyGrid, dict]" = weakref.WeakKeyDictionary()
_CONTEXTS_LOCK = threading.Lock()
#: contexts kept per grid object (the distance rows' viewpoints, a setup's, a tool path's pairs)
_CONTEXTS_PER_GRID = 4


def _context(grid: OccupancyGrid, positions: np.ndarray, scene, stride: int | None) -> _Context:
    """The `_Context` of these viewpoints, made once per process and shared by the chunks that ask
    for it (the distance rows' chunks all share the grid and the viewpoints); a chunk asking while
    another makes it waits for that one.  Keyed by the grid object, the positions' bytes, the
    scene object and the stride; nothing in a context changes once made."""
    positions = np.ascontiguousarray(positions, dtype=np.float64)
    key = (hashlib.blake2b(positions.tobytes(), digest_size=16).hexdigest(), positions.shape, id(scene), stride)
    with _CONTEXTS_LOCK:
        per_grid = _CONTEXTS.setdefault(grid, {})
        ctx = per_grid.get(key)
        if ctx is None:
            ctx = _Context(grid, positions, scene, stride)  # holds the scene: its id stays unique
            per_grid[key] = ctx
            while len(per_grid) > _CONTEXTS_PER_GRID:
                per_grid.pop(next(iter(per_grid)))
        return ctx


def _owns(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m,) bool: whether a is lexicographically before b (x, then y, then z).

    A blocked pair's detour is computed once, from the field of the position that
    comes first; ``leg_waypoints`` applies the same rule, so it reproduces the entry.
    """
    a = np.asarray(a).reshape(-1, 3)
    b = np.asarray(b).reshape(-1, 3)
    out = np.zeros(len(a), dtype=bool)
    undecided = np.ones(len(a), dtype=bool)
    for axis in range(3):
        less = undecided & (a[:, axis] < b[:, axis])
        out |= less
        undecided &= a[:, axis] == b[:, axis]
    return out


def _segments_hit_mesh(scene, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m,) bool: whether each segment a-b intersects the mesh (first-hit ray test)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    if len(a) == 0:
        return np.zeros(0, dtype=bool)
    d = b - a
    rays = np.concatenate([a, d], axis=1).astype(np.float32)  # t in [0, 1] spans the segment
    t_hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    return t_hit <= 1.0


def segments_clear(
    grid: OccupancyGrid, a: np.ndarray, b: np.ndarray, *, mesh_scene_or_mesh
) -> np.ndarray:
    """Whether each segment keeps the grid's clearance and does not cross the mesh.

    Parameters
    ----------
    grid : OccupancyGrid
    a, b : (m, 3) float, mm
        Segment ends.
    mesh_scene_or_mesh : trimesh.Trimesh or RaycastingScene

    Returns
    -------
    (m,) bool
    """
    a = np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(-1, 3))
    b = np.ascontiguousarray(np.asarray(b, dtype=np.float64).reshape(-1, 3))
    if a.shape != b.shape:
        raise ValueError(f"a and b must have one shape, got {a.shape} and {b.shape}")
    scene = _as_scene(mesh_scene_or_mesh)
    step = LOS_STEP_FRACTION * float(grid.spacing_mm.min())
    clear = _los_batch(grid_room(grid), grid.origin_mm, grid.spacing_mm, step, a, b)
    if clear.any():
        idx = np.flatnonzero(clear)
        clear[idx] = ~_segments_hit_mesh(scene, a[idx], b[idx])
    return clear


def _check_positions(grid: OccupancyGrid, positions: np.ndarray) -> np.ndarray:
    if not isinstance(grid, OccupancyGrid):
        raise TypeError("grid must be an OccupancyGrid")
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"positions must be (n,3), got {positions.shape}")
    if not np.all(np.isfinite(positions)):
        raise ValueError("positions must be finite")
    return np.ascontiguousarray(positions)


def _check_clearance(grid: OccupancyGrid, clearance_mm: float | None) -> None:
    if clearance_mm is None:
        return
    if not np.isfinite(clearance_mm) or clearance_mm < 0:
        raise ValueError(f"clearance_mm must be finite and >= 0, got {clearance_mm}")
    if grid.clearance_mm is not None and abs(grid.clearance_mm - clearance_mm) > 1e-9:
        raise ValueError(
            f"clearance_mm ({clearance_mm}) differs from the grid's ({grid.clearance_mm}): "
            "the clearance is built into the grid; rebuild it"
        )


# ----------------------------------------------------------------------------- public API


def compute_distance_rows(
    grid: OccupancyGrid,
    positions: np.ndarray,
    source_index: np.ndarray,
    *,
    mesh_scene_or_mesh,
    clearance_mm: float | None = None,
    field_stride: int | None = None,
    on_progress: Callable[[int], None] | None = None,
) -> np.ndarray:
    """Rows of the collision-free distance matrix for some source viewpoints.

    Independent of other chunks (safe to run in separate processes).

    Parameters
    ----------
    grid : OccupancyGrid
        Built with the clearance wanted (``build_occupancy_grid``).
    positions : (n, 3) float, mm
        Every viewpoint's camera origin.
    source_index : (c,) int
        The rows to compute.
    mesh_scene_or_mesh : trimesh.Trimesh or RaycastingScene
        The part, for the exact segment-mesh intersection test.
    clearance_mm : float, optional
        Checked against ``grid.clearance_mm`` when both are known (the clearance is the grid's).
    field_stride : int, optional
        Subsampling of the grid for the distance fields; default keeps the coarse grid
        under ``COARSE_POINTS_MAX`` points (4 for 200^3, 1 for 58^3 and smaller).
    on_progress : callable(done), optional
        Called with the rows done, in fractions of a row: the chunk's set-up (its straight
        segments; the entry points are made once per process, `_context`) counts
        `ROW_SETUP_SHARE` of each row, reported once it is made, the rest after each row's
        detours (for a progress line; nothing here depends on it).

    Returns
    -------
    (c, n) float, mm
        Row r holds the leg lengths from ``positions[source_index[r]]``; 0 on the
        diagonal, >= ``MIN_DISTANCE_MM`` elsewhere.  A pair that needs a detour is
        computed once, in the row of its lexicographically first position (x, then y,
        then z); the other row holds inf there, and ``assemble_distance_matrix`` takes
        the smaller of the two.  inf in both rows: unreachable.
    """
    positions = _check_positions(grid, positions)
    _check_clearance(grid, clearance_mm)
    source_index = np.asarray(source_index, dtype=np.int64).reshape(-1)
    n = len(positions)
    if source_index.size and (source_index.min() < 0 or source_index.max() >= n):
        raise ValueError(f"source_index must lie in [0, {n}), got {source_index.min()}..{source_index.max()}")
    rows = np.zeros((len(source_index), n), dtype=np.float64)
    if len(source_index) == 0 or n == 0:
        return rows
    ctx = _context(grid, positions, _as_scene(mesh_scene_or_mesh), field_stride)

    # (c, n) straight segments, all at once
    src = np.repeat(source_index, n)
    dst = np.tile(np.arange(n), len(source_index))
    straight = np.linalg.norm(positions[dst] - positions[src], axis=1)
    clear = ctx.straight_clear(positions[src], positions[dst]).reshape(len(source_index), n)
    rows[:] = straight.reshape(len(source_index), n)

    setup = ROW_SETUP_SHARE * len(source_index)
    if on_progress is not None:
        on_progress(setup)
    clear |= straight.reshape(clear.shape) == 0.0  # one position twice: the floor, no path
    # a blocked pair is computed by the row of its lexicographically first position only
    owned = _owns(positions[src], positions[dst]).reshape(clear.shape)
    rows[~clear] = np.inf
    for r, s in enumerate(source_index):
        targets = np.flatnonzero(~clear[r] & owned[r])
        if targets.size:
            lengths, _verts, _off = ctx.detours(int(s), targets)
            rows[r, targets] = lengths
        if on_progress is not None:
            on_progress(setup + (1.0 - ROW_SETUP_SHARE) * (r + 1))
    rows = np.maximum(rows, MIN_DISTANCE_MM)
    rows[np.arange(len(source_index)), source_index] = 0.0
    return rows


def assemble_distance_matrix(
    row_chunks: Sequence[np.ndarray], source_index_chunks: Sequence[np.ndarray]
) -> np.ndarray:
    """Join row chunks into the symmetric matrix (min of the two directions).

    Parameters
    ----------
    row_chunks : sequence of (c_i, n) float
        Outputs of ``compute_distance_rows``.
    source_index_chunks : sequence of (c_i,) int
        The source indices of each chunk; together they must cover 0..n-1 exactly once.

    Returns
    -------
    (n, n) float, mm
        Symmetric, zero diagonal.
    """
    if len(row_chunks) != len(source_index_chunks):
        raise ValueError("row_chunks and source_index_chunks must have one length")
    if not row_chunks:
        return np.zeros((0, 0))
    n = np.asarray(row_chunks[0]).shape[1]
    full = np.full((n, n), np.nan)
    seen = np.zeros(n, dtype=np.int64)
    for rows, idx in zip(row_chunks, source_index_chunks):
        rows = np.asarray(rows, dtype=np.float64)
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        if rows.shape != (len(idx), n):
            raise ValueError(f"a row chunk has shape {rows.shape}, expected ({len(idx)}, {n})")
        full[idx] = rows
        np.add.at(seen, idx, 1)
    if np.any(seen != 1):
        missing = np.flatnonzero(seen == 0)
        dup = np.flatnonzero(seen > 1)
        raise ValueError(f"source chunks must cover every row once (missing {missing[:5]}, repeated {dup[:5]})")
    sym = np.minimum(full, full.T)
    np.fill_diagonal(sym, 0.0)
    return sym


def _leg(ctx: _Context, a: int, b: int, clear: bool | None = None) -> np.ndarray:
    """Polyline a -> b as the matrix measures it (straight, or the owner's detour)."""
    pa, pb = ctx.positions[a], ctx.positions[b]
    if a == b or np.array_equal(pa, pb):
        return ctx.positions[[a, b]].copy()
    if clear is None:
        clear = bool(ctx.straight_clear(ctx.positions[[a]], ctx.positions[[b]])[0])
    if clear:
        return ctx.positions[[a, b]].copy()
    src, dst = (a, b) if _owns(pa, pb)[0] else (b, a)
    lengths, verts, off = ctx.detours(src, np.array([dst]))
    if not np.isfinite(lengths[0]):
        return np.zeros((0, 3))
    path = verts[off[0] : off[1]]
    return (path if src == a else path[::-1]).copy()


def leg_waypoints(
    grid: OccupancyGrid,
    a_xyz: np.ndarray,
    b_xyz: np.ndarray,
    *,
    mesh_scene_or_mesh,
    clearance_mm: float | None = None,
    field_stride: int | None = None,
) -> np.ndarray:
    """The collision-free polyline of one leg, as measured in the distance matrix.

    Straight when clear, else the detour from the field of the lexicographically first
    end (reversed when that is b), exactly as ``compute_distance_rows`` computes it, so
    its length equals the matrix entry (up to the ``MIN_DISTANCE_MM`` floor).

    Parameters
    ----------
    grid : OccupancyGrid
    a_xyz, b_xyz : (3,) float, mm
        From and to.
    mesh_scene_or_mesh : trimesh.Trimesh or RaycastingScene
    clearance_mm, field_stride : as in ``compute_distance_rows``

    Returns
    -------
    (w, 3) float, mm
        Starts at ``a_xyz`` and ends at ``b_xyz``; w = 2 for a straight leg (and for
        a == b); empty when b cannot be reached.
    """
    pair = _check_positions(grid, np.stack([np.asarray(a_xyz, dtype=np.float64), np.asarray(b_xyz, dtype=np.float64)]))
    _check_clearance(grid, clearance_mm)
    ctx = _Context(grid, pair, _as_scene(mesh_scene_or_mesh), field_stride)
    return _leg(ctx, 0, 1)


def tour_legs(
    grid: OccupancyGrid,
    positions: np.ndarray,
    order: np.ndarray,
    *,
    mesh_scene_or_mesh,
    closed: bool,
    clearance_mm: float | None = None,
    field_stride: int | None = None,
    on_leg: Callable[[int], None] | None = None,
) -> list[np.ndarray]:
    """The legs of a tour, each as ``leg_waypoints`` gives it, sharing one set-up.

    Parameters
    ----------
    grid : OccupancyGrid
    positions : (n, 3) float, mm
    order : (n,) int
        Visiting order.
    mesh_scene_or_mesh : trimesh.Trimesh or RaycastingScene
    closed : bool
        Also return the closing leg (last stop back to the first).
    on_leg : callable(done), optional
        Called with the legs made so far, in fractions of a leg (`LEG_STEP_SHARE`): the set-up
        (the legs' entry points, all at once), the straight segments checked
        (`STRAIGHT_CHECK_LEGS` at a time), then each leg made; for a progress line, nothing
        here depends on it.

    Returns
    -------
    list of (w_i, 3) float
        Leg i goes from ``order[i]`` to ``order[i + 1]`` (n - 1 legs, or n when closed).
    """
    positions = _check_positions(grid, positions)
    _check_clearance(grid, clearance_mm)
    order = np.asarray(order, dtype=np.int64).reshape(-1)
    if order.size and (order.min() < 0 or order.max() >= len(positions)):
        raise ValueError("order indexes positions out of range")
    a_idx = order[:-1] if not closed else order
    b_idx = order[1:] if not closed else np.roll(order, -1)
    tell = on_leg if on_leg is not None else (lambda done: None)
    n = len(a_idx)
    setup, straight = LEG_STEP_SHARE["setup"], LEG_STEP_SHARE["straight"]
    ctx = _Context(grid, positions, _as_scene(mesh_scene_or_mesh), field_stride)
    tell(setup * n)
    # the straight segments, a batch at a time (each segment's answer is its own: the same as in one call)
    clear = np.zeros(n, dtype=bool)
    for lo in range(0, n, STRAIGHT_CHECK_LEGS):
        hi = min(lo + STRAIGHT_CHECK_LEGS, n)
        clear[lo:hi] = ctx.straight_clear(positions[a_idx[lo:hi]], positions[b_idx[lo:hi]])
        tell(setup * n + straight * hi)
    legs = []
    for a, b, ok in zip(a_idx, b_idx, clear):
        legs.append(_leg(ctx, int(a), int(b), bool(ok)))
        tell((setup + straight) * n + (1.0 - setup - straight) * len(legs))
    return legs


def polyline_length(points: np.ndarray) -> float:
    """Length (mm) of a (w, 3) polyline; inf when empty."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return float("inf")
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def compute_distance_matrix(
    grid: OccupancyGrid,
    positions: np.ndarray,
    *,
    mesh: trimesh.Trimesh,
    clearance_mm: float | None = None,
    chunk_sources: int = 32,
    workers: int = 1,
    field_stride: int | None = None,
) -> np.ndarray:
    """The whole (n, n) matrix, chunked, optionally over worker processes.

    A convenience for benchmarks and scripts; the pipeline maps
    ``compute_distance_rows`` itself.

    Parameters
    ----------
    grid : OccupancyGrid
    positions : (n, 3) float, mm
    mesh : trimesh.Trimesh
    clearance_mm : float, optional
    chunk_sources : int
        Sources per chunk.
    workers : int
        Processes (1: in this process).
    field_stride : int, optional

    Returns
    -------
    (n, n) float, mm
    """
    positions = _check_positions(grid, positions)
    n = len(positions)
    chunks = [np.arange(i, min(i + chunk_sources, n)) for i in range(0, n, max(1, int(chunk_sources)))]
    if workers <= 1 or len(chunks) <= 1:
        scene = mesh_scene(mesh)
        rows = [
            compute_distance_rows(grid, positions, c, mesh_scene_or_mesh=scene, clearance_mm=clearance_mm, field_stride=field_stride)
            for c in chunks
        ]
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # spawn, not fork: Open3D and numba keep thread pools that a fork would copy mid-state
        with ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
            initializer=_worker_init, initargs=(grid, positions, mesh, clearance_mm, field_stride),
        ) as pool:
            rows = list(pool.map(_worker_rows, chunks))
    return assemble_distance_matrix(rows, chunks)


_WORKER: dict = {}


def _worker_init(grid, positions, mesh, clearance_mm, field_stride) -> None:
    _WORKER.update(grid=grid, positions=positions, scene=mesh_scene(mesh), clearance_mm=clearance_mm, field_stride=field_stride)


def _worker_rows(source_index: np.ndarray) -> np.ndarray:
    w = _WORKER
    return compute_distance_rows(
        w["grid"], w["positions"], source_index, mesh_scene_or_mesh=w["scene"],
        clearance_mm=w["clearance_mm"], field_stride=w["field_stride"],
    )


# ----------------------------------------------------------------------------- clearance of exported legs


def clearance_tolerance_mm(grid: OccupancyGrid) -> float:
    """How far a leg may come inside ``grid.clearance_mm``: half a grid cell (max spacing / 2), mm."""
    return 0.5 * float(np.max(grid.spacing_mm))


@dataclass(frozen=True)
class LegClearance:
    """How close each exported leg comes to the part (checked against the mesh).

    Attributes
    ----------
    min_distance_mm : (legs,) float
        A lower bound of the leg's distance to the surface over every point of it
        (0 for an empty leg, i.e. an unreachable stop), mm.
    ok : (legs,) bool
        ``min_distance_mm >= required_mm``.
    rerouted : (legs,) bool
        The leg was moved off the part after the path search (pushed out, or re-planned).
    clearance_mm, tolerance_mm : float
        The grid's clearance and the half grid cell the promise allows, mm.
    replanned : (legs,) bool, optional
        The leg was re-planned on a fine local grid (`viewplan.ordering.replan`), a subset
        of ``rerouted``; None when not recorded (read as all False).
    """

    min_distance_mm: np.ndarray
    ok: np.ndarray
    rerouted: np.ndarray
    clearance_mm: float
    tolerance_mm: float
    replanned: np.ndarray | None = None

    @property
    def required_mm(self) -> float:
        """The distance every point of a leg keeps: ``clearance_mm - tolerance_mm``, mm."""
        return max(0.0, self.clearance_mm - self.tolerance_mm)


def _segment_samples(a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
    n = max(1, int(math.ceil(float(np.linalg.norm(b - a)) / step)))
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    return a + t * (b - a)


def _polyline_bounds(scene, points: np.ndarray, step: float):
    """Per segment of a polyline: samples (list of (m_i, 3)), their distances, and the
    lower bound of the distance over each gap between samples (list of (m_i - 1,))."""
    segs = [_segment_samples(points[i], points[i + 1], step) for i in range(len(points) - 1)]
    if not segs:
        return [], [], []
    flat = np.concatenate(segs).astype(np.float32)
    dist = scene.compute_distance(o3d.core.Tensor(np.ascontiguousarray(flat))).numpy().astype(np.float64)
    out_d, out_lb = [], []
    start = 0
    for seg in segs:
        d = dist[start : start + len(seg)]
        start += len(seg)
        gap = float(np.linalg.norm(seg[1] - seg[0])) if len(seg) > 1 else 0.0
        # between samples i and i+1 (gap h apart) the distance is >= (d_i + d_(i+1) - h) / 2
        out_d.append(d)
        out_lb.append(0.5 * (d[:-1] + d[1:] - gap) if len(d) > 1 else d.copy())
    return segs, out_d, out_lb


def leg_clearance_bounds(scene_or_mesh, legs: Sequence[np.ndarray], *, step_mm: float,
                         on_leg: Callable[[int], None] | None = None) -> np.ndarray:
    """A lower bound of each leg's distance to the part's surface, over every point of it.

    Parameters
    ----------
    scene_or_mesh : trimesh.Trimesh or RaycastingScene
    legs : sequence of (w_i, 3) float, mm
    step_mm : float
        Sample spacing along the legs; the bound is within ``step_mm / 2`` of the true minimum.
    on_leg : callable(done), optional
        Called with the number of legs bounded so far, after each (for a progress line).

    Returns
    -------
    (legs,) float, mm
        0 for an empty leg; a single point's own distance for a one-point leg.  A
        positive bound also proves the leg does not cross the surface.
    """
    if not step_mm > 0:
        raise ValueError(f"step_mm must be > 0, got {step_mm}")
    scene = _as_scene(scene_or_mesh)
    out = np.zeros(len(legs))
    for i, leg in enumerate(legs):
        leg = np.asarray(leg, dtype=np.float64).reshape(-1, 3)
        if len(leg) == 1:
            out[i] = float(scene.compute_distance(o3d.core.Tensor(leg.astype(np.float32))).numpy()[0])
        elif len(leg) > 1:
            _, _, lb = _polyline_bounds(scene, leg, step_mm)
            out[i] = float(min(x.min() for x in lb))
        if on_leg is not None:
            on_leg(i + 1)
    return out


def _push_out(scene, points: np.ndarray, target: float) -> np.ndarray | None:
    """Move points along the surface normal (away from their closest surface point) to ``target`` mm."""
    ans = scene.compute_closest_points(o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32)))
    closest = ans["points"].numpy().astype(np.float64)
    away = points - closest
    norm = np.linalg.norm(away, axis=1, keepdims=True)
    if np.any(norm[:, 0] < 1e-9):
        return None  # on the surface: no direction to push in
    return closest + away / norm * target


def _reroute(scene, leg: np.ndarray, required: float, target: float, step: float, rounds: int) -> tuple[np.ndarray, float]:
    """Push the points of a leg that come closer than ``required`` out to ``target``; endpoints stay.

    Each round, every segment with a gap below ``required`` is split at its worst
    interior sample, which moves out to ``target``; an interior vertex below it moves
    out too.  Returns the new polyline and its lower bound.
    """
    v = leg.copy()
    bound = 0.0
    for _ in range(rounds + 1):
        segs, dists, lbs = _polyline_bounds(scene, v, step)
        bound = float(min(x.min() for x in lbs))
        if bound >= required:
            return v, bound
        if _ == rounds:
            break
        new = [v[0]]
        for i, (seg, d, lb) in enumerate(zip(segs, dists, lbs)):
            if lb.min() < required and len(seg) > 2:
                j = 1 + int(np.argmin(d[1:-1]))  # the worst interior sample
                pushed = _push_out(scene, seg[j : j + 1], target)
                if pushed is not None:
                    new.append(pushed[0])
            new.append(v[i + 1])
        w = np.asarray(new)
        # interior vertices closer than required move out as well (leg ends are stops: they stay)
        if len(w) > 2:
            dv = scene.compute_distance(o3d.core.Tensor(w[1:-1].astype(np.float32))).numpy()
            low = np.flatnonzero(dv < target - 1e-6) + 1
            if low.size:
                pushed = _push_out(scene, w[low], target)
                if pushed is not None:
                    w[low] = pushed
        if len(w) == len(v) and np.array_equal(w, v):
            break  # nothing could move
        v = w
    return v, bound


def _projected_replan_grids(searched: int, attempts_done: Sequence[int], current: int, legs_left: int) -> int:
    """Local grids a running re-planning will likely search in all (for its progress line).

    Most legs are found before their last attempt, so the most there can be (``LOCAL_ATTEMPTS``
    a leg) overstates the work: each leg still to come is taken to need as many attempts as
    the finished legs did on average; before any has finished, as many as the current leg will
    have with one more.  Never above the most there can be.

    Parameters
    ----------
    searched : grids searched so far
    attempts_done : the grids each finished leg took
    current : the grids the current leg has taken so far (0 between legs)
    legs_left : legs after the current one (or, between legs, the legs still to start)

    Returns
    -------
    int
        In [searched, the most there can be].
    """
    most = searched + (LOCAL_ATTEMPTS - current if current else 0) + LOCAL_ATTEMPTS * legs_left
    per_leg = float(np.mean(attempts_done)) if len(attempts_done) else float(current + 1)
    this = min(max(round(per_leg) - current, 1), LOCAL_ATTEMPTS - current) if current else 0
    return int(min(most, searched + this + round(per_leg * legs_left)))


def _replan_legs(scene, legs: list[np.ndarray], stuck: list[int], below: dict, replanned: np.ndarray,
                 on_replan: Callable[[int, int], None] | None, **replan) -> None:
    """`replan_leg` for each leg of ``stuck``: a found leg replaces its entry of ``below`` and is
    marked in ``replanned``; ``on_replan(grids searched, grids in all as projected then)`` as it goes
    (`_projected_replan_grids`; at most ``LOCAL_ATTEMPTS`` a leg before the first grid)."""
    searched, used = 0, []

    def tell(current: int, legs_left: int) -> None:
        if on_replan is not None:
            on_replan(searched, _projected_replan_grids(searched, used, current, legs_left))

    if on_replan is not None:
        on_replan(0, LOCAL_ATTEMPTS * len(stuck))
    for k, i in enumerate(stuck):
        def grid_searched(attempt: int) -> None:
            nonlocal searched
            searched += 1
            tell(attempt + 1, len(stuck) - k - 1)

        local = replan_leg(scene, legs[i], on_grid=grid_searched, **replan)
        used.append(searched - sum(used))
        if local is not None:
            below[i] = (local.leg, local.bound_mm)
            replanned[i] = True
        tell(0, len(stuck) - k - 1)


def enforce_leg_clearance(
    grid: OccupancyGrid,
    legs: Sequence[np.ndarray],
    *,
    mesh_scene_or_mesh,
    clearance_mm: float | None = None,
    rounds: int = REROUTE_ROUNDS,
    on_leg: Callable[[int], None] | None = None,
    on_replan: Callable[[int, int], None] | None = None,
) -> tuple[list[np.ndarray], LegClearance]:
    """Check every leg against the mesh; re-route those that come closer than promised.

    The promise: every point of every leg is at least ``clearance - max spacing / 2``
    from the part's surface.  Legs are sampled at ``CLEARANCE_STEP_FRACTION`` of the
    smallest spacing and bounded between samples.  A leg below the promise first has its
    offending points pushed out along the surface normal to ``clearance + margin`` (its
    segments split there), round after round; a leg still below (a thin wall or edge the
    grid cannot see, which pushing moves the leg across rather than around) is re-planned
    in free space on a fine local grid of the mesh's exact distance
    (`viewplan.ordering.replan.replan_leg`) and re-checked against the mesh.  Only a leg
    that neither can fix (a stop itself too close, a passage narrower than the promise, an
    unreachable stop) is kept as the path search gave it and flagged in ``ok``.

    Parameters
    ----------
    grid : OccupancyGrid
        The grid the legs were planned on (its clearance and spacing set the promise).
    legs : sequence of (w_i, 3) float, mm
        As `tour_legs` gives them.
    mesh_scene_or_mesh : trimesh.Trimesh or RaycastingScene
    clearance_mm : float, optional
        Checked against ``grid.clearance_mm`` (the clearance is the grid's).
    rounds : int
        Push-out rounds per leg.
    on_leg : callable(done), optional
        Called with the leg checks done so far (two per leg: its bound, then its push-out if it
        needs one), after each (for a progress line; nothing here depends on it).
    on_replan : callable(done, total), optional
        Called with the local grids searched so far and, as projected then, in all (at most
        `viewplan.ordering.replan.LOCAL_ATTEMPTS` a leg once the legs to re-plan are known, then
        as many a leg as the finished legs took: `_projected_replan_grids`), after each grid
        (for a progress line).

    Returns
    -------
    legs : list of (w_i', 3) float
        The same legs where they keep the promise, re-routed ones where they did not.
    clearance : LegClearance
    """
    _check_clearance(grid, clearance_mm)
    clearance = float(grid.clearance_mm if grid.clearance_mm is not None else (clearance_mm or 0.0))
    tol = clearance_tolerance_mm(grid)
    h_min = float(np.min(grid.spacing_mm))
    step = CLEARANCE_STEP_FRACTION * h_min
    required = max(0.0, clearance - tol)
    target = clearance + REROUTE_MARGIN_FRACTION * h_min
    scene = _as_scene(mesh_scene_or_mesh)
    n = len(legs)
    tell = on_leg if on_leg is not None else (lambda done: None)
    bounds = leg_clearance_bounds(scene, legs, step_mm=step, on_leg=tell)
    rerouted = np.zeros(n, dtype=bool)
    replanned = np.zeros(n, dtype=bool)
    out: list[np.ndarray] = [np.asarray(leg, dtype=np.float64).reshape(-1, 3) for leg in legs]
    below: dict[int, tuple[np.ndarray, float]] = {}  # leg -> (pushed-out leg, its bound)
    for i, leg in enumerate(out):
        if len(leg) >= 2 and bounds[i] < required:
            below[i] = _reroute(scene, leg, required, target, step, int(rounds))
        tell(n + i + 1)
    # pushing out did not do it: plan the stretch again, finely (each leg on its own, so in a pass of their own)
    stuck = [i for i, (_new, bound) in below.items() if bound < required]
    _replan_legs(scene, out, stuck, below, replanned, on_replan, required_mm=required, clearance_mm=clearance,
                 spacing_mm=LOCAL_SPACING_FRACTION * float(np.max(grid.spacing_mm)), check_step_mm=step,
                 window_mm=clearance + float(np.max(grid.spacing_mm)))
    for i, (new, bound) in below.items():
        if bound > bounds[i] and not np.array_equal(new, out[i]):
            rerouted[i] = True
            bounds[i] = bound
            out[i] = new
    ok = bounds >= required
    ok &= np.array([len(np.asarray(x).reshape(-1, 3)) >= 2 for x in out], dtype=bool) if out else ok
    return out, LegClearance(min_distance_mm=bounds, ok=ok, rerouted=rerouted, clearance_mm=clearance,
                             tolerance_mm=tol, replanned=replanned & rerouted)
