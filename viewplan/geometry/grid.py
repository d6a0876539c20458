"""Occupancy grid around a closed part: which grid points a camera may pass through.

The grid is the study's (3.2.3.1): the part's axis-aligned box, dilated on every side by
a margin (the scanning distance), sampled at N points per axis.  A point is *occupied*
when it lies inside the part or closer than ``clearance_mm`` to its surface, so paths
through free points keep the camera off the part.  ``clearance_mm = 0`` reproduces the
study (inside only).

Inside/outside is decided robustly and fast, without one ray's parity for 8 M points:

1. the surface is sampled on a regular barycentric lattice finer than half a grid step,
   and the grid points nearest those samples are marked;
2. an exact Euclidean distance transform of that mark gives a *band* of grid points that
   certainly contains every point within ``max(clearance, step)`` of the surface;
3. band points get Open3D's distance, and those not within the clearance its
   inside/outside test (a majority over several rays);
4. every other point belongs to a 6-connected component of the band's complement, which
   the surface cannot cross, so one majority-vote occupancy query of a few members
   decides the whole component (components reaching past the part's box are outside).

Glossary: v grid points (voxels), m query points.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numba
import numpy as np
import scipy.ndimage as ndi
import trimesh

from viewplan._open3d import o3d

__all__ = ["OccupancyGrid", "build_occupancy_grid", "mesh_scene"]

#: rays per inside/outside decision (odd; majority vote against edge double hits)
INSIDE_RAYS = 5
#: surface lattice step as a fraction of the smallest grid spacing
SURFACE_STEP_FRACTION = 0.5
#: lattice points marked per call of the marking kernel (the progress moves between calls)
LATTICE_BATCH_POINTS = 20_000_000
#: members of a non-band component whose occupancy is queried (majority vote)
COMPONENT_PROBES = 7


def mesh_scene(mesh: trimesh.Trimesh) -> "o3d.t.geometry.RaycastingScene":
    """An Open3D ray-casting scene holding the mesh as geometry 0 (face order kept).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        (f,) faces, vertices in mm.

    Returns
    -------
    open3d.t.geometry.RaycastingScene
        ``primitive_ids`` of its hits are indices into ``mesh.faces``.
    """
    from viewplan.geometry.raycast import PartScene

    return PartScene(mesh).scene


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """A regular grid of points, each occupied (inside or too close to the part) or free.

    Grid point ``(i, j, k)`` sits at ``origin_mm + (i, j, k) * spacing_mm``.

    Attributes
    ----------
    occupied : (nx, ny, nz) bool
        True inside the part or closer than ``clearance_mm`` to its surface.
    origin_mm : (3,) float
        Position of grid point (0, 0, 0), mm.
    spacing_mm : (3,) float
        Distance between neighbouring points along x, y, z, mm.
    clearance_mm : float or None
        The clearance the grid was built with, mm (0 = inside only; None = unknown).
    """

    occupied: np.ndarray
    origin_mm: np.ndarray
    spacing_mm: np.ndarray
    clearance_mm: float | None = None

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupied)
        if occ.ndim != 3 or occ.dtype != bool:
            raise ValueError(f"occupied must be a 3-D bool array, got {occ.dtype} {occ.shape}")
        origin = np.asarray(self.origin_mm, dtype=np.float64).reshape(-1)
        spacing = np.asarray(self.spacing_mm, dtype=np.float64).reshape(-1)
        if origin.shape != (3,) or not np.all(np.isfinite(origin)):
            raise ValueError("origin_mm must be (3,) finite")
        if spacing.shape != (3,) or not np.all(spacing > 0):
            raise ValueError("spacing_mm must be (3,) positive")
        object.__setattr__(self, "occupied", occ)
        object.__setattr__(self, "origin_mm", origin)
        object.__setattr__(self, "spacing_mm", spacing)
        if self.clearance_mm is not None:
            object.__setattr__(self, "clearance_mm", float(self.clearance_mm))

    @property
    def shape(self) -> tuple[int, int, int]:
        """(nx, ny, nz) points per axis."""
        return tuple(int(s) for s in self.occupied.shape)  # type: ignore[return-value]

    @property
    def free(self) -> np.ndarray:
        """(nx, ny, nz) bool: the complement of ``occupied``."""
        return ~self.occupied

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Coordinates (mm) of the grid planes along x, y and z: three (n_axis,) arrays."""
        return tuple(self.origin_mm[a] + self.spacing_mm[a] * np.arange(self.shape[a]) for a in range(3))  # type: ignore[return-value]

    def points(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Coordinates of grid points, C order (x slowest).

        Parameters
        ----------
        mask : (nx, ny, nz) bool, optional
            Only the points where it is True (e.g. ``grid.occupied``); default all.

        Returns
        -------
        (v, 3) float, mm
        """
        if mask is None:
            index = np.indices(self.shape).reshape(3, -1).T
        else:
            mask = np.asarray(mask, dtype=bool)
            if mask.shape != self.shape:
                raise ValueError(f"mask must have the grid's shape {self.shape}, got {mask.shape}")
            index = np.argwhere(mask)
        return self.xyz_of(index)

    def xyz_of(self, index: np.ndarray) -> np.ndarray:
        """Grid indices -> coordinates.

        Parameters
        ----------
        index : (m, 3) int

        Returns
        -------
        (m, 3) float, mm
        """
        index = np.asarray(index)
        return self.origin_mm + index * self.spacing_mm

    def index_of(self, xyz: np.ndarray) -> np.ndarray:
        """Nearest grid point of each position (clipped to the grid).

        Parameters
        ----------
        xyz : (m, 3) or (3,) float, mm

        Returns
        -------
        (m, 3) or (3,) int64
        """
        xyz = np.asarray(xyz, dtype=np.float64)
        if xyz.shape[-1:] != (3,):
            raise ValueError(f"xyz must be (m,3) or (3,), got {xyz.shape}")
        index = np.rint((xyz - self.origin_mm) / self.spacing_mm).astype(np.int64)
        return np.clip(index, 0, np.asarray(self.shape) - 1)

    def is_free(self, xyz: np.ndarray) -> np.ndarray:
        """Whether each position's nearest grid point is free (False outside the grid box).

        Parameters
        ----------
        xyz : (m, 3) float, mm

        Returns
        -------
        (m,) bool
        """
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        rel = (xyz - self.origin_mm) / self.spacing_mm
        inside_box = np.all((rel > -0.5) & (rel < np.asarray(self.shape) - 0.5), axis=1)
        i, j, k = self.index_of(xyz).T
        return inside_box & ~self.occupied[i, j, k]

    def nearest_free(self, xyz: np.ndarray, *, return_index: bool = False):
        """The free grid point nearest (Euclidean, mm) to each position.

        Parameters
        ----------
        xyz : (m, 3) or (3,) float, mm
        return_index : bool
            Also return the grid indices.

        Returns
        -------
        points : (m, 3) or (3,) float, mm
        index : (m, 3) or (3,) int64, only with ``return_index``

        Raises
        ------
        ValueError
            When the grid has no free point.
        """
        xyz = np.asarray(xyz, dtype=np.float64)
        single = xyz.ndim == 1
        pts = xyz.reshape(-1, 3)
        if not (~self.occupied).any():
            raise ValueError("the occupancy grid has no free point")
        shape = np.asarray(self.shape)
        h_min = float(self.spacing_mm.min())
        out = np.empty((len(pts), 3), dtype=np.int64)
        for n, p in enumerate(pts):
            centre = self.index_of(p)
            if not self.occupied[tuple(centre)]:
                # the nearest grid point is free: it is the nearest free point
                out[n] = centre
                continue
            r = 1
            while True:
                lo = np.maximum(centre - r, 0)
                hi = np.minimum(centre + r + 1, shape)
                block = ~self.occupied[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
                if block.any():
                    cand = np.argwhere(block) + lo  # (c, 3) free candidates
                    d = np.linalg.norm(self.xyz_of(cand) - p, axis=1)
                    best = int(np.argmin(d))
                    # points outside the block are at least (r + 1/2) spacings away
                    covers_all = bool(np.all(lo == 0) and np.all(hi == shape))
                    if d[best] <= (r + 0.5) * h_min or covers_all:
                        out[n] = cand[best]
                        break
                r *= 2
        points = self.xyz_of(out)
        if single:
            out, points = out[0], points[0]
        return (points, out) if return_index else points


def _lattice_points(mesh: trimesh.Trimesh, step_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Per face, the divisions k of its lattice and its lattice points (k + 1)(k + 2) / 2: (f,) int64 each."""
    tri = np.asarray(mesh.triangles, dtype=np.float64)  # (f, 3, 3)
    edges = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)  # (f, 3)
    k_face = np.maximum(np.ceil(edges.max(axis=1) / step_mm), 1).astype(np.int64)
    return k_face, (k_face + 1) * (k_face + 2) // 2


