"""What the recording draws of a large part: meshes and point sets bounded by a display budget.

A per-face coloured mesh is logged as a triangle soup (three vertices per face, so that
colours stay per face): on a 4.7 M-face part that is 14 M vertices per mesh, logged
once per selection method.  Above `DISPLAY_FACES` faces the loggers draw instead a
vertex-clustered copy of the part (`display_mesh`) and above `DISPLAY_POINTS` points
every k-th point (`display_points`), so a recording segment's memory is bounded
whatever the part's size.  Below the budgets the input is drawn as it is, so small
parts' recordings do not change.  Only the drawing is reduced: histograms and counts
are computed from every face.

Pure numpy; deterministic (same input, same output bytes).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

__all__ = ["DISPLAY_FACES", "DISPLAY_POINTS", "display_mesh", "display_points"]

#: faces drawn per whole-part mesh (coverage, measurable, each method's times seen); above it the
#: mesh is vertex-clustered: 1 M faces is 3 M soup vertices, about 80 MB of positions, normals and colours
DISPLAY_FACES = 1_000_000
#: points drawn per point entity that holds one point per face (e.g. the faces added per selection step)
DISPLAY_POINTS = 1_000_000

#: guess of the cell size: a surface of area A cut by cubes of side h holds up to about 1.5 A / h^2
#: vertices (a sphere's mean |nx| + |ny| + |nz|; fewer on flat CAD faces), twice as many faces
_FACES_PER_AREA_CELL = 2.5
#: a guess that overshoots is made coarser by at least this factor (and by the square root of the overshoot)
_MIN_GROWTH = 1.03
#: at most this many grid cells per axis (so a cell's key fits in an int64)
_MAX_CELLS_AXIS = 1 << 20
#: faces per block when summing the surface area (bounds the temporary (block, 3, 3) array)
_AREA_BLOCK = 1 << 18


def _check(vertices: np.ndarray, faces: np.ndarray, values: np.ndarray, max_faces: int, prefer: str) -> None:
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must be (n, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must be (f, 3) integer, got {faces.shape} {faces.dtype}")
    if values.ndim not in (1, 2) or values.shape[0] != faces.shape[0]:
        raise ValueError(f"face_values must be (f,) or (f, k) with f = {faces.shape[0]}, got {values.shape}")
    if int(max_faces) < 1:
        raise ValueError(f"max_faces must be at least 1, got {max_faces}")
    if prefer not in ("min", "first"):
        raise ValueError(f"prefer must be 'min' or 'first', got {prefer!r}")
    if faces.size and (faces.min() < 0 or faces.max() >= vertices.shape[0]):
        raise ValueError(f"faces index vertices outside [0, {vertices.shape[0]})")


def _surface_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Total area (mm^2) of the faces, summed by blocks."""
    total = 0.0
    for start in range(0, faces.shape[0], _AREA_BLOCK):
        tri = vertices[faces[start : start + _AREA_BLOCK]]  # (b, 3, 3)
        total += 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    return total


def _cluster(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, cell_mm: float) -> tuple[np.ndarray, int]:
    """Grid cell of each point as a compact cluster id (n,) (increasing with the cell key), and the count."""
    dims = np.floor((hi - lo) / cell_mm).astype(np.int64) + 1  # cells per axis
    key = np.zeros(points.shape[0], dtype=np.int64)
    for axis in range(3):  # one axis at a time: no (n, 3) temporary
        q = np.floor((points[:, axis] - lo[axis]) / cell_mm).astype(np.int64)
        np.clip(q, 0, dims[axis] - 1, out=q)
        key *= dims[axis]
        key += q
    del q
    cells, cluster = np.unique(key, return_inverse=True)
    return cluster.reshape(-1).astype(np.int32 if cells.size < (1 << 31) else np.int64), int(cells.size)


def _triplet_key(tri: np.ndarray, clusters: int) -> list[np.ndarray]:
    """Sort keys (last = primary, as `np.lexsort` takes them) naming a face's unordered cluster triplet."""
    s = np.sort(tri, axis=1)
    if clusters < (1 << 21):  # three ids below 2^21 fit one int64
        c = np.int64(clusters)
        return [(s[:, 0] * c + s[:, 1]) * c + s[:, 2]]
    return [s[:, 2], s[:, 1], s[:, 0]]


