"""Recording of the part as geometry: the mesh (stage ``part``) and the occupancy grid (``grid``)."""

from __future__ import annotations

from typing import Mapping

import numpy as np
import rerun as rr

from rerun_blueprints.paths import Paths
from tasks import store
from tasks.recording._common import Ref, _attrs, _vertex_normals

_PART_COLOR = (185, 185, 190)


def log_part(rec: rr.RecordingStream, part: Ref) -> None:
    """The cleaned part as a static grey mesh at ``world/part``.

    Parameters
    ----------
    rec : the run's recording stream
    part : reference of the ``part`` artifact
    """
    p = store.read_artifact(part, ["vertices", "faces"])
    rec.log(
        Paths.PART,
        rr.Mesh3D(
            vertex_positions=p["vertices"].astype(np.float32),
            triangle_indices=p["faces"].astype(np.uint32),
            vertex_normals=_vertex_normals(p["vertices"], p["faces"]),
            albedo_factor=_PART_COLOR,
        ),
        static=True,
        strict=True,
    )


def _grid_spec(grid: Ref, arrays: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    attrs = _attrs(grid)
    origin = arrays.get("origin_mm", attrs.get("origin_mm"))
    spacing = arrays.get("spacing_mm", attrs.get("spacing_mm"))
    if origin is None or spacing is None:
        raise KeyError(f"grid artifact {grid.get('path')} states no origin_mm / spacing_mm")
    return np.broadcast_to(np.asarray(origin, dtype=np.float64), (3,)), np.broadcast_to(
        np.asarray(spacing, dtype=np.float64), (3,)
    )


def log_grid(rec: rr.RecordingStream, grid: Ref, *, max_points: int = 150_000) -> None:
    """The occupancy grid: its box and the boundary of its occupied cells, subsampled.

    Only occupied points with a free 6-neighbour (or on the grid's border) are
    shown: the interior adds nothing to the picture.  Point i, j, k sits at
    ``origin_mm + (i, j, k) * spacing_mm``.

    Parameters
    ----------
    rec : the run's recording stream
    grid : the ``grid`` artifact (``occupied`` (nx, ny, nz) bool; origin_mm, spacing_mm in attrs)
    max_points : at most this many points are logged (even stride over the boundary)
    """
    arrays = store.read_artifact(grid)
    occ = np.asarray(arrays["occupied"], dtype=bool)
    origin, spacing = _grid_spec(grid, arrays)
    interior = np.zeros_like(occ)
    if min(occ.shape) > 2:
        c, lo, hi = slice(1, -1), slice(None, -2), slice(2, None)
        interior[c, c, c] = (
            occ[c, c, c] & occ[lo, c, c] & occ[hi, c, c] & occ[c, lo, c] & occ[c, hi, c] & occ[c, c, lo] & occ[c, c, hi]
        )
    boundary = np.argwhere(occ & ~interior)
    if boundary.shape[0] > max_points:
        boundary = boundary[:: int(np.ceil(boundary.shape[0] / max_points))]
    pts = (origin + boundary * spacing).astype(np.float32)
    rec.log(Paths.GRID_OCCUPIED, rr.Points3D(pts, radii=0.35 * float(spacing.min()), colors=(150, 110, 80)),
            static=True, strict=True)
    size = (np.asarray(occ.shape) - 1) * spacing
    rec.log(Paths.GRID_BOUNDS, rr.Boxes3D(mins=[origin], sizes=[size], colors=(150, 150, 150)),
            static=True, strict=True)


#: stage -> logger(rec, ref, context)
LOGGERS = {
    "part": lambda rec, ref, ctx: log_part(rec, ref),
    "grid": lambda rec, ref, ctx: log_grid(rec, ref),
}
