"""Re-planning of a leg that comes closer to the part than promised, on a fine local grid.

The tour's occupancy grid (a few mm per cell on a large part) cannot see a wall, a rib or an
edge thinner than a cell, and a leg drawn through it may graze or cross the part.  A leg that
`viewplan.ordering.distances.enforce_leg_clearance` finds below the promise is re-planned here
in free space at the resolution it needs:

1. the stretch of the leg that comes too close (its samples' distance bound below
   ``required_mm``) is widened along the leg by a window, and its ends ``p0``, ``p1`` cut out;
2. a local grid around that stretch (plus a margin) at a fraction of the tour grid's spacing
   gets the mesh's exact distance at every point (Open3D ``compute_distance``); a point is free
   when it keeps a threshold ``T`` that covers the grid's own error (half a cell diagonal, half
   a sight-line step) and the final check's, so every point of a path through free points
   keeps the promise;
3. dijkstra3d's Euclidean distance field from ``p0``'s entry gives the path to ``p1``'s entry
   (26-connected), shortened by line of sight on the local grid (the string pulling the tour
   grid uses), and spliced into the leg;
4. the whole leg is re-checked against the mesh (samples and the 1-Lipschitz bound between
   them); only a leg that keeps the promise is returned.

``T`` is first the full clearance plus that error, then (a gap narrower than it) the promise
plus it; a window whose grid cannot join ``p0`` and ``p1`` is doubled, as is its margin, up
to ``LOCAL_ATTEMPTS`` times (the last spans the whole leg).  The grid's spacing grows where a
box would exceed ``LOCAL_POINTS_MAX`` points.  No randomness and no clock: the same leg gives
the same bytes.

Glossary: w waypoints of one leg, v local grid points, m samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

import dijkstra3d
from viewplan._open3d import o3d
from viewplan.geometry.grid import OccupancyGrid
from viewplan.ordering._gridpath import PULL_BISECTIONS, PULL_SWEEPS, REFINE_ROUNDS, SPLIT_TURN_DEG, _descend, _pull

__all__ = ["LOCAL_SPACING_FRACTION", "LOCAL_POINTS_MAX", "LOCAL_ATTEMPTS", "LocalReplan", "replan_leg"]

#: local grid spacing as a fraction of the tour grid's largest (its error, ~1.2 spacings, stays inside the half-cell tolerance)
LOCAL_SPACING_FRACTION = 0.25
#: a local grid holds at most this many points (its spacing grows past it)
LOCAL_POINTS_MAX = 2_000_000
#: windows tried per leg, each twice as wide (and with twice the margin) as the last
LOCAL_ATTEMPTS = 5
#: line-of-sight sampling step on the local grid, as a fraction of its spacing
LOCAL_LOS_FRACTION = 0.5
#: slack above the threshold's error terms, as a fraction of the local spacing
LOCAL_SLACK_FRACTION = 0.05
#: the exact distance is first taken every this many local points per axis; a point whose
#: coarse neighbour's distance, less the gap to it, already clears the threshold is not queried
LOCAL_COARSE_FACTOR = 4


@dataclass(frozen=True)
class LocalReplan:
    """A leg re-planned on a local grid.

    Attributes
    ----------
    leg : (w, 3) float, mm
        The new polyline, same ends as the old one.
    bound_mm : float
        Lower bound of its distance to the part (checked against the mesh), mm.
    spacing_mm : float
        The local grid's spacing that found it, mm.
    attempt : int
        Which window found it (0: the narrowest).
    """

    leg: np.ndarray
    bound_mm: float
    spacing_mm: float
    attempt: int


def _samples(leg: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """(m, 3) samples of a polyline at most ``step`` apart (vertices included) and their arc length (m,)."""
    pts, arc = [leg[:1]], [np.zeros(1)]
    s = 0.0
    for a, b in zip(leg[:-1], leg[1:]):
        length = float(np.linalg.norm(b - a))
        n = max(1, int(math.ceil(length / step)))
        t = np.arange(1, n + 1) / n
        pts.append(a + t[:, None] * (b - a))
        arc.append(s + t * length)
        s += length
    return np.concatenate(pts), np.concatenate(arc)


def _distance(scene, xyz: np.ndarray) -> np.ndarray:
    return scene.compute_distance(o3d.core.Tensor(np.ascontiguousarray(xyz, dtype=np.float32))).numpy().astype(np.float64)


def _leg_bound(scene, leg: np.ndarray, step: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Lower bound of a polyline's distance to the part, with the arc-length range of each gap.

    Returns the bound (mm), the (m - 1,) bounds of the gaps between consecutive samples and
    the (m,) arc length of the samples; between samples h apart the distance is at least
    ``(d_i + d_(i+1) - h) / 2`` (1-Lipschitz).
    """
    pts, arc = _samples(leg, step)
    d = _distance(scene, pts)
    if len(d) == 1:
        return float(d[0]), d, arc
    gap = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    lb = 0.5 * (d[:-1] + d[1:] - gap)
    return float(lb.min()), lb, arc