@numba.njit(nogil=True, cache=True)
def _mark_lattice(tri, k_face, first, last, lo, spacing, marked):  # pragma: no cover - compiled
    """Mark in ``marked`` (nx, ny, nz) the grid point nearest each lattice point of faces ``first`` to
    ``last - 1`` (rounded half to even, clipped to the grid), as `_surface_marks` defines them:
    numpy's expression ``((t0 + u (t1 - t0) + w (t2 - t0)) - lo) / spacing`` per coordinate, in its order."""
    nx, ny, nz = marked.shape
    for f in range(first, last):
        k = k_face[f]
        x0, y0, z0 = tri[f, 0, 0], tri[f, 0, 1], tri[f, 0, 2]
        ax, ay, az = tri[f, 1, 0] - x0, tri[f, 1, 1] - y0, tri[f, 1, 2] - z0
        bx, by, bz = tri[f, 2, 0] - x0, tri[f, 2, 1] - y0, tri[f, 2, 2] - z0
        for i in range(k + 1):
            u = i / k
            px, py, pz = x0 + u * ax, y0 + u * ay, z0 + u * az
            for j in range(k + 1 - i):
                w = j / k
                ix = int(np.rint(((px + w * bx) - lo[0]) / spacing[0]))
                iy = int(np.rint(((py + w * by) - lo[1]) / spacing[1]))
                iz = int(np.rint(((pz + w * bz) - lo[2]) / spacing[2]))
                marked[min(max(ix, 0), nx - 1), min(max(iy, 0), ny - 1), min(max(iz, 0), nz - 1)] = True


