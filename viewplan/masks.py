"""Per-viewpoint binary masks: which pixels see the viewpoint's measurable faces (study 3.2.4).

One ray per pixel from the camera origin through the pixel centre of a pinhole camera
with the configured angular field of view.  A pixel is 1 where the *first* surface its
ray hits (the whole part, so occlusion counts) is one of the viewpoint's measurable
faces.  The image is then smoothed with a Gaussian (scipy.ndimage) and binarised again
with Otsu's threshold, as in the study.

Only pixels whose centre lies in a projected measurable triangle can be 1, so only the
pixels covered by those triangles (grown by a pixel) are cast, and smoothing works on
their bounding box (the rest of the image is 0); the whole image is cast when a
measurable vertex is behind the camera.  The result is the same as casting every pixel.

Conventions: pixel (row r, column c); camera +X to the right (increasing c), +Y down
(increasing r), +Z the optical axis; the centre of pixel (r, c) is at image coordinates
(u, v) = (c + 0.5, r + 0.5); fx = (w/2)/tan(fov_h/2), fy = (h/2)/tan(fov_v/2),
principal point (w/2, h/2).  Poses are 4x4 camera-to-part matrices in mm.

Glossary: k viewpoints, m measurable faces of one viewpoint, h x w pixels.
"""

from __future__ import annotations

from typing import Callable, Sequence

import math

import numba as nb
import numpy as np
import scipy.ndimage as ndi
import trimesh

from viewplan._fma import fma
from viewplan._open3d import o3d
from viewplan.geometry.grid import mesh_scene

__all__ = ["camera_intrinsics", "pixel_rays", "otsu_threshold", "render_mask", "render_masks"]

#: rays per Open3D call when batching many poses (about a quarter of a second's casting on CTC-01, a
#: tenth on the bunny: the progress moves between calls, a mask chunk's rays in a few steps, not one)
RAYS_PER_CALL = 250_000
#: the share of a mask's time in finding its candidate pixels (the rest: casting their rays and
#: smoothing the masks of each call's poses, counted by rays), measured on the bunny and CTC-01:
#: only for the progress, never for a result
_PIXELS_SHARE = 0.1
#: of a call's share (its rays), what casting them takes; the rest is smoothing its stops' masks, counted
#: stop by stop in proportion to their rays (only for the progress)
_CAST_SHARE = 0.8
#: margin (pixels) by which projected measurable triangles are grown before casting
COVER_MARGIN_PX = 1.0
#: Gaussian kernel radius in sigmas (scipy's default truncate)
GAUSS_TRUNCATE = 4.0
#: histogram bins of Otsu's threshold
OTSU_BINS = 256
#: Open3D's primitive id of a ray that hits nothing
INVALID = 2**32 - 1


def camera_intrinsics(fov_h_deg: float, fov_v_deg: float, width_px: int, height_px: int) -> dict:
    """Pinhole intrinsics of a camera with the given angular field of view.

    Parameters
    ----------
    fov_h_deg, fov_v_deg : float
        Full horizontal / vertical field of view, degrees, in (0, 180).
    width_px, height_px : int

    Returns
    -------
    dict
        ``fx, fy, cx, cy`` (pixels), ``K`` (3, 3) list, ``width``, ``height``,
        ``fov_h_deg``, ``fov_v_deg`` and the pixel-centre convention.
    """
    for name, fov in (("fov_h_deg", fov_h_deg), ("fov_v_deg", fov_v_deg)):
        if not 0 < fov < 180:
            raise ValueError(f"{name} must be in (0, 180), got {fov}")
    if int(width_px) < 1 or int(height_px) < 1:
        raise ValueError(f"width_px and height_px must be >= 1, got {width_px} x {height_px}")
    w, h = int(width_px), int(height_px)
    fx = (w / 2.0) / np.tan(np.radians(fov_h_deg) / 2.0)
    fy = (h / 2.0) / np.tan(np.radians(fov_v_deg) / 2.0)
    cx, cy = w / 2.0, h / 2.0
    K = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]
    return {
        "fx": float(fx),
        "fy": float(fy),
        "cx": float(cx),
        "cy": float(cy),
        "K": K,
        "width": w,
        "height": h,
        "fov_h_deg": float(fov_h_deg),
        "fov_v_deg": float(fov_v_deg),
        "pixel_centre": "pixel (r, c) has its centre at (u, v) = (c + 0.5, r + 0.5)",
    }