def _collapse(tri: np.ndarray, clusters: int) -> tuple[np.ndarray, np.ndarray]:
    """The distinct non-degenerate cluster triplets, each kept once as its lowest-index face.

    Returns
    -------
    kept_index : (k,) int64, increasing indices into ``tri`` of the faces kept
    target : (f,) int64, the kept face (position in ``kept_index``) on each face's triplet, -1 if degenerate
    """
    f = tri.shape[0]
    target = np.full(f, -1, dtype=np.int64)
    proper = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    keep_index = np.flatnonzero(proper)
    if keep_index.size == 0:
        return keep_index, target
    group_keys = _triplet_key(tri[keep_index], clusters)
    # stable: within a triplet, faces stay in index order
    order = np.argsort(group_keys[0], kind="stable") if len(group_keys) == 1 else np.lexsort(group_keys)
    # a triplet's run starts where any of its keys changes
    starts = np.zeros(order.size, dtype=bool)
    starts[0] = True
    for k in group_keys:
        ks = k[order]
        starts[1:] |= ks[1:] != ks[:-1]
    first = keep_index[order[starts]]  # lowest face of each triplet, triplets in key order
    position = np.empty(first.size, dtype=np.int64)
    position[np.argsort(first, kind="stable")] = np.arange(first.size, dtype=np.int64)
    target[keep_index[order]] = position[np.cumsum(starts) - 1]
    return np.sort(first), target


def _face_order(values: np.ndarray, prefer: str) -> np.ndarray:
    """Faces (f,) int64 from most to least preferred as representatives: by value (columns
    lexicographic, first primary) then index for ``"min"``; by index for ``"first"``."""
    f = values.shape[0]
    if prefer == "first":
        return np.arange(f, dtype=np.int64)
    cols = values.reshape(f, -1)
    return np.lexsort([cols[:, j] for j in range(cols.shape[1] - 1, -1, -1)]).astype(np.int64)  # stable


def _representatives(tri: np.ndarray, kept_tri: np.ndarray, target: np.ndarray, clusters: int,
                     order: np.ndarray) -> np.ndarray:
    """The original face (k,) whose value each kept face shows: the most preferred of the faces mapped to it.

    A face on a kept triplet maps to that kept face; a degenerate one (dropped) to the
    lowest kept face touching one of its cells; a face whose cells are all undrawn to none.
    ``target`` (from `_collapse`) is overwritten.
    """
    f, k = order.size, kept_tri.shape[0]
    anchor = np.full(clusters, k, dtype=np.int64)  # (clusters,) lowest kept face on each cell
    for corner in range(3):
        np.minimum.at(anchor, kept_tri[:, corner], np.arange(k, dtype=np.int64))
    dropped = np.flatnonzero(target < 0)
    nearest = anchor[tri[dropped, 0]]
    for corner in (1, 2):
        np.minimum(nearest, anchor[tri[dropped, corner]], out=nearest)
    target[dropped] = nearest  # k: no kept face (a slot of its own below)
    del dropped, nearest
    rank = np.empty(f, dtype=np.int64)
    rank[order] = np.arange(f, dtype=np.int64)
    best = np.full(k + 1, f, dtype=np.int64)  # (k + 1,) best rank of a face mapped to each kept face
    np.minimum.at(best, target, rank)
    return order[best[:k]]


def _cell_guess(points: np.ndarray, area_mm2: float, max_faces: int) -> float:
    """First cell side (mm) tried: about ``max_faces`` faces on a surface of that area."""
    extent = float(np.ptp(points, axis=0).max()) if points.size else 0.0
    cell_mm = np.sqrt(_FACES_PER_AREA_CELL * area_mm2 / max_faces) if area_mm2 > 0 else extent / np.cbrt(max_faces)
    return max(float(cell_mm), extent / _MAX_CELLS_AXIS, np.finfo(np.float64).tiny)