def _surface_marks(mesh: trimesh.Trimesh, step_mm: float, lo: np.ndarray, spacing: np.ndarray, shape: np.ndarray,
                   on_points: Callable[[int], None] | None = None) -> np.ndarray:
    """Grid points nearest a lattice on every face such that any surface point is within
    ``step_mm`` of a lattice point.

    Each triangle gets the barycentric lattice with k = ceil(longest edge / step)
    divisions per edge (its sub-triangles have edges <= step): the points
    ``t0 + (i / k) (t1 - t0) + (j / k) (t2 - t0)``, i + j <= k, each marking its nearest grid
    point (rounded half to even, clipped to the grid) in a compiled kernel, faces in batches of
    about `LATTICE_BATCH_POINTS` points.

    ``on_points(n)`` is told the lattice points made so far after each batch (for a progress
    line; nothing here depends on it).

    Returns
    -------
    (s, 3) int64
        Unique grid indices, in the order of their flat index.
    """
    tri = np.ascontiguousarray(mesh.triangles, dtype=np.float64)  # (f, 3, 3)
    k_face, per_face = _lattice_points(mesh, step_mm)
    dims = tuple(int(x) for x in shape)
    marked = np.zeros(dims, dtype=bool)
    lo = np.ascontiguousarray(lo, dtype=np.float64)
    spacing = np.ascontiguousarray(spacing, dtype=np.float64)
    made = np.cumsum(per_face)  # lattice points in faces 0..f
    first = 0
    while first < len(k_face):
        last = max(first + 1, int(np.searchsorted(made, made[first] - per_face[first] + LATTICE_BATCH_POINTS, side="right")))
        _mark_lattice(tri, k_face, first, last, lo, spacing, marked)
        if on_points is not None:
            on_points(int(made[last - 1]))
        first = last
    flat = np.flatnonzero(marked)
    return np.stack(np.unravel_index(flat, dims), axis=1).astype(np.int64)