def pixel_rays(intr: dict, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Camera-frame ray directions (z = 1) through pixel centres.

    Parameters
    ----------
    intr : dict from ``camera_intrinsics``
    rows, cols : (p,) int

    Returns
    -------
    (p, 3) float
    """
    x = (np.asarray(cols) + 0.5 - intr["cx"]) / intr["fx"]
    y = (np.asarray(rows) + 0.5 - intr["cy"]) / intr["fy"]
    return np.stack([x, y, np.ones_like(x, dtype=np.float64)], axis=-1)


def otsu_threshold(values: np.ndarray, *, bins: int = OTSU_BINS, extra_zeros: int = 0) -> float | None:
    """Otsu's threshold of an array of values (maximises the between-class variance).

    ``extra_zeros`` counts further values equal to 0 that are not in the array (the
    empty part of an image).  Returns None when the values are constant (no threshold
    separates anything).  Values strictly above the threshold form the foreground.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    lo, hi = float(v.min()), float(v.max())
    if extra_zeros:
        lo, hi = min(lo, 0.0), max(hi, 0.0)
    if not hi > lo:
        return None
    hist, edges = np.histogram(v, bins=bins, range=(lo, hi))
    hist = hist.astype(np.float64)
    if extra_zeros:
        hist[min(int(np.searchsorted(edges, 0.0, side="right")) - 1, bins - 1)] += extra_zeros
    centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist)  # count in the class at or below bin i
    w1 = w0[-1] - w0
    s0 = np.cumsum(hist * centres)
    m0 = s0 / np.maximum(w0, 1e-300)
    m1 = (s0[-1] - s0) / np.maximum(w1, 1e-300)
    between = w0 * w1 * (m0 - m1) ** 2
    between[(w0 == 0) | (w1 == 0)] = -1.0
    i = int(np.argmax(between))
    return float(edges[i + 1])


