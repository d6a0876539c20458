"""What the camera sees at each stop: the part shaded from the stop's pose, its mask tinted and outlined.

One ray per view pixel through the same pinhole model as the masks (`viewplan.masks`); the
view is the mask's image subsampled by an integer step ``s`` (view pixel (r, c) is mask pixel
(r s + s // 2, c s + s // 2), so a tinted view pixel is exactly a mask pixel that is 1).  The
first surface each ray hits is shaded by the cosine between its normal and the ray (grey);
pixels of the mask are tinted green, the mask's outline drawn in magenta; rays that miss the
part show the dark background.  Every colour but the shading's greys is the mask's.

Glossary: n stops, h x w mask pixels, hv x wv view pixels.
"""

from __future__ import annotations

import math
from typing import Callable

import numba as nb
import numpy as np

from viewplan.masks import pixel_rays

__all__ = ["VIEW_MAX_PX", "BACKGROUND_RGB", "TINT_RGB", "OUTLINE_RGB", "SIX_DIRECTIONS", "view_step", "render_stop_views",
           "render_part_orthographic", "project_orthographic"]

#: a view's longer side at most this many pixels (a step over the mask's pixels above it)
VIEW_MAX_PX = 256

#: the rays of one cast, at most (whole stops' views: 16 stops of 256 x 256): Open3D spreads a cast over
#: its threads, and one stop's rays alone leave them idle for much of each call
CAST_RAYS = 1 << 20

#: colour of pixels whose ray misses the part (grey: not the mask's)
BACKGROUND_RGB = (32, 32, 32)
#: colour blended into the shading where the mask is 1
TINT_RGB = (40, 210, 90)
#: colour of the mask's outline (its pixels with a neighbour outside the mask)
OUTLINE_RGB = (255, 0, 200)
#: share of the tint in a masked pixel's colour
_TINT_SHARE = 0.55


def view_step(width_px: int, height_px: int, max_px: int = VIEW_MAX_PX) -> int:
    """The integer step between view pixels, in mask pixels (1: the view has the mask's resolution)."""
    return max(1, math.ceil(max(int(width_px), int(height_px)) / int(max_px)))