def _surface_band(
    near: np.ndarray, spacing: np.ndarray, shape: np.ndarray, *, reach: float, step: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The grid points that may lie within ``reach`` (mm) of the surface, on a crop of the grid.

    ``near`` (s, 3) are the marked grid points (`_surface_marks`, lattice step ``step`` mm).
    Returns the crop's first index c_lo (3,) and end index c_hi (3,), and the band,
    a bool array of the crop's shape.
    """
    # every point within `reach` of the surface is within `band_mm` of a marked point:
    # |g - mark| <= d(g) + step + half a cell diagonal
    band_mm = reach + step + 0.5 * float(np.linalg.norm(spacing)) + 1e-9
    pad = np.ceil(band_mm / spacing).astype(np.int64) + 1
    c_lo = np.maximum(near.min(axis=0) - pad, 0)
    c_hi = np.minimum(near.max(axis=0) + pad + 1, shape)
    crop_shape = tuple(int(s) for s in (c_hi - c_lo))
    mark = np.ones(crop_shape, dtype=bool)  # False where marked (EDT measures to zeros)
    rel = near - c_lo
    mark[rel[:, 0], rel[:, 1], rel[:, 2]] = False
    dist_to_mark = ndi.distance_transform_edt(mark, sampling=spacing)
    band = dist_to_mark <= band_mm
    return c_lo, c_hi, band


def _band_occupied(scene: "o3d.t.geometry.RaycastingScene", band_xyz: np.ndarray, clearance_mm: float) -> np.ndarray:
    """(m,) bool: band points closer than the clearance to the surface, or inside the part.

    ``band_xyz`` (m, 3) float32, mm.  The inside/outside vote (``INSIDE_RAYS`` rays) runs
    only for the points the distance leaves undecided.
    """
    if clearance_mm > 0:
        band_occupied = scene.compute_distance(o3d.core.Tensor(band_xyz)).numpy() < clearance_mm
    else:
        band_occupied = np.zeros(len(band_xyz), dtype=bool)
    undecided = np.flatnonzero(~band_occupied)
    if undecided.size:
        inside = scene.compute_occupancy(o3d.core.Tensor(band_xyz[undecided]), nsamples=INSIDE_RAYS).numpy() > 0.5
        band_occupied[undecided] = inside
    return band_occupied


def _components_inside(
    scene: "o3d.t.geometry.RaycastingScene",
    labels: np.ndarray,
    n_comp: int,
    lo: np.ndarray,
    spacing: np.ndarray,
    c_lo: np.ndarray,
    c_hi: np.ndarray,
    shape: np.ndarray,
) -> np.ndarray:
    """(n_comp + 1,) bool: which 6-connected components of the band's complement are inside the part.

    ``labels`` is the crop's component labelling (0 = band).  A component touching a
    side of the crop that is not the grid's edge reaches beyond the part's box and is
    outside; every other one is decided by a majority vote of ``COMPONENT_PROBES`` members.
    """
    crop_shape = labels.shape
    border = np.zeros(crop_shape, dtype=bool)
    for a in range(3):
        sl = [slice(None)] * 3
        if c_lo[a] > 0:
            sl[a] = 0
            border[tuple(sl)] = True
        if c_hi[a] < shape[a]:
            sl[a] = -1
            border[tuple(sl)] = True
    outer = np.zeros(n_comp + 1, dtype=bool)
    outer[labels[border]] = True
    flat = labels.ravel()
    order = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[order], np.arange(1, n_comp + 1))
    ends = np.searchsorted(flat[order], np.arange(1, n_comp + 1), side="right")
    comp_inside = np.zeros(n_comp + 1, dtype=bool)
    probe_index, probe_comp = [], []
    for comp in range(1, n_comp + 1):
        if outer[comp]:
            continue  # reaches the region beyond the part's box: outside
        members = order[starts[comp - 1] : ends[comp - 1]]
        pick = members[np.linspace(0, len(members) - 1, min(COMPONENT_PROBES, len(members))).astype(np.int64)]
        probe_index.append(pick)
        probe_comp.append(np.full(len(pick), comp))
    if probe_index:
        pick = np.concatenate(probe_index)
        comp_of = np.concatenate(probe_comp)
        xyz = (lo + (np.stack(np.unravel_index(pick, crop_shape), axis=1) + c_lo) * spacing).astype(np.float32)
        inside = scene.compute_occupancy(o3d.core.Tensor(xyz), nsamples=INSIDE_RAYS).numpy() > 0.5
        votes = np.bincount(comp_of, weights=inside, minlength=n_comp + 1)
        totals = np.bincount(comp_of, minlength=n_comp + 1)
        comp_inside = votes * 2 > np.maximum(totals, 1)
    comp_inside[0] = False
    return comp_inside


#: seconds per unit of each step of `build_occupancy_grid` (surface lattice points made, cells of the
#: band's crop, band points decided, cells of the crop labelled), measured on the bunny and CTC-01 at
#: 200^3 (the lattice, compiled: CTC-01's 143 M points in 1.3 s of its grid's 4.3 s alone, where
#: 250e-9 gave it 0.69 of the estimate and 50e-9 gives about 0.3; the bunny's share is small either
#: way): the part's own sizes times these are its estimated work, only for its progress, never for a result
_STEP_COST_S = {"lattice": 50e-9, "band": 300e-9, "occupied": 5e-6, "components": 100e-9}
#: band points per marked grid point (about 9 on the bunny, 7 on CTC-01): the band's size before it is made
_BAND_PER_MARK = 8.0


class _GridWork:
    """The estimated work of one grid (s, by `_STEP_COST_S`), refined as each step tells its sizes."""

    def __init__(self, report: Callable[[float], None], lattice: int, crop_cells: float, marks: float) -> None:
        self.report, self.lattice, self.crop_cells = report, lattice, crop_cells
        self.band_points = _BAND_PER_MARK * marks
        self.done_s, self.shown = 0.0, 0.0

    def total_s(self) -> float:
        c = _STEP_COST_S
        return (c["lattice"] * self.lattice + (c["band"] + c["components"]) * self.crop_cells
                + c["occupied"] * self.band_points)

    def tell(self, done_s: float) -> None:
        self.done_s = done_s
        self.shown = max(self.shown, min(1.0, done_s / max(self.total_s(), 1e-12)))  # a share never goes back
        self.report(self.shown)


def build_occupancy_grid(
    mesh: trimesh.Trimesh,
    *,
    points_per_axis: int = 200,
    margin_mm: float,
    clearance_mm: float = 0.0,
    scene: "o3d.t.geometry.RaycastingScene | None" = None,
    on_progress: Callable[[float], None] | None = None,
) -> OccupancyGrid:
    """Occupancy grid of a closed mesh (study 3.2.3.1, plus a clearance band).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed part, mm.
    points_per_axis : int
        N grid points along each axis (the box corners included); spacing differs per axis.
    margin_mm : float
        Dilation of the part's box on every side (the scanning distance), mm, >= 0.
    clearance_mm : float
        Free points closer than this to the surface are marked occupied, mm, >= 0.
    scene : RaycastingScene, optional
        A scene of the same mesh (``mesh_scene(mesh)``), to avoid rebuilding it.
    on_progress : callable(share), optional
        Called with the share (0 .. 1) of the estimated work done: during the surface marks
        per batch of lattice points, and after each step; the work is estimated from the part's
        own sizes (`_STEP_COST_S`, refined as each step makes its sizes known); nothing here
        depends on it.

    Returns
    -------
    OccupancyGrid
    """
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError("mesh must be a non-empty trimesh.Trimesh")
    n_axis = int(points_per_axis)
    if n_axis < 2:
        raise ValueError(f"points_per_axis must be >= 2, got {points_per_axis}")
    if not np.isfinite(margin_mm) or margin_mm < 0:
        raise ValueError(f"margin_mm must be finite and >= 0, got {margin_mm}")
    if not np.isfinite(clearance_mm) or clearance_mm < 0:
        raise ValueError(f"clearance_mm must be finite and >= 0, got {clearance_mm}")
    if scene is None:
        scene = mesh_scene(mesh)

    lo = mesh.bounds[0] - margin_mm
    hi = mesh.bounds[1] + margin_mm
    spacing = (hi - lo) / (n_axis - 1)
    spacing = np.where(spacing > 0, spacing, 1.0)
    shape = np.array([n_axis] * 3)
    h_max = float(spacing.max())

    # 1. grid points nearest a fine surface lattice
    step = SURFACE_STEP_FRACTION * float(spacing.min())
    reach = max(float(clearance_mm), h_max)
    cost = _STEP_COST_S
    work = None
    if on_progress is not None:  # the part's box (plus the band's reach) in grid cells, its surface in cells
        box = np.prod(np.minimum(np.ceil((mesh.bounds[1] - mesh.bounds[0] + 2 * reach) / spacing) + 1, shape))
        work = _GridWork(on_progress, int(_lattice_points(mesh, step)[1].sum()), float(box),
                         float(mesh.area) / float(np.prod(np.sort(spacing)[:2])))
    on_points = None if work is None else (lambda n: work.tell(cost["lattice"] * n))
    near = _surface_marks(mesh, step, lo, spacing, shape, on_points=on_points)  # (s, 3) marked grid points
    if work is not None:
        work.band_points = _BAND_PER_MARK * len(near)
        work.tell(cost["lattice"] * work.lattice)

    # 2. band = points within band_mm of a marked point (exact EDT, anisotropic), on a crop of the grid
    c_lo, c_hi, band = _surface_band(near, spacing, shape, reach=reach, step=step)
    crop_shape = band.shape
    occupied_crop = np.zeros(crop_shape, dtype=bool)
    if work is not None:
        work.crop_cells, work.band_points = float(band.size), float(np.count_nonzero(band))
        work.tell(work.done_s + cost["band"] * band.size)

    # 3. band points: distance; the side (majority vote of rays) only where the distance
    #    alone does not decide (closer than the clearance is occupied either way)
    band_index = np.argwhere(band)
    band_xyz = (lo + (band_index + c_lo) * spacing).astype(np.float32)
    occupied_crop[band_index[:, 0], band_index[:, 1], band_index[:, 2]] = _band_occupied(scene, band_xyz, clearance_mm)
    if work is not None:
        work.tell(work.done_s + cost["occupied"] * work.band_points)

    # 4. the band's complement: one decision per 6-connected component
    labels, n_comp = ndi.label(~band)
    if n_comp:
        comp_inside = _components_inside(scene, labels, n_comp, lo, spacing, c_lo, c_hi, shape)
        occupied_crop |= comp_inside[labels]

    occupied = np.zeros(tuple(int(s) for s in shape), dtype=bool)
    occupied[c_lo[0] : c_hi[0], c_lo[1] : c_hi[1], c_lo[2] : c_hi[2]] = occupied_crop
    return OccupancyGrid(occupied=occupied, origin_mm=lo, spacing_mm=spacing, clearance_mm=float(clearance_mm))