def _smooth_and_threshold(raw: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian smoothing (zero outside the image) and Otsu threshold of a binary image.

    Works on the bounding box of the 1-pixels grown by the kernel radius, which gives
    exactly the full-image result because everything else is 0.
    """
    if sigma_px <= 0 or not raw.any() or raw.all():
        return raw.copy()
    rows = np.flatnonzero(raw.any(axis=1))
    cols = np.flatnonzero(raw.any(axis=0))
    pad = int(GAUSS_TRUNCATE * float(sigma_px) + 0.5) + 1
    r0, r1 = max(rows[0] - pad, 0), min(rows[-1] + pad + 1, raw.shape[0])
    c0, c1 = max(cols[0] - pad, 0), min(cols[-1] + pad + 1, raw.shape[1])
    crop = ndi.gaussian_filter(raw[r0:r1, c0:c1].astype(np.float32), sigma=float(sigma_px), mode="constant", truncate=GAUSS_TRUNCATE)
    t = otsu_threshold(crop, extra_zeros=raw.size - crop.size)
    out = np.zeros_like(raw)
    if t is None:
        return raw.copy()
    out[r0:r1, c0:c1] = crop > t
    return out


def _check_pose(pose: np.ndarray) -> np.ndarray:
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise ValueError(f"pose must be a finite (4,4) matrix, got {pose.shape}")
    return pose


@nb.njit(nogil=True, cache=True)
def _cover(uv, h, w, margin):
    """(h, w) bool: pixel centres inside any projected triangle grown by ``margin`` px.

    ``uv`` is (t, 3, 2) image coordinates.  Each edge is pushed out by the margin
    (a superset of the triangle's margin neighbourhood); degenerate triangles mark
    their grown bounding box.
    """
    out = np.zeros((h, w), dtype=np.bool_)
    for t in range(uv.shape[0]):
        x0, y0 = uv[t, 0, 0], uv[t, 0, 1]
        x1, y1 = uv[t, 1, 0], uv[t, 1, 1]
        x2, y2 = uv[t, 2, 0], uv[t, 2, 1]
        umin = min(x0, x1, x2) - margin
        umax = max(x0, x1, x2) + margin
        vmin = min(y0, y1, y2) - margin
        vmax = max(y0, y1, y2) + margin
        c0 = max(int(math.floor(umin - 0.5)), 0)
        c1 = min(int(math.ceil(umax - 0.5)), w - 1)
        r0 = max(int(math.floor(vmin - 0.5)), 0)
        r1 = min(int(math.ceil(vmax - 0.5)), h - 1)
        if c0 > c1 or r0 > r1:
            continue
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        l01 = math.hypot(x1 - x0, y1 - y0)
        l12 = math.hypot(x2 - x1, y2 - y1)
        l20 = math.hypot(x0 - x2, y0 - y2)
        degenerate = abs(area) <= 1e-9 * max(l01 * l12, 1e-300) or l01 == 0.0 or l12 == 0.0 or l20 == 0.0
        sgn = 1.0 if area > 0 else -1.0
        for r in range(r0, r1 + 1):
            py = r + 0.5
            for c in range(c0, c1 + 1):
                px = c + 0.5
                if degenerate:
                    out[r, c] = True
                    continue
                e0 = sgn * ((x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)) / l01
                e1 = sgn * ((x2 - x1) * (py - y1) - (y2 - y1) * (px - x1)) / l12
                e2 = sgn * ((x0 - x2) * (py - y2) - (y0 - y2) * (px - x2)) / l20
                if e0 >= -margin and e1 >= -margin and e2 >= -margin:
                    out[r, c] = True
    return out


def _candidate_pixels(pose: np.ndarray, triangles: np.ndarray | None, intr: dict) -> np.ndarray:
    """(h, w) bool: pixels that may see the triangles (all when unknown or behind the camera)."""
    h, w = intr["height"], intr["width"]
    if triangles is None:
        return np.ones((h, w), dtype=bool)
    R, t = pose[:3, :3], pose[:3, 3]
    cam = (triangles.reshape(-1, 3) - t) @ R  # (3t, 3) camera frame
    if np.any(cam[:, 2] <= 1e-9):
        return np.ones((h, w), dtype=bool)
    uv = np.stack([intr["fx"] * cam[:, 0] / cam[:, 2] + intr["cx"], intr["fy"] * cam[:, 1] / cam[:, 2] + intr["cy"]], axis=1)
    return _cover(np.ascontiguousarray(uv.reshape(-1, 3, 2)), h, w, COVER_MARGIN_PX)


def _mask_jobs(
    poses: np.ndarray,
    measurable_face_index: Sequence[np.ndarray],
    vertices: np.ndarray | None,
    faces: np.ndarray | None,
    intr: dict,
    on_pose: Callable[[int], None] | None = None,
) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """The rays to cast: per pose with measurable faces, its candidate pixels (``on_pose(done)``
    after each pose, for a progress line).

    Returns (pose index, (p,) flat pixel indices, (m,) unique measurable faces) for
    every pose with at least one candidate pixel, in pose order.
    """
    n_faces = None if faces is None else len(faces)
    jobs: list[tuple[int, np.ndarray, np.ndarray]] = []
    for i in range(len(poses)):
        pose = _check_pose(poses[i])
        idx = np.unique(np.asarray(measurable_face_index[i], dtype=np.int64).ravel())
        if idx.size == 0:
            continue
        if n_faces is not None and (idx.min() < 0 or idx.max() >= n_faces):
            raise ValueError(f"measurable_face_index[{i}] has face indices outside [0, {n_faces})")
        tris = vertices[faces[idx]] if (vertices is not None and faces is not None) else None
        pix = np.flatnonzero(_candidate_pixels(pose, tris, intr))  # (p,) flat pixel indices
        if pix.size:
            jobs.append((i, pix, idx))
        if on_pose is not None:
            on_pose(i + 1)
    return jobs


@nb.njit(nogil=True, cache=True)
def _rays_into(table, pix, rot, origin, rays, at):  # pragma: no cover - compiled
    """``rays[at + k] = (origin, rot @ table[pix[k]])`` as float32, for each k.

    Each direction is summed as numpy's ``table[pix] @ rot.T`` sums it on x86-64, where OpenBLAS's
    double-precision kernels (Haswell and later) start from the first term's product and fuse each
    further term in (the same float64 values on 18 M products measured here); float32 is the
    nearest, as numpy's assignment rounds.  Compiled, without numpy's temporaries, and without the
    GIL: beside another chunk's cast, not after it.
    """
    for k in range(pix.size):
        x, y, z = table[pix[k], 0], table[pix[k], 1], table[pix[k], 2]
        row = at + k
        for a in range(3):
            rays[row, a] = origin[a]
            rays[row, 3 + a] = fma(z, rot[a, 2], fma(y, rot[a, 1], x * rot[a, 0]))


def _pixel_table(intr: dict) -> np.ndarray:
    """(h w, 3) float: `pixel_rays` of every pixel, by flat index (row-major)."""
    h, w = int(intr["height"]), int(intr["width"])
    flat = np.arange(h * w)
    return pixel_rays(intr, flat // w, flat % w)


def _batch_rays(batch: Sequence[tuple[int, np.ndarray, np.ndarray]], table: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(r, 6) float32 rays (origin, direction; part frame) of a call's jobs' candidate pixels, in job order.

    ``table`` is `_pixel_table`; each job's directions are its pixels' `pixel_rays` turned by its pose.
    """
    rays = np.empty((sum(len(p) for _i, p, _x in batch), 6), dtype=np.float32)
    at = 0
    for i, pix, _idx in batch:
        pose = poses[i]
        _rays_into(table, np.ascontiguousarray(pix, dtype=np.int64), np.ascontiguousarray(pose[:3, :3]),
                   np.ascontiguousarray(pose[:3, 3]), rays, np.int64(at))
        at += len(pix)
    return rays


def render_masks(
    scene_or_mesh,
    poses: np.ndarray,
    measurable_face_index: Sequence[np.ndarray],
    *,
    fov_h_deg: float,
    fov_v_deg: float,
    width_px: int = 512,
    height_px: int = 512,
    sigma_px: float = 1.0,
    vertices: np.ndarray | None = None,
    faces: np.ndarray | None = None,
    return_raw: bool = False,
    on_progress: Callable[[float], None] | None = None,
) -> np.ndarray:
    """Masks of many viewpoints sharing one ray-casting scene.

    Parameters
    ----------
    scene_or_mesh : trimesh.Trimesh or RaycastingScene
        The whole part (geometry 0, face order of the mesh).  With a scene, pass
        ``vertices`` and ``faces`` too (for the pixel boxes), or every pixel is cast.
    poses : (k, 4, 4) float
        Camera-to-part poses, mm.
    measurable_face_index : sequence of k (m_i,) int
        Each viewpoint's measurable faces.
    fov_h_deg, fov_v_deg : float
    width_px, height_px : int
    sigma_px : float
        Gaussian sigma before Otsu; 0 keeps the raw ray-cast mask.
    vertices : (v, 3) float, faces : (f, 3) int, optional
        The mesh arrays when a scene is given.
    return_raw : bool
        Also return the masks before smoothing.
    on_progress : callable(done), optional
        Called with the viewpoints done so far, in fractions of a viewpoint: finding a pose's
        candidate pixels counts `_PIXELS_SHARE` of it, after each pose; the rest is counted by
        rays: `_CAST_SHARE` of a call's once its rays are cast, the rest as each of its poses'
        masks is smoothed (smoothing goes with the rays, not after all of them: its share of the
        time depends on the cores free for the casting; for a progress line, nothing here
        depends on it).

    Returns
    -------
    (k, h, w) bool
        And (k, h, w) bool raw masks with ``return_raw``.
    """
    if isinstance(scene_or_mesh, trimesh.Trimesh):
        scene = mesh_scene(scene_or_mesh)
        vertices = np.asarray(scene_or_mesh.vertices, dtype=np.float64)
        faces = np.asarray(scene_or_mesh.faces, dtype=np.int64)
    elif isinstance(scene_or_mesh, o3d.t.geometry.RaycastingScene):
        scene = scene_or_mesh
    else:
        raise TypeError("scene_or_mesh must be a trimesh.Trimesh or an open3d RaycastingScene")
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (k,4,4), got {poses.shape}")
    if len(measurable_face_index) != len(poses):
        raise ValueError(f"measurable_face_index must have one entry per pose ({len(poses)}), got {len(measurable_face_index)}")
    if sigma_px < 0:
        raise ValueError(f"sigma_px must be >= 0, got {sigma_px}")
    intr = camera_intrinsics(fov_h_deg, fov_v_deg, width_px, height_px)
    h, w = intr["height"], intr["width"]
    n_faces = None if faces is None else len(faces)
    k = len(poses)
    raw = np.zeros((k, h, w), dtype=bool)

    report = on_progress if on_progress is not None else (lambda done: None)
    # per pose: the candidate pixels, then their rays in the part frame
    jobs = _mask_jobs(poses, measurable_face_index, vertices, faces, intr,
                      on_pose=None if on_progress is None else (lambda i: report(_PIXELS_SHARE * i)))
    rays_in_all, rays_cast = max(sum(len(pix) for _i, pix, _x in jobs), 1), 0

    table = _pixel_table(intr) if jobs else None
    lookup = np.zeros((n_faces if n_faces is not None else 0) + 1, dtype=bool)
    raw_flat = raw.reshape(k, h * w)  # a view: writes land in raw
    out = np.empty_like(raw)

    def told(rays_done: float) -> None:  # the pixels of every pose found, and these rays' share of the rest
        report(k * (_PIXELS_SHARE + (1.0 - _PIXELS_SHARE) * rays_done / rays_in_all))

    def flush(batch):
        nonlocal lookup, rays_cast
        if not batch:
            return
        rays = _batch_rays(batch, table, poses)
        hit = scene.cast_rays(o3d.core.Tensor(rays))["primitive_ids"].numpy().astype(np.int64)
        told(rays_cast + _CAST_SHARE * len(rays))
        at = 0
        for i, pix, idx in batch:
            ids = hit[at : at + len(pix)]
            at += len(pix)
            need = int(max(idx.max(), ids[ids != INVALID].max(initial=0))) + 2
            if lookup.size < need:
                lookup = np.zeros(need, dtype=bool)
            lookup[idx] = True
            ids = np.where(ids == INVALID, lookup.size - 1, ids)  # last slot stays False
            raw_flat[i, pix] = lookup[ids]
            lookup[idx] = False
        smoothed = 0
        for i, pix, _idx in batch:  # a pose's rays are all in one call: its raw mask is final
            out[i] = _smooth_and_threshold(raw[i], sigma_px)
            smoothed += len(pix)
            told(rays_cast + _CAST_SHARE * len(rays) + (1.0 - _CAST_SHARE) * smoothed)
        rays_cast += len(rays)

    batch, count = [], 0
    for job in jobs:
        if batch and count + len(job[1]) > RAYS_PER_CALL:
            flush(batch)
            batch, count = [], 0
        batch.append(job)
        count += len(job[1])
    flush(batch)
    for i in sorted(set(range(k)) - {job[0] for job in jobs}):  # no candidate pixel: smoothed as they were
        out[i] = _smooth_and_threshold(raw[i], sigma_px)
    return (out, raw) if return_raw else out


def render_mask(
    scene_or_mesh,
    pose: np.ndarray,
    measurable_face_index: np.ndarray,
    *,
    fov_h_deg: float,
    fov_v_deg: float,
    width_px: int = 512,
    height_px: int = 512,
    sigma_px: float = 1.0,
    vertices: np.ndarray | None = None,
    faces: np.ndarray | None = None,
) -> np.ndarray:
    """Mask of one viewpoint: 1 where the first surface hit is a measurable face.

    Parameters
    ----------
    scene_or_mesh : trimesh.Trimesh or RaycastingScene
    pose : (4, 4) float
        Camera-to-part pose, mm.
    measurable_face_index : (m,) int
    fov_h_deg, fov_v_deg, width_px, height_px, sigma_px, vertices, faces :
        as in ``render_masks``.

    Returns
    -------
    (h, w) bool
    """
    pose = _check_pose(pose)
    return render_masks(
        scene_or_mesh, pose[None], [measurable_face_index], fov_h_deg=fov_h_deg, fov_v_deg=fov_v_deg,
        width_px=width_px, height_px=height_px, sigma_px=sigma_px, vertices=vertices, faces=faces,
    )[0]
