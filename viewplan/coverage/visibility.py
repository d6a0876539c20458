"""Measurable faces of each viewpoint (study 3.2.1 steps 6-8).

A face is measurable from a viewpoint when its centroid lies inside the camera's
rectangular frustum (horizontal and vertical angular field of view), within the
depth of view, under the glance-angle limit, and the segment from the camera to
the centroid reaches the face before any other (not occluded).

The cheap geometric tests run in a compiled loop over every (viewpoint, face)
pair; only pairs that pass them are ray cast.  The result of a chunk of
viewpoints is a compressed list of faces per viewpoint (CSR, viewpoint-major),
which is the (f, p) measurability matrix in CSC form once the chunks are joined.

Boundaries are inclusive: a centroid exactly on the frustum plane, at exactly
the near or far depth, or at exactly the glance limit is measurable.

Glossary: f faces, c viewpoints in a chunk, p viewpoints in all.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable

import numba
import numpy as np
import scipy.sparse as sp

from viewplan._sort import stable_argsort
from viewplan.constants import tol
from viewplan.geometry.raycast import PartScene

__all__ = [
    "CODE_PASS",
    "CODE_FRUSTUM",
    "CODE_DOV",
    "CODE_GLANCE",
    "CODE_OCCLUDED",
    "ViewCriteria",
    "criteria_codes",
    "FaceBlocks",
    "build_face_blocks",
    "cast_visibility_chunk",
    "assemble_measurable",
]

#: per (viewpoint, face) pair: the first criterion it fails
CODE_PASS = 0
CODE_FRUSTUM = 1
CODE_DOV = 2
CODE_GLANCE = 3
CODE_OCCLUDED = 4


@dataclass(frozen=True)
class ViewCriteria:
    """The camera model in the form the kernels use (radians inside).

    Parameters
    ----------
    fov_h_deg, fov_v_deg : float
        Angular fields of view, degrees, in (0, 180).
    dov_min_mm, dov_max_mm : float
        Depth of view, mm.
    glance_max_deg : float
        Largest angle between a face normal and the direction to the camera.
    radial : bool
        Depth as Euclidean distance from the camera instead of along the optical axis.
    """

    fov_h_deg: float
    fov_v_deg: float
    dov_min_mm: float
    dov_max_mm: float
    glance_max_deg: float
    radial: bool = False

    def __post_init__(self) -> None:
        if not (0 < self.fov_h_deg < 180 and 0 < self.fov_v_deg < 180):
            raise ValueError("fields of view must lie in (0, 180) degrees")
        if not (0 <= self.dov_min_mm <= self.dov_max_mm):
            raise ValueError("depth of view must satisfy 0 <= min <= max")
        if not (0 < self.glance_max_deg <= 90):
            raise ValueError("glance_max_deg must lie in (0, 90]")

    @classmethod
    def from_camera(cls, camera) -> "ViewCriteria":
        """Build from a `viewplan.config.CameraConfig`."""
        return cls(
            fov_h_deg=camera.fov_h_deg,
            fov_v_deg=camera.fov_v_deg,
            dov_min_mm=camera.dov_min_mm,
            dov_max_mm=camera.dov_max_mm,
            glance_max_deg=camera.glance_max_deg,
            radial=camera.dov_mode == "radial",
        )

    def as_array(self) -> np.ndarray:
        """(6,) float64: tan(h/2), tan(v/2), dov min, dov max, cos(glance), radial flag."""
        return np.array(
            [
                math.tan(math.radians(self.fov_h_deg) / 2),
                math.tan(math.radians(self.fov_v_deg) / 2),
                self.dov_min_mm,
                self.dov_max_mm,
                math.cos(math.radians(self.glance_max_deg)),
                1.0 if self.radial else 0.0,
            ]
        )


@numba.njit(cache=True, nogil=True, inline="always")
def _code(d0, d1, d2, r, nx, ny, nz, prm):  # pragma: no cover - compiled
    # d: centroid minus camera origin (part frame); r: (3, 3) rotation, columns = camera axes
    x = r[0, 0] * d0 + r[1, 0] * d1 + r[2, 0] * d2
    y = r[0, 1] * d0 + r[1, 1] * d1 + r[2, 1] * d2
    z = r[0, 2] * d0 + r[1, 2] * d1 + r[2, 2] * d2
    if z <= 0.0 or abs(x) > z * prm[0] or abs(y) > z * prm[1]:
        return CODE_FRUSTUM
    dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    depth = dist if prm[5] > 0.5 else z
    if depth < prm[2] or depth > prm[3]:
        return CODE_DOV
    # glance: normal . (o - c) / |o - c| >= cos(limit)
    if -(nx * d0 + ny * d1 + nz * d2) < prm[4] * dist:
        return CODE_GLANCE
    return CODE_PASS


@numba.njit(cache=True, nogil=True, inline="always")
def _block_may_pass(d0, d1, d2, rb, r, prm):  # pragma: no cover - compiled
    # conservative test of a sphere of centroids (centre - origin = d, radius rb)
    x = r[0, 0] * d0 + r[1, 0] * d1 + r[2, 0] * d2
    y = r[0, 1] * d0 + r[1, 1] * d1 + r[2, 1] * d2
    z = r[0, 2] * d0 + r[1, 2] * d1 + r[2, 2] * d2
    if z + rb <= 0.0:
        return False
    if abs(x) - rb > (z + rb) * prm[0] or abs(y) - rb > (z + rb) * prm[1]:
        return False
    if prm[5] > 0.5:
        dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        return dist + rb >= prm[2] and dist - rb <= prm[3]
    return z + rb >= prm[2] and z - rb <= prm[3]


@numba.njit(cache=True, nogil=True)
def _candidates(origins, rots, centroids, normals, prm, block_ptr, block_centre, block_radius,
                group_ptr, group_centre, group_radius, capacity):  # pragma: no cover - compiled
    # One pass: faces passing the geometric tests, viewpoint by viewpoint, into a growing buffer.
    # Two levels of bounding spheres (groups of blocks, then blocks) skip faces that cannot pass.
    r = np.empty((3, 3))
    indptr = np.zeros(origins.shape[0] + 1, dtype=np.int64)
    out = np.empty(max(capacity, 16), dtype=np.int64)
    k = 0
    for j in range(origins.shape[0]):
        ox = origins[j, 0]
        oy = origins[j, 1]
        oz = origins[j, 2]
        for a in range(3):
            for b in range(3):
                r[a, b] = rots[j, a, b]
        for g in range(group_centre.shape[0]):
            if not _block_may_pass(
                group_centre[g, 0] - ox, group_centre[g, 1] - oy, group_centre[g, 2] - oz, group_radius[g], r, prm
            ):
                continue
            for b in range(group_ptr[g], group_ptr[g + 1]):
                if not _block_may_pass(
                    block_centre[b, 0] - ox, block_centre[b, 1] - oy, block_centre[b, 2] - oz, block_radius[b], r, prm
                ):
                    continue
                for i in range(block_ptr[b], block_ptr[b + 1]):
                    code = _code(
                        centroids[i, 0] - ox, centroids[i, 1] - oy, centroids[i, 2] - oz,
                        r, normals[i, 0], normals[i, 1], normals[i, 2], prm,
                    )
                    if code == CODE_PASS:
                        if k == out.shape[0]:
                            grown = np.empty(2 * out.shape[0], dtype=np.int64)
                            for q in range(k):  # element by element (see `viewplan.warmup`)
                                grown[q] = out[q]
                            out = grown
                        out[k] = i
                        k += 1
        indptr[j + 1] = k
    return indptr, out[:k]


@numba.njit(cache=True, nogil=True)
def _codes_kernel(origins, rots, centroids, normals, prm):  # pragma: no cover - compiled
    out = np.empty((origins.shape[0], centroids.shape[0]), dtype=np.uint8)
    for j in range(origins.shape[0]):
        for i in range(centroids.shape[0]):
            out[j, i] = _code(
                centroids[i, 0] - origins[j, 0], centroids[i, 1] - origins[j, 1], centroids[i, 2] - origins[j, 2],
                rots[j], normals[i, 0], normals[i, 1], normals[i, 2], prm,
            )
    return out


def _prepare(poses: np.ndarray, centroids: np.ndarray, normals: np.ndarray):
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (c, 4, 4), got {poses.shape}")
    centroids = np.ascontiguousarray(centroids, dtype=np.float64)
    normals = np.ascontiguousarray(normals, dtype=np.float64)
    if centroids.ndim != 2 or centroids.shape[1] != 3 or normals.shape != centroids.shape:
        raise ValueError("centroids and normals must both be (f, 3)")
    origins = np.ascontiguousarray(poses[:, :3, 3])
    rots = np.ascontiguousarray(poses[:, :3, :3])
    return origins, rots, centroids, normals


def criteria_codes(
    poses: np.ndarray, centroids: np.ndarray, normals: np.ndarray, criteria: ViewCriteria
) -> np.ndarray:
    """The first geometric criterion each (viewpoint, face) pair fails.

    Parameters
    ----------
    poses : (c, 4, 4) float
    centroids, normals : (m, 3) float, mm and unit
    criteria : ViewCriteria

    Returns
    -------
    (c, m) uint8: CODE_PASS, CODE_FRUSTUM, CODE_DOV or CODE_GLANCE (occlusion is
    not tested here).
    """
    origins, rots, centroids, normals = _prepare(poses, centroids, normals)
    return _codes_kernel(origins, rots, centroids, normals, criteria.as_array())


@dataclass(frozen=True)
class FaceBlocks:
    """Faces sorted along a Morton curve and grouped, with a bounding sphere per group.

    The visibility kernel tests a group's sphere first and skips every face of a
    group that cannot pass the frustum and depth tests, which removes most pairs
    without changing the result.

    Attributes
    ----------
    order : (f,) int64, face index of each sorted position
    centroids, normals : (f, 3) float64, sorted
    block_ptr : (b + 1,) int64
    block_centre : (b, 3) float64
    block_radius : (b,) float64
    group_ptr : (g + 1,) int64, blocks of each group of consecutive blocks
    group_centre : (g, 3) float64
    group_radius : (g,) float64, bounding every centroid of the group's blocks
    face : (u,) int64 or None
        The face each sorted point lies on, when the points are coverage samples
        (`viewplan.coverage.samples`); None when the points are the faces' centroids
        (then the face of sorted position i is ``order[i]``).  The occlusion test
        accepts a ray whose first hit is this face.
    """

    order: np.ndarray
    centroids: np.ndarray
    normals: np.ndarray
    block_ptr: np.ndarray
    block_centre: np.ndarray
    block_radius: np.ndarray
    group_ptr: np.ndarray
    group_centre: np.ndarray
    group_radius: np.ndarray
    face: np.ndarray | None = None

    def face_of(self, sorted_index: np.ndarray) -> np.ndarray:
        """The faces of sorted positions: the samples' faces, or the faces themselves."""
        return self.order[sorted_index] if self.face is None else self.face[sorted_index]