def _point_at(leg: np.ndarray, cum: np.ndarray, s: float) -> np.ndarray:
    """The point at arc length ``s`` along a polyline with vertex arc lengths ``cum``."""
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(leg) - 2))
    seg = cum[i + 1] - cum[i]
    t = 0.0 if seg <= 0 else float(np.clip((s - cum[i]) / seg, 0.0, 1.0))
    return leg[i] + t * (leg[i + 1] - leg[i])


def _cut(leg: np.ndarray, s_lo: float, s_hi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a polyline at arc lengths s_lo < s_hi: (head up to p0), (p0 ... p1), (p1 onwards)."""
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(leg, axis=0), axis=1))])
    p0, p1 = _point_at(leg, cum, s_lo), _point_at(leg, cum, s_hi)
    inner = (cum > s_lo) & (cum < s_hi)
    head = np.vstack([leg[cum < s_lo], p0[None]])
    tail = np.vstack([p1[None], leg[cum > s_hi]])
    middle = np.vstack([p0[None], leg[inner], p1[None]])
    return head, middle, tail


def _local_grid(middle: np.ndarray, margin: float, h_fine: float) -> tuple[np.ndarray, float, tuple[int, int, int]]:
    """Origin (3,), spacing and shape of a cubic-cell grid around a polyline plus a margin."""
    lo = middle.min(axis=0) - margin
    hi = middle.max(axis=0) + margin
    extent = hi - lo
    h = max(h_fine, float(np.prod(extent) / LOCAL_POINTS_MAX) ** (1.0 / 3.0))
    shape = tuple(int(x) for x in np.ceil(extent / h).astype(np.int64) + 1)
    while int(np.prod(shape)) > LOCAL_POINTS_MAX:  # rounding up may overshoot
        h *= 1.0 + LOCAL_SLACK_FRACTION
        shape = tuple(int(x) for x in np.ceil(extent / h).astype(np.int64) + 1)
    return lo, h, shape  # type: ignore[return-value]


def _box_distance(scene, origin: np.ndarray, h: float, shape: tuple[int, int, int], threshold: float) -> np.ndarray:
    """Distance to the part at every local grid point, exact wherever it is below ``threshold``.

    The distance is taken on every ``LOCAL_COARSE_FACTOR``-th point first; a point within
    ``r`` (half a coarse cell diagonal) of a coarse point whose distance d_c has
    ``d_c - r >= threshold`` gets that lower bound instead of a query (1-Lipschitz), so
    ``result >= threshold`` exactly where the exact distance is.

    Returns
    -------
    (nx, ny, nz) float, mm
    """
    f = LOCAL_COARSE_FACTOR
    cshape = tuple(int(math.ceil((n - 1) / f)) + 1 for n in shape)
    coarse = _distance(scene, origin + np.indices(cshape).reshape(3, -1).T * (f * h)).reshape(cshape)
    r = 0.5 * math.sqrt(3.0) * f * h
    near = [np.rint(np.arange(n) / f).astype(np.int64) for n in shape]  # nearest coarse index per axis
    lower = coarse[np.ix_(*near)] - r  # (nx, ny, nz) lower bound of the distance
    out = lower.copy()
    query = np.argwhere(lower < threshold)  # (q, 3) the points the bound does not decide
    if len(query):
        out[tuple(query.T)] = _distance(scene, origin + query * h)
    return out


def _grid_path(free: np.ndarray, origin: np.ndarray, h: float, p0: np.ndarray, p1: np.ndarray) -> np.ndarray | None:
    """Shortest 26-connected path p0 -> p1 through free local grid points, string-pulled; None if none."""
    if not free.any():
        return None
    spacing = np.full(3, h)
    occ = np.ascontiguousarray(~free)
    grid = OccupancyGrid(occ, origin, spacing)
    entries, index = grid.nearest_free(np.stack([p0, p1]), return_index=True)
    field = dijkstra3d.euclidean_distance_field(free, tuple(int(x) for x in index[0]), anisotropy=(h, h, h))
    if not np.isfinite(field[tuple(index[1])]):
        return None
    nodes = _descend(np.ascontiguousarray(field, dtype=np.float32), spacing, np.ascontiguousarray(index[1], dtype=np.int64))
    if len(nodes) == 0:
        return None
    chain = np.vstack([p0[None], entries[:1], origin + nodes[::-1] * h, entries[1:], p1[None]])
    keep = np.ones(len(chain), dtype=bool)
    keep[1:] = np.any(np.diff(chain, axis=0) != 0, axis=1)  # drop repeated points (an end on its entry)
    chain = np.ascontiguousarray(chain[keep])
    if len(chain) < 2:
        return np.vstack([p0, p1])
    # room 1 at every free point: the plain sight-line walk (`free_room` would cost more than it saves here)
    return _pull(chain, np.ascontiguousarray(free, dtype=np.uint8), origin, spacing, LOCAL_LOS_FRACTION * h, PULL_SWEEPS, PULL_BISECTIONS, REFINE_ROUNDS,
                 math.cos(math.radians(SPLIT_TURN_DEG)))


def _thresholds(clearance_mm: float, required_mm: float, h: float, check_step_mm: float) -> list[float]:
    """Free-point thresholds, strictest first: the clearance, then the promise, each plus the error
    of a path through free points (half a cell diagonal, half a sight-line step) and of the check."""
    err = h * (0.5 * math.sqrt(3.0) + 0.5 * LOCAL_LOS_FRACTION + LOCAL_SLACK_FRACTION) + 0.5 * check_step_mm
    return sorted({clearance_mm + err, required_mm + err}, reverse=True)


def replan_leg(
    scene,
    leg: np.ndarray,
    *,
    required_mm: float,
    clearance_mm: float,
    spacing_mm: float,
    check_step_mm: float,
    window_mm: float,
    on_grid: Callable[[int], None] | None = None,
) -> LocalReplan | None:
    """Re-plan the stretch of a leg that comes closer than ``required_mm`` to the part.

    Parameters
    ----------
    scene : open3d.t.geometry.RaycastingScene
        The part.
    leg : (w, 3) float, mm
        w >= 2; its ends (the stops) stay.
    required_mm : float
        The distance every point of the new leg must keep (the promise), mm.
    clearance_mm : float
        The clearance aimed at where the space allows it, mm.
    spacing_mm : float
        Spacing of the local grid (grown where a box would hold too many points), mm.
    check_step_mm : float
        Sample spacing of the re-check against the mesh, mm.
    window_mm : float
        The first window: how far along the leg beyond the offending stretch the
        re-planned piece reaches, and the local box's margin around it (doubled per
        attempt), mm.
    on_grid : callable(attempt), optional
        Called after each attempt's local grid is searched, with the attempt (from 0; for a
        progress line, nothing here depends on it).

    Returns
    -------
    LocalReplan or None
        None when no window, grid and threshold gives a leg that keeps ``required_mm``
        (a stop itself too close, a passage narrower than the promise).
    """
    leg = np.asarray(leg, dtype=np.float64).reshape(-1, 3)
    if len(leg) < 2:
        return None
    ends = _distance(scene, leg[[0, -1]])
    if ends.min() < required_mm:
        return None  # a stop itself breaks the promise: no path can keep it
    bound, lb, arc = _leg_bound(scene, leg, check_step_mm)
    bad = np.flatnonzero(lb < required_mm)
    if bad.size == 0:
        return LocalReplan(leg=leg.copy(), bound_mm=bound, spacing_mm=float(spacing_mm), attempt=0)
    s0, s1, total = float(arc[bad[0]]), float(arc[bad[-1] + 1]), float(arc[-1])
    for attempt in range(LOCAL_ATTEMPTS):
        reach = window_mm * 2.0**attempt
        whole = attempt == LOCAL_ATTEMPTS - 1
        s_lo, s_hi = (0.0, total) if whole else (max(0.0, s0 - reach), min(total, s1 + reach))
        head, middle, tail = _cut(leg, s_lo, s_hi)
        origin, h, shape = _local_grid(middle, reach, spacing_mm)
        thresholds = _thresholds(clearance_mm, required_mm, h, check_step_mm)
        dist = _box_distance(scene, origin, h, shape, thresholds[0])
        found = None
        for threshold in thresholds:
            path = _grid_path(np.ascontiguousarray(dist >= threshold), origin, h, middle[0], middle[-1])
            if path is None:
                continue
            new = np.vstack([head[:-1], path, tail[1:]])
            new_bound = _leg_bound(scene, new, check_step_mm)[0]
            if new_bound >= required_mm:
                found = LocalReplan(leg=new, bound_mm=new_bound, spacing_mm=h, attempt=attempt)
                break
        if on_grid is not None:
            on_grid(attempt)
        if found is not None:
            return found
    return None