def _colour(shade: np.ndarray, hit: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(hv, wv) shading in [0, 1], hits and mask -> (hv, wv, 3) uint8 (`_colour_into`)."""
    out = np.empty(shade.shape + (3,), dtype=np.uint8)
    _colour_into(np.ascontiguousarray(shade, dtype=np.float64), np.ascontiguousarray(hit, dtype=bool),
                 np.ascontiguousarray(mask, dtype=bool), _COLOURS, 1.0 - _TINT_SHARE, out)
    return out


#: (3, 3) float: the background, the outline, and the tint's share times the tint (a masked pixel's tint term)
_COLOURS = np.array([BACKGROUND_RGB, OUTLINE_RGB, tuple(_TINT_SHARE * np.asarray(TINT_RGB, dtype=np.float64))],
                    dtype=np.float64)


@nb.njit(nogil=True, cache=True)
def _colour_into(shade, hit, mask, colours, shade_share, out):  # pragma: no cover - compiled
    """One view's pixels: the grey of a hit ``70 + 170 shade`` (black where the ray misses, then the
    background colour), blended with the tint where the mask is 1 (``(1 - share) grey + share tint``),
    the outline (mask pixels with one of their four neighbours outside the mask or the image, as
    scipy's binary erosion with ``border_value=0`` finds them) in its colour, rounded half to even and
    clipped to 0-255, and in the tint's inside green kept above red.  The same operations in the same
    order as numpy's array expressions: the same bytes."""
    h, w = shade.shape
    for r in range(h):
        for c in range(w):
            m = mask[r, c]
            edge = False
            if m:
                edge = (r == 0 or c == 0 or r == h - 1 or c == w - 1 or not mask[r - 1, c] or not mask[r + 1, c]
                        or not mask[r, c - 1] or not mask[r, c + 1])
            for k in range(3):
                if not hit[r, c]:
                    v = colours[0, k]
                else:
                    v = 70.0 + 170.0 * shade[r, c]
                if m:
                    v = shade_share * v + colours[2, k]
                if edge:
                    v = colours[1, k]
                v = np.rint(v)
                out[r, c, k] = np.uint8(min(max(v, 0.0), 255.0))
            if m and not edge:
                g = np.int16(out[r, c, 0]) + np.int16(1)
                if np.int16(out[r, c, 1]) < g:
                    out[r, c, 1] = np.uint8(min(max(g, 0), 255))


def render_stop_views(
    scene,
    poses: np.ndarray,
    masks: np.ndarray,
    intrinsics: dict,
    face_normals: np.ndarray,
    *,
    max_px: int = VIEW_MAX_PX,
    on_progress: Callable[[int], None] | None = None,
) -> np.ndarray:
    """Render each stop's view.

    Parameters
    ----------
    scene : `viewplan.geometry.raycast.PartScene` of the part
    poses : (n, 4, 4) float, camera-to-part, mm (the masks' poses, same order)
    masks : (n, h, w) bool, each stop's mask
    intrinsics : the masks' intrinsics (`viewplan.masks.camera_intrinsics`), w x h
    face_normals : (f, 3) float, unit normals of the part's faces
    max_px : longer side of a view at most (see `view_step`)
    on_progress : callable(done), optional
        Called with the number of views rendered after each (for a progress line; nothing here
        depends on it).

    Returns
    -------
    (n, hv, wv, 3) uint8, hv = ceil(h / s), wv = ceil(w / s) with s = `view_step`
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    masks = np.asarray(masks, dtype=bool)
    n, h, w = masks.shape if masks.ndim == 3 else (0, 0, 0)
    if masks.ndim != 3 or poses.shape[0] != n or (w, h) != (int(intrinsics["width"]), int(intrinsics["height"])):
        raise ValueError(f"masks must be (n, h, w) matching {poses.shape[0]} poses and the intrinsics' "
                         f"{intrinsics['width']} x {intrinsics['height']}, got {masks.shape}")
    s = view_step(w, h, max_px)
    rows, cols = np.arange(s // 2, h, s), np.arange(s // 2, w, s)
    rr_, cc = np.meshgrid(rows, cols, indexing="ij")
    d_cam = pixel_rays(intrinsics, rr_.ravel(), cc.ravel())
    d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
    normals = np.asarray(face_normals, dtype=np.float64)
    out = np.zeros((n, rows.size, cols.size, 3), dtype=np.uint8)
    per_cast = max(1, CAST_RAYS // max(d_cam.shape[0], 1))
    for first in range(0, n, per_cast):
        # several stops' rays in one cast (each ray's hit is its own, whatever the batch)
        batch = range(first, min(n, first + per_cast))
        d_all = [d_cam @ poses[i, :3, :3].T for i in batch]
        origins = np.concatenate([np.broadcast_to(poses[i, :3, 3], d.shape) for i, d in zip(batch, d_all)])
        _, faces = scene.cast(origins, np.concatenate(d_all))
        for j, (i, d) in enumerate(zip(batch, d_all)):
            face = faces[j * d.shape[0]:(j + 1) * d.shape[0]]
            hit = face >= 0
            shade = np.zeros(d.shape[0])
            shade[hit] = np.abs(np.einsum("ij,ij->i", normals[face[hit]], d[hit]))
            sub = masks[i][np.ix_(rows, cols)]
            out[i] = _colour(shade.reshape(rows.size, cols.size), hit.reshape(rows.size, cols.size), sub)
            if on_progress is not None:
                on_progress(i + 1)
    return out


#: the six directions (from the part towards the viewer) of a coverage map, part frame
SIX_DIRECTIONS: dict[str, tuple[float, float, float]] = {
    "+X": (1.0, 0.0, 0.0), "-X": (-1.0, 0.0, 0.0), "+Y": (0.0, 1.0, 0.0),
    "-Y": (0.0, -1.0, 0.0), "+Z": (0.0, 0.0, 1.0), "-Z": (0.0, 0.0, -1.0),
}


def _ortho_frame(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray direction, image right and image up of an orthographic view from ``direction``."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    ray = -d
    up = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    right = np.cross(ray, up)
    right /= np.linalg.norm(right)
    return ray, right, np.cross(right, ray)


def render_part_orthographic(
    scene,
    face_rgb: np.ndarray,
    face_normals: np.ndarray,
    direction,
    box_min_mm,
    box_max_mm,
    *,
    size_px: int = 240,
    background=(255, 255, 255),
) -> np.ndarray:
    """The part seen along ``-direction`` (orthographic), each face in its colour, shaded.

    Parameters
    ----------
    scene : `viewplan.geometry.raycast.PartScene`
    face_rgb : (f, 3) uint8, colour of each face
    face_normals : (f, 3) float, unit normals
    direction : (3,) float, from the part towards the viewer
    box_min_mm, box_max_mm : (3,) float, the part's bounding box
    size_px : side of the square image

    Returns
    -------
    (size_px, size_px, 3) uint8; image up is part +Z (part +Y when looking along Z)
    """
    lo, hi = np.asarray(box_min_mm, float), np.asarray(box_max_mm, float)
    centre, radius = (lo + hi) / 2.0, max(float(np.linalg.norm(hi - lo)) / 2.0, 1e-6)
    ray, right, up = _ortho_frame(direction)
    t = (np.arange(size_px) + 0.5) / size_px * 2.0 - 1.0
    yy, xx = np.meshgrid(-t, t, indexing="ij")  # rows downwards
    origins = centre - 2.0 * radius * ray + radius * (xx.reshape(-1, 1) * right + yy.reshape(-1, 1) * up)
    _, face = scene.cast(origins, np.broadcast_to(ray, origins.shape))
    hit = face >= 0
    out = np.empty((origins.shape[0], 3), dtype=np.float64)
    out[:] = background
    shade = 0.35 + 0.65 * np.abs(np.asarray(face_normals, float)[face[hit]] @ ray)
    out[hit] = np.asarray(face_rgb, float)[face[hit]] * shade[:, None]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8).reshape(size_px, size_px, 3)


def project_orthographic(points_mm, direction, box_min_mm, box_max_mm, size_px: int = 240) -> np.ndarray:
    """(m, 3) points -> (m, 2) pixel (column, row) in `render_part_orthographic`'s image."""
    lo, hi = np.asarray(box_min_mm, float), np.asarray(box_max_mm, float)
    centre, radius = (lo + hi) / 2.0, max(float(np.linalg.norm(hi - lo)) / 2.0, 1e-6)
    _, right, up = _ortho_frame(direction)
    p = np.asarray(points_mm, float).reshape(-1, 3) - centre
    col = ((p @ right) / radius + 1.0) / 2.0 * size_px
    row = ((-(p @ up)) / radius + 1.0) / 2.0 * size_px
    return np.stack([col, row], axis=1)