def display_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    face_values: np.ndarray,
    *,
    max_faces: int,
    prefer: Literal["min", "first"] = "min",
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A copy of a mesh with at most ``max_faces`` faces, for drawing, by uniform vertex clustering.

    With f <= max_faces the input is returned as it is.  Otherwise the vertices are
    merged per cell of a uniform grid (cell side first guessed from the surface area
    so that about ``max_faces`` faces remain, then made coarser until no more than
    ``max_faces`` do), each face becomes the triplet of its vertices' cells, faces
    with a repeated cell are dropped, and faces on the same cells (whatever their
    order or orientation) are kept once, with the orientation of the lowest-index
    one.  A merged vertex sits at the mean of its cell's vertices.

    Every original face is mapped to one kept face: the one on its triplet, or for a
    dropped (degenerate) face the lowest kept face on one of its cells.  Each kept
    face shows the value of one of the faces mapped to it, its representative: with
    ``prefer="min"`` the one of least value (lexicographic over the columns of
    (f, k) values), ties to the lowest index; with ``prefer="first"`` the lowest
    index.  The minimum is the display's choice for counts: an uncovered or
    unmeasurable face, however small, wins the kept face it maps to, so the spot
    stays visible however coarse the display (a drawn face then stands for the
    least-seen part of its patch, not its average).

    Parameters
    ----------
    vertices : (n, 3) float, mm
    faces : (f, 3) int, indices into ``vertices``
    face_values : (f,) or (f, k), any sortable dtype
    max_faces : int >= 1
    prefer : how a kept face's representative is chosen ("min" or "first")

    Returns
    -------
    vertices : (n', 3) float64, mm (the input array when f <= max_faces)
    faces : (f', 3) int64, f' <= max_faces (the input array when f <= max_faces)
    values : (f',) or (f', k), ``face_values[face_map]``
    face_map : (f',) int64, the original face whose value each face shows (``arange(f)`` when unchanged)

    Memory is O(n + f): at its peak about 65 bytes per face beside the inputs (5.2 M
    faces: 0.34 GB); time O(f log f) per grid tried (5.2 M faces to 1 M: about 3 s).
    """
    vertices, faces, values = np.asarray(vertices), np.asarray(faces), np.asarray(face_values)
    _check(vertices, faces, values, max_faces, prefer)
    f = faces.shape[0]
    if f <= max_faces:
        return vertices, faces, values, np.arange(f, dtype=np.int64)
    v = vertices.astype(np.float64, copy=False)
    used = np.zeros(v.shape[0], dtype=bool)
    used[faces] = True  # vertices some face uses
    small = v.shape[0] < (1 << 31)
    renumber = (np.cumsum(used, dtype=np.int64) - 1).astype(np.int32 if small else np.int64)
    local = renumber[faces]  # (f, 3) faces over ``points``
    del renumber
    points = v[used]
    lo, hi = points.min(axis=0), points.max(axis=0)
    cell_mm = _cell_guess(points, _surface_area(v, faces), max_faces)
    while True:
        cluster, clusters = _cluster(points, lo, hi, cell_mm)
        tri = cluster[local]  # (f, 3) cluster triplets
        kept_index, target = _collapse(tri, clusters)
        if kept_index.size <= max_faces:
            break
        cell_mm *= max(_MIN_GROWTH, 1.02 * np.sqrt(kept_index.size / max_faces))
        del cluster, tri, kept_index, target  # before the next grid's
    del local
    kept_tri = tri[kept_index]
    drawn, new_faces = np.unique(kept_tri, return_inverse=True)  # the cells drawn, renumbered
    weight = np.bincount(cluster, minlength=clusters).astype(np.float64)
    sums = np.stack([np.bincount(cluster, weights=points[:, a], minlength=clusters) for a in range(3)], axis=1)
    new_vertices = sums[drawn] / weight[drawn, None]
    del points, cluster
    face_map = _representatives(tri, kept_tri, target, clusters, _face_order(values, prefer))
    return new_vertices, new_faces.reshape(-1, 3).astype(np.int64), values[face_map], face_map


def display_points(lengths: np.ndarray, *, max_points: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Every k-th point of a batch partitioned in rows, so that at most ``max_points`` remain.

    Parameters
    ----------
    lengths : (r,) int, points per row (e.g. faces added per selection step), in order
    max_points : int >= 1

    Returns
    -------
    index : (m,) int64, positions kept in the concatenated points (every k-th from 0), m <= max_points
    kept_lengths : (r,) int64, points kept per row
    stride : int, k (1: all kept)
    """
    lengths = np.asarray(lengths, dtype=np.int64)
    if lengths.ndim != 1 or (lengths < 0).any():
        raise ValueError("lengths must be (r,) non-negative")
    if int(max_points) < 1:
        raise ValueError(f"max_points must be at least 1, got {max_points}")
    total = int(lengths.sum())
    stride = max(1, -(-total // int(max_points)))
    index = np.arange(0, total, stride, dtype=np.int64)
    row = np.searchsorted(np.cumsum(lengths), index, side="right")
    return index, np.bincount(row, minlength=lengths.size).astype(np.int64), stride