def _bounding_spheres(ptr: np.ndarray, centre: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Spheres bounding consecutive runs ``ptr`` of smaller spheres (centre, radius)."""
    if centre.shape[0] == 0:
        return np.zeros((0, 3)), np.zeros(0)
    starts = ptr[:-1]
    lo = np.minimum.reduceat(centre - radius[:, None], starts, axis=0)
    hi = np.maximum.reduceat(centre + radius[:, None], starts, axis=0)
    mid = (lo + hi) / 2.0
    owner = np.repeat(np.arange(starts.size), np.diff(ptr))
    out = np.zeros(starts.size)
    np.maximum.at(out, owner, np.linalg.norm(centre - mid[owner], axis=1) + radius)
    return np.ascontiguousarray(mid), out * (1 + 1e-9) + 1e-9


def _morton_order(points: np.ndarray) -> np.ndarray:
    lo = points.min(axis=0)
    span = np.maximum(points.max(axis=0) - lo, 1e-12)
    q = np.minimum(((points - lo) / span * 1023.0).astype(np.uint64), 1023)
    code = np.zeros(points.shape[0], dtype=np.uint64)
    for bit in range(10):
        for axis in range(3):
            code |= ((q[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    return stable_argsort(code)


def build_face_blocks(
    centroids: np.ndarray, normals: np.ndarray, *, face: np.ndarray | None = None, block_size: int = 8,
    group_size: int = 32,
) -> FaceBlocks:
    """Group the points a viewpoint measures (faces' centroids, or coverage samples) for the visibility kernel.

    Parameters
    ----------
    centroids, normals : (u, 3) float
        The points (mm) and their faces' outward unit normals.
    face : (u,) int, optional
        The face each point lies on (coverage samples); omitted, point i is face i's centroid.
    block_size : int
        Faces per block.
    group_size : int
        Blocks per group (the coarser level of spheres).

    Returns
    -------
    FaceBlocks
    """
    centroids = np.asarray(centroids, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    if centroids.ndim != 2 or centroids.shape[1] != 3 or normals.shape != centroids.shape:
        raise ValueError("centroids and normals must both be (f, 3)")
    f = centroids.shape[0]
    order = _morton_order(centroids) if f else np.zeros(0, dtype=np.int64)
    c = np.ascontiguousarray(centroids[order])
    n = np.ascontiguousarray(normals[order])
    block_ptr = np.append(np.arange(0, f, block_size, dtype=np.int64), f)
    starts = block_ptr[:-1]
    lo = np.minimum.reduceat(c, starts, axis=0) if f else np.zeros((0, 3))
    hi = np.maximum.reduceat(c, starts, axis=0) if f else np.zeros((0, 3))
    centre = (lo + hi) / 2.0
    block_of = np.repeat(np.arange(starts.size), np.diff(block_ptr))
    radius = np.zeros(starts.size)
    if f:
        np.maximum.at(radius, block_of, np.linalg.norm(c - centre[block_of], axis=1))
    radius = radius * (1 + 1e-9) + 1e-9
    centre = np.ascontiguousarray(centre)
    group_ptr = np.append(np.arange(0, starts.size, group_size, dtype=np.int64), starts.size)
    group_centre, group_radius = _bounding_spheres(group_ptr, centre, radius)
    face_sorted = None if face is None else np.ascontiguousarray(np.asarray(face, dtype=np.int64)[order])
    return FaceBlocks(order.astype(np.int64), c, n, block_ptr, centre, radius, group_ptr, group_centre, group_radius,
                      face_sorted)


def _candidate_pairs(origins, rots, blocks: FaceBlocks, prm, threads: int):
    """(c+1,) pointer and sorted-face candidates passing the cheap tests, using threads."""
    c = origins.shape[0]
    parts = np.array_split(np.arange(c), max(1, min(threads, c))) if c else [np.arange(0)]

    def run(sub: np.ndarray):
        ptr, out = _candidates(
            origins[sub], rots[sub], blocks.centroids, blocks.normals, prm, blocks.block_ptr, blocks.block_centre,
            blocks.block_radius, blocks.group_ptr, blocks.group_centre, blocks.group_radius, 1024 * max(1, sub.size),
        )
        return np.diff(ptr), out

    if len(parts) == 1:
        results = [run(parts[0])]
    else:
        with ThreadPoolExecutor(max_workers=len(parts)) as pool:
            results = list(pool.map(run, parts))
    counts = np.concatenate([r[0] for r in results])
    faces = np.concatenate([r[1] for r in results])
    return counts, faces


#: rays a chunk casts at once: its viewpoints are cast in batches of about this many candidate
#: pairs (about 100 bytes each with Open3D's outputs), so a chunk's memory does not grow with
#: the face density (a 4.7 M-face part's chunk of 1,024 viewpoints has some 37 M pairs); about a
#: sixth of a second's casting, so that a chunk's progress moves several times a second
RAY_BATCH = 1_000_000


def _cast_batch(scene: PartScene, origins, rots, blocks: FaceBlocks, centroids32, prm, threads: int):
    """(counts (c,), face ids (m,) int32 viewpoint-major and sorted, rays cast, test s, cast s)
    of one batch."""
    t0 = time.perf_counter()
    counts, cand_sorted = _candidate_pairs(origins, rots, blocks, prm, threads)
    cand_view = np.repeat(np.arange(origins.shape[0]), counts)  # (r,)
    cand_unit = blocks.order[cand_sorted]  # (r,) point ids (faces, or samples)
    cand_face = blocks.face_of(cand_sorted)  # (r,) the face each point lies on
    t1 = time.perf_counter()

    # occlusion: one ray per candidate pair, from the camera to the centroid
    ray_origin = origins.astype(np.float32)[cand_view]  # (r, 3)
    ray = centroids32[cand_sorted] - ray_origin
    del cand_sorted
    dist = np.sqrt(np.einsum("ij,ij->i", ray, ray))
    ray /= dist[:, None]
    t_hit, hit_face = scene.cast(ray_origin, ray)
    del ray_origin, ray
    visible = (hit_face == cand_face) | (t_hit >= dist * (1.0 - tol.occlusion_rel) - tol.ray_hit_eps)
    del t_hit, hit_face, dist, cand_face
    t2 = time.perf_counter()

    f = blocks.order.size
    key = np.sort(cand_view[visible] * f + cand_unit[visible])  # viewpoint-major, points sorted
    n = np.bincount(key // f, minlength=origins.shape[0])
    return n, (key % f).astype(np.int32), int(cand_unit.size), t1 - t0, t2 - t1


def cast_visibility_chunk(
    scene: PartScene,
    poses: np.ndarray,
    blocks: FaceBlocks,
    criteria: ViewCriteria,
    *,
    threads: int = 2,
    ray_batch: int = RAY_BATCH,
    on_progress: Callable[[int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Measurable faces of a chunk of viewpoints.

    The viewpoints are cast in batches of about ``ray_batch`` candidate pairs (the batch's
    size in viewpoints follows the pairs per viewpoint of the batches before it, and at most
    doubles from one batch to the next); the result does not depend on the batches.

    Parameters
    ----------
    scene : PartScene
        The whole part (occluders).
    poses : (c, 4, 4) float
        Camera poses, part frame, +Z optical axis.
    blocks : FaceBlocks
        The part's faces (centroids mm, outward unit normals), from `build_face_blocks`.
    criteria : ViewCriteria
    threads : int
        Threads for the geometric tests (compiled, GIL released).
    ray_batch : int
        Candidate pairs (rays) cast at once, about (count).
    on_progress : callable(done), optional
        Called with the number of viewpoints done after each batch (for a progress line;
        nothing here depends on it).

    Returns
    -------
    indptr : (c + 1,) int64
    indices : (nnz,) int32
        Faces measurable from viewpoint j are ``indices[indptr[j]:indptr[j+1]]``, sorted.
    stats : dict
        ``candidates`` (pairs passing the cheap tests = rays cast), ``measurable``,
        ``test_seconds`` and ``cast_seconds`` (summed over the batches), ``batches``.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (c, 4, 4), got {poses.shape}")
    origins = np.ascontiguousarray(poses[:, :3, 3])
    rots = np.ascontiguousarray(poses[:, :3, :3])
    prm = criteria.as_array()
    c = origins.shape[0]
    centroids32 = blocks.centroids.astype(np.float32)  # (f, 3), in block order
    counts, indices, rays, batches, test_s, cast_s = [], [], 0, 0, 0.0, 0.0
    start, size = 0, min(c, 16)  # a first small batch measures the pairs per viewpoint
    while start < c:
        stop = min(c, start + max(1, size))
        n, idx, r, ts, tc = _cast_batch(scene, origins[start:stop], rots[start:stop], blocks, centroids32, prm, threads)
        counts.append(n)
        indices.append(idx)
        rays, batches, test_s, cast_s = rays + r, batches + 1, test_s + ts, cast_s + tc
        per_view = max(1.0, rays / stop)
        # at most twice the last batch: the first batches of a chunk come soon, so its progress moves early
        start, size = stop, min(int(ray_batch // per_view), 2 * (stop - start))
        if on_progress is not None:
            on_progress(stop)
    indptr = np.zeros(c + 1, dtype=np.int64)
    if counts:
        np.cumsum(np.concatenate(counts), out=indptr[1:])
    indices = np.concatenate(indices) if indices else np.zeros(0, dtype=np.int32)
    return indptr, indices, {
        "candidates": rays,
        "measurable": int(indices.size),
        "test_seconds": test_s,
        "cast_seconds": cast_s,
        "batches": batches,
    }


def assemble_measurable(
    chunks: list[tuple[np.ndarray, np.ndarray]], face_count: int
) -> sp.csc_array:
    """Join chunk results, in viewpoint order, into the (f, p) bool CSC matrix.

    Parameters
    ----------
    chunks : list of (indptr (c+1,), indices (nnz,))
    face_count : int, f

    Returns
    -------
    scipy.sparse.csc_array (f, p) bool
    """
    ptrs = [np.zeros(1, dtype=np.int64)]
    idx = []
    offset = 0
    for indptr, indices in chunks:
        indptr = np.asarray(indptr, dtype=np.int64)
        ptrs.append(indptr[1:] + offset)
        idx.append(np.asarray(indices, dtype=np.int32))
        offset += int(indptr[-1])
    indptr = np.concatenate(ptrs)
    indices = np.concatenate(idx) if idx else np.zeros(0, dtype=np.int32)
    data = np.ones(indices.size, dtype=bool)
    return sp.csc_array((data, indices, indptr), shape=(face_count, indptr.size - 1))
