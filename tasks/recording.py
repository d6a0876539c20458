"""The run's Rerun recording: the loggers of every stage, and ``recording.rrd``.

Every ``log_<stage>(rec, ...)`` function reads its artifacts (references, never
arrays passed between tasks), logs them to an explicit `rerun.RecordingStream`
under the hierarchy of `rerun_blueprints.paths.Paths`, and returns nothing.
Bulk data goes as columns (`rerun.send_columns`), styling is logged once as
static.  Each stage's entities go to a segment of their own when the stage
finishes (`tasks.segments`); `record_run` assembles ``recording.rrd`` from
them with the default blueprint of `rerun_blueprints.plan`.

Sizes (bunny, 45k faces): face sets added per selection step are centroid
points, not meshes; coverage and diagnosis meshes are logged once; masks are
u8 segmentation images, which the .rrd's compression shrinks about 30-fold;
long solver traces are decimated to a min/max envelope.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import rerun as rr
from prefect import task
from prefect.cache_policies import NO_CACHE

from rerun_blueprints.paths import METHODS, Paths, Timelines
from rerun_blueprints.plan import APP_ID
from tasks import store
from tasks._io import load_measurable
from viewplan.constants import DIAGNOSIS_SLUGS, REASON_COLLISION, REASON_INSIDE, REASON_OCCLUDED, REASON_VALID

__all__ = [
    "Paths",
    "Timelines",
    "REJECTION_SLUGS",
    "DIAGNOSIS_SLUGS",
    "log_part",
    "log_samples",
    "log_seeds",
    "log_validity",
    "log_candidates",
    "log_measurable",
    "log_selection",
    "log_grid",
    "log_distances",
    "log_tour",
    "log_tour_path",
    "log_tour_trace",
    "log_masks",
    "log_diagnosis",
    "log_meta",
    "META_SUMMARY",
    "record_run",
    "record_run_task",
]

Ref = Mapping[str, Any]

#: rejection code -> entity name under ``world/candidates/rejected``
REJECTION_SLUGS = {REASON_COLLISION: "collision", REASON_INSIDE: "inside", REASON_OCCLUDED: "occluded"}
_REJECTION_COLORS = {REASON_COLLISION: (220, 50, 40), REASON_INSIDE: (150, 60, 200), REASON_OCCLUDED: (240, 150, 30)}
_VALID_COLOR = (40, 170, 80)

#: diagnosis code (`viewplan.constants.DIAGNOSIS_*`) -> colour of its layer
_DIAGNOSIS_COLORS = {
    0: (205, 205, 205),
    1: (60, 110, 220),
    2: (40, 190, 200),
    3: (210, 60, 190),
    4: (245, 150, 30),
    5: (220, 40, 40),
}

_PART_COLOR = (185, 185, 190)
_UNMEASURABLE_COLOR = (70, 70, 70)
_UNCOVERED_COLOR = (230, 40, 40)
_ADDED_COLOR = (255, 200, 0)
_POSE_COLOR = (30, 140, 255)
_TOUR_COLOR = (255, 120, 0)
_MASK_COLOR = (40, 220, 90, 200)

#: selection traces indexed by selection step (others get the method's iteration timeline)
_STEP_TRACES = frozenset({"area_added", "missing_area"})
#: a longer trace is decimated to a min/max envelope of about this many points
_MAX_TRACE_POINTS = 20_000
#: the distance-matrix image is block-averaged down to at most this many pixels a side
_MAX_MATRIX_PIXELS = 512
#: default camera field of view (study), degrees, when no artifact states it
_DEFAULT_FOV_DEG = (120.0, 120.0)
_DEFAULT_RESOLUTION = (512, 512)

# viridis at 9 evenly spaced stops (matplotlib's values, rounded)
_VIRIDIS = np.array(
    [
        (68, 1, 84), (71, 44, 122), (59, 81, 139), (44, 113, 142), (33, 144, 141),
        (39, 173, 129), (92, 200, 99), (170, 220, 50), (253, 231, 37),
    ],
    dtype=np.float64,
)


# ---------------------------------------------------------------- helpers


def _colormap(t: np.ndarray) -> np.ndarray:
    """Viridis colours (n, 3) uint8 of values ``t`` in [0, 1] (NaN -> black)."""
    t = np.asarray(t, dtype=np.float64)
    bad = ~np.isfinite(t)
    x = np.clip(np.nan_to_num(t), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    lo = np.minimum(np.floor(x).astype(np.int64), len(_VIRIDIS) - 2)
    w = (x - lo)[..., None]
    rgb = _VIRIDIS[lo] * (1.0 - w) + _VIRIDIS[lo + 1] * w
    rgb[bad] = 0.0
    return np.round(rgb).astype(np.uint8)


def _quaternions_xyzw(rot: np.ndarray) -> np.ndarray:
    """Unit quaternions (n, 4) in rerun's (x, y, z, w) order of rotation matrices (n, 3, 3)."""
    r = np.asarray(rot, dtype=np.float64).reshape(-1, 3, 3)
    m00, m11, m22 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    q = np.empty((r.shape[0], 4))
    # Shepperd: take the largest of w, x, y, z as the pivot
    trace = m00 + m11 + m22
    pivots = np.stack([trace, m00, m11, m22], axis=1).argmax(axis=1)
    for k in range(4):
        sel = pivots == k
        if not sel.any():
            continue
        s = r[sel]
        if k == 0:
            t = np.sqrt(1.0 + trace[sel]) * 2.0
            q[sel] = np.stack([(s[:, 2, 1] - s[:, 1, 2]) / t, (s[:, 0, 2] - s[:, 2, 0]) / t,
                               (s[:, 1, 0] - s[:, 0, 1]) / t, 0.25 * t], axis=1)
        elif k == 1:
            t = np.sqrt(1.0 + s[:, 0, 0] - s[:, 1, 1] - s[:, 2, 2]) * 2.0
            q[sel] = np.stack([0.25 * t, (s[:, 0, 1] + s[:, 1, 0]) / t, (s[:, 0, 2] + s[:, 2, 0]) / t,
                               (s[:, 2, 1] - s[:, 1, 2]) / t], axis=1)
        elif k == 2:
            t = np.sqrt(1.0 + s[:, 1, 1] - s[:, 0, 0] - s[:, 2, 2]) * 2.0
            q[sel] = np.stack([(s[:, 0, 1] + s[:, 1, 0]) / t, 0.25 * t, (s[:, 1, 2] + s[:, 2, 1]) / t,
                               (s[:, 0, 2] - s[:, 2, 0]) / t], axis=1)
        else:
            t = np.sqrt(1.0 + s[:, 2, 2] - s[:, 0, 0] - s[:, 1, 1]) * 2.0
            q[sel] = np.stack([(s[:, 0, 2] + s[:, 2, 0]) / t, (s[:, 1, 2] + s[:, 2, 1]) / t, 0.25 * t,
                               (s[:, 1, 0] - s[:, 0, 1]) / t], axis=1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _soup(
    vertices: np.ndarray, faces: np.ndarray, face_index: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Triangle-soup positions (3m, 3) float32 and flat normals (3m, 3) of the chosen faces.

    Rerun colours meshes per vertex; one vertex per face corner makes the
    colours per face.
    """
    tri = np.asarray(vertices, dtype=np.float64)[faces if face_index is None else faces[face_index]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return tri.reshape(-1, 3).astype(np.float32), np.repeat(n, 3, axis=0).astype(np.float32)


def _point_radius(face_area: np.ndarray) -> float:
    """A point radius that reads as "one face": half the side of a mean face."""
    a = float(np.mean(face_area)) if np.size(face_area) else 1.0
    return 0.5 * float(np.sqrt(max(a, 1e-12)))


def _decimate(values: np.ndarray, max_points: int = _MAX_TRACE_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Indices and values of a long series reduced to its per-bucket min and max.

    The envelope keeps every spike a plot would show; short series are returned whole.
    """
    values = np.asarray(values, dtype=np.float64)
    n = values.size
    index = np.arange(n, dtype=np.int64)
    if n <= max_points:
        return index, values
    buckets = max(1, max_points // 2)
    edges = np.linspace(0, n, buckets + 1).astype(np.int64)
    keep = [0, n - 1]
    for a, b in zip(edges[:-1], edges[1:]):
        if b > a:
            seg = values[a:b]
            finite = np.isfinite(seg)
            if finite.any():
                idx = np.flatnonzero(finite)
                keep += [a + idx[np.argmin(seg[idx])], a + idx[np.argmax(seg[idx])]]
    keep = np.unique(np.asarray(keep, dtype=np.int64))
    return keep, values[keep]


def _send_series(rec: rr.RecordingStream, path: str, timeline: str, steps: np.ndarray, values: np.ndarray,
                 *, name: str, color: Sequence[int] | None = None) -> None:
    rec.log(path, rr.SeriesLines(names=name, colors=color), static=True, strict=True)
    rec.send_columns(
        path,
        indexes=[rr.TimeColumn(timeline, sequence=np.asarray(steps, dtype=np.int64))],
        columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
        strict=True,
    )


def _attrs(ref: Ref) -> dict:
    return store.read_attrs(ref).get("attrs", {})


def _lineage_params(ref: Ref) -> dict:
    return store.read_attrs(ref).get("lineage", {}).get("params", {})


def _scan_distance(poses: Ref | None, default: float = 20.0) -> float:
    if poses is None:
        return default
    return float(_lineage_params(poses).get("scan_distance_mm", default))


def _pinhole(fx: float, fy: float, cx: float, cy: float, width: int, height: int, plane_mm: float,
             color: Sequence[int]) -> rr.Pinhole:
    return rr.Pinhole(
        focal_length=[float(fx), float(fy)],
        principal_point=[float(cx), float(cy)],
        width=int(width),
        height=int(height),
        image_plane_distance=float(plane_mm),
        camera_xyz=rr.ViewCoordinates.RDF,
        color=color,
        line_width=1.0,
    )


def _pinhole_from_fov(fov_deg: Sequence[float], resolution: Sequence[int], plane_mm: float,
                      color: Sequence[int]) -> rr.Pinhole:
    w, h = int(resolution[0]), int(resolution[1])
    fx = 0.5 * w / np.tan(np.radians(fov_deg[0]) / 2.0)
    fy = 0.5 * h / np.tan(np.radians(fov_deg[1]) / 2.0)
    return _pinhole(fx, fy, w / 2.0, h / 2.0, w, h, plane_mm, color)


def _send_poses(rec: rr.RecordingStream, path: str, timeline: str, poses: np.ndarray) -> None:
    """A Transform3D per step (camera to parent) from (n, 4, 4) poses."""
    rec.send_columns(
        path,
        indexes=[rr.TimeColumn(timeline, sequence=np.arange(len(poses), dtype=np.int64))],
        columns=rr.Transform3D.columns(
            translation=poses[:, :3, 3].astype(np.float32),
            quaternion=_quaternions_xyzw(poses[:, :3, :3]).astype(np.float32),
        ),
        strict=True,
    )


# ---------------------------------------------------------------- stages


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (v, 3) float32."""
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 * area
    vn = np.zeros_like(vertices, dtype=np.float64)
    for corner in range(3):
        np.add.at(vn, faces[:, corner], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
    return vn.astype(np.float32)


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


def log_samples(rec: rr.RecordingStream, samples: Ref, part: Ref | None = None) -> None:
    """The surface samples as static points at ``world/samples``.

    Parameters
    ----------
    rec : the run's recording stream
    samples : the ``samples`` artifact (``points`` (n, 3) mm)
    part : the ``part`` artifact (sizes the points; default radius 0.5 mm)
    """
    radius = _point_radius(store.read_artifact(part, ["face_area"])["face_area"]) if part is not None else 0.5
    pts = store.read_artifact(samples, ["points"])["points"]
    rec.log(Paths.SAMPLES, rr.Points3D(pts.astype(np.float32), radii=0.3 * radius, colors=(120, 120, 255)),
            static=True, strict=True)


def log_seeds(rec: rr.RecordingStream, part: Ref, seeds: Ref) -> None:
    """The points the candidates look at (seed points, else the seed faces' centroids) at ``world/seeds``.

    Parameters
    ----------
    rec : the run's recording stream
    part : the ``part`` artifact
    seeds : the ``seeds`` artifact (``seed_index`` (s,) face indices)
    """
    a = store.read_artifact(part, ["face_centroid", "face_area"])
    radius = _point_radius(a["face_area"])
    names = set(store.array_names(seeds))
    s = store.read_artifact(seeds, ["seed_index", "seed_point"] if "seed_point" in names else ["seed_index"])
    points = s["seed_point"] if "seed_point" in s else a["face_centroid"][s["seed_index"]]
    rec.log(Paths.SEEDS, rr.Points3D(np.asarray(points, dtype=np.float32), radii=0.5 * radius,
                                     colors=(255, 255, 255)), static=True, strict=True)


def log_validity(rec: rr.RecordingStream, poses: Ref, validity: Ref, *, arrow_mm: float | None = None) -> None:
    """Every candidate pose as an arrow, one entity per validity reason.

    A pose is an arrow from the camera origin along its optical axis (+Z).
    Valid poses go to ``world/candidates/valid``; each rejection reason has its
    own entity ``world/candidates/rejected/<slug>`` (`REJECTION_SLUGS`), so it
    can be shown or hidden alone.

    Parameters
    ----------
    rec : the run's recording stream
    poses, validity : artifact references (``poses`` (s, 4, 4), ``reason`` (s,) uint8)
    arrow_mm : arrow length, default a quarter of the scanning distance
    """
    pose = store.read_artifact(poses, ["poses"])["poses"]
    reason = store.read_artifact(validity, ["reason"])["reason"]
    length = float(arrow_mm) if arrow_mm is not None else 0.25 * _scan_distance(poses)
    origins = pose[:, :3, 3].astype(np.float32)
    vectors = (pose[:, :3, 2] * length).astype(np.float32)
    width = 0.04 * length
    for code in np.unique(reason):
        code = int(code)
        sel = reason == code
        if code == REASON_VALID:
            path, color = Paths.CANDIDATES_VALID, _VALID_COLOR
        else:
            path = Paths.rejected(REJECTION_SLUGS.get(code, f"reason_{code}"))
            color = _REJECTION_COLORS.get(code, (128, 128, 128))
        rec.log(path, rr.Arrows3D(origins=origins[sel], vectors=vectors[sel], colors=color, radii=width),
                static=True, strict=True)


def log_candidates(
    rec: rr.RecordingStream,
    part: Ref,
    samples: Ref | None,
    seeds: Ref,
    poses: Ref,
    validity: Ref,
    *,
    arrow_mm: float | None = None,
) -> None:
    """Surface samples, seed points and every candidate pose, coloured by validity
    (`log_samples`, `log_seeds`, `log_validity`; ``samples`` may be None)."""
    if samples is not None:
        log_samples(rec, samples, part)
    log_seeds(rec, part, seeds)
    log_validity(rec, poses, validity, arrow_mm=arrow_mm)


def log_measurable(rec: rr.RecordingStream, part: Ref, visibility: Ref) -> None:
    """Which faces some valid viewpoint measures: a static mesh at ``world/measurable``
    (measurable light green, never measurable dark grey).

    Parameters
    ----------
    rec : the run's recording stream
    part : the ``part`` artifact
    visibility : the ``visibility`` artifact (``measurable_face`` (f,) bool, else from the matrix)
    """
    p = store.read_artifact(part, ["vertices", "faces"])
    measurable = np.asarray(store.read_artifact(visibility, ["measurable_face"])["measurable_face"], dtype=bool)
    colors = np.where(measurable[:, None], np.array([(150, 215, 150)]), np.array([_UNMEASURABLE_COLOR])).astype(np.uint8)
    pos, nrm = _soup(p["vertices"], p["faces"])
    rec.log(Paths.MEASURABLE, rr.Mesh3D(vertex_positions=pos, vertex_normals=nrm,
                                        vertex_colors=np.repeat(colors, 3, axis=0)), static=True, strict=True)


def _measurable(visibility: Ref) -> tuple[np.ndarray, np.ndarray, int]:
    """The measurability matrix's CSC ``indptr``, ``indices`` and its number of faces."""
    m = load_measurable(visibility)
    return np.asarray(m.indptr, dtype=np.int64), np.asarray(m.indices, dtype=np.int64), int(m.shape[0])


def _selection_faces(indptr: np.ndarray, indices: np.ndarray, faces: int,
                     selected: np.ndarray) -> list[np.ndarray]:
    """Faces each selected column adds, in selection order."""
    covered = np.zeros(faces, dtype=bool)
    added = []
    for j in np.asarray(selected, dtype=np.int64):
        col = indices[indptr[j] : indptr[j + 1]]
        new = col[~covered[col]]
        covered[new] = True
        added.append(new)
    return added


def log_selection(
    rec: rr.RecordingStream,
    part: Ref,
    visibility: Ref,
    selection: Ref,
    name: str = "greedy",
    *,
    poses: Ref | None = None,
    fov_deg: Sequence[float] = _DEFAULT_FOV_DEG,
) -> None:
    """One selection method on the ``selection_step`` timeline, its coverage and traces.

    At step i: the chosen pose (arrow at ``world/selected/<name>/poses`` and a
    camera frustum at ``world/selected/<name>/camera``) and the centroids of
    the faces it adds (``world/selected/<name>/faces_added``).  Static: the
    faces coloured by times seen (``world/coverage/<name>``: unmeasurable dark
    grey, measurable but uncovered red, then viridis by count) and the
    histogram ``plots/<name>/times_seen``.  Every 1-D ``trace_*`` array is a
    series ``plots/<name>/<trace>``: ``area_added`` and ``missing_area`` on
    ``selection_step``, others (per iteration or evaluation) on
    ``<name>_iteration``.

    Parameters
    ----------
    rec : the run's recording stream
    part, visibility, selection : artifact references
    name : method name, used in entity paths (``greedy``, ``pso``, ``sa``, ``exact``)
    poses : the ``poses`` artifact; without it no pose or frustum is logged
    fov_deg : horizontal and vertical field of view of the frustum, degrees
    """
    p = store.read_artifact(part, ["vertices", "faces", "face_centroid", "face_area"])
    s = store.read_artifact(selection)
    selected = np.asarray(s["selected_index"], dtype=np.int64)
    k = selected.size
    steps = np.arange(k, dtype=np.int64)
    indptr, indices, f = _measurable(visibility)
    added = _selection_faces(indptr, indices, f, selected)
    radius = _point_radius(p["face_area"])

    # faces added per step, as centroid points
    path = Paths.faces_added(name)
    rec.log(path, rr.Points3D.from_fields(colors=_ADDED_COLOR, radii=radius), static=True, strict=True)
    if k:
        lengths = np.array([a.size for a in added], dtype=np.int64)
        faces = np.concatenate(added) if lengths.sum() else np.zeros(0, dtype=np.int64)
        rec.send_columns(
            path,
            indexes=[rr.TimeColumn(Timelines.SELECTION_STEP, sequence=steps)],
            columns=rr.Points3D.columns(positions=p["face_centroid"][faces].astype(np.float32)).partition(lengths),
            strict=True,
        )

    # the chosen pose of each step
    if poses is not None and k:
        candidate = store.read_artifact(visibility, ["viewpoint_candidate"])["viewpoint_candidate"][selected]
        pose = store.read_artifact(poses, ["poses"])["poses"][candidate]
        scan = _scan_distance(poses)
        length = 0.25 * scan
        rec.log(Paths.selected_poses(name), rr.Arrows3D.from_fields(colors=_POSE_COLOR, radii=0.05 * length),
                static=True, strict=True)
        rec.send_columns(
            Paths.selected_poses(name),
            indexes=[rr.TimeColumn(Timelines.SELECTION_STEP, sequence=steps)],
            columns=rr.Arrows3D.columns(
                origins=pose[:, :3, 3].astype(np.float32), vectors=(pose[:, :3, 2] * length).astype(np.float32)
            ),
            strict=True,
        )
        _send_poses(rec, Paths.selected_camera(name), Timelines.SELECTION_STEP, pose)
        rec.log(Paths.selected_image(name), _pinhole_from_fov(fov_deg, _DEFAULT_RESOLUTION, scan, _POSE_COLOR),
                static=True, strict=True)

    # faces coloured by times seen
    counts = np.asarray(s["coverage_count"], dtype=np.int64) if "coverage_count" in s else None
    if counts is None:
        counts = np.zeros(f, dtype=np.int64)
        for j in selected:
            counts[indices[indptr[j] : indptr[j + 1]]] += 1
    measurable = np.zeros(f, dtype=bool)
    measurable[indices] = True
    top = max(1, int(counts.max(initial=0)))
    colors = _colormap((counts - 1) / max(1, top - 1)) if top > 1 else np.tile(_colormap(np.ones(1)), (counts.size, 1))
    colors[counts == 0] = _UNCOVERED_COLOR
    colors[~measurable] = _UNMEASURABLE_COLOR
    pos, nrm = _soup(p["vertices"], p["faces"])
    rec.log(
        Paths.coverage(name),
        rr.Mesh3D(vertex_positions=pos, vertex_normals=nrm, vertex_colors=np.repeat(colors, 3, axis=0)),
        static=True,
        strict=True,
    )
    hist = np.bincount(counts[measurable], minlength=top + 1)
    rec.log(Paths.times_seen(name), rr.BarChart(hist.astype(np.int64), abscissa=np.arange(hist.size, dtype=np.int64),
                                                color=(80, 140, 220)), static=True, strict=True)

    # traces
    for key in sorted(s):
        if not key.startswith("trace_") or s[key].ndim != 1:
            continue
        series = key[len("trace_"):]
        values = np.asarray(s[key], dtype=np.float64)
        if series in _STEP_TRACES and values.size == k:
            _send_series(rec, Paths.plot(name, series), Timelines.SELECTION_STEP, steps, values, name=series)
        else:
            idx, vals = _decimate(values)
            _send_series(rec, Paths.plot(name, series), Timelines.iteration(name), idx, vals, name=series)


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


def _block_mean(a: np.ndarray, max_pixels: int) -> np.ndarray:
    n0, n1 = a.shape
    f = int(np.ceil(max(n0, n1) / max_pixels))
    if f <= 1:
        return a
    p0, p1 = -(-n0 // f) * f, -(-n1 // f) * f
    pad = np.full((p0, p1), np.nan)
    pad[:n0, :n1] = a
    with np.errstate(invalid="ignore"):
        return np.nanmean(pad.reshape(p0 // f, f, p1 // f, f), axis=(1, 3))


def log_distances(rec: rr.RecordingStream, distances: Ref, *, order: np.ndarray | None = None,
                  max_pixels: int = _MAX_MATRIX_PIXELS) -> None:
    """The distance matrix as a colour-mapped image ``images/distance_matrix``.

    Parameters
    ----------
    rec : the run's recording stream
    distances : the ``distances`` artifact (``matrix`` (n, n) mm)
    order : rows and columns are shown in this order (the tour's, so its legs lie beside the diagonal)
    max_pixels : larger matrices are block-averaged down to this many pixels a side
    """
    d = np.asarray(store.read_artifact(distances, ["matrix"])["matrix"], dtype=np.float64)
    if order is not None:
        order = np.asarray(order, dtype=np.int64)
        d = d[np.ix_(order, order)]
    d = _block_mean(d, max_pixels)
    finite = np.isfinite(d)
    lo, hi = (float(d[finite].min()), float(d[finite].max())) if finite.any() else (0.0, 1.0)
    img = _colormap((d - lo) / (hi - lo) if hi > lo else np.zeros_like(d))
    img[~finite] = 255
    rec.log(Paths.DISTANCE_MATRIX, rr.Image(img, color_model="RGB"), static=True, strict=True)


def _tour_legs(tour_arrays: Mapping[str, np.ndarray]) -> list[np.ndarray] | None:
    """Waypoint legs stored in the tour artifact as CSR (``waypoints``, ``waypoint_indptr``)."""
    wp = tour_arrays.get("waypoints")
    ptr = tour_arrays.get("waypoint_indptr", tour_arrays.get("leg_indptr"))
    if wp is None or ptr is None:
        return None
    return [wp[a:b] for a, b in zip(ptr[:-1], ptr[1:])]


def _mask_intrinsics(masks: Ref, shape: tuple[int, int]) -> dict[str, float]:
    attrs = _attrs(masks)
    intr = attrs.get("intrinsics", attrs)
    h, w = shape
    if int(intr.get("width", w)) != w or int(intr.get("height", h)) != h:
        raise ValueError(f"masks are {w} x {h} but their intrinsics say {intr.get('width')} x {intr.get('height')}")
    out = {"width": float(w), "height": float(h)}
    for key in ("fx", "fy", "cx", "cy"):
        if key not in intr:
            raise KeyError(f"masks artifact {masks.get('path')} states no intrinsic {key!r}")
        out[key] = float(intr[key])
    return out


def _tour_stops(tour_arrays: Mapping[str, np.ndarray], poses: Ref, visibility: Ref, selection: Ref
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per tour stop: order (n,), home mask (n,), candidate id (n,) and pose (n, 4, 4).

    A fixed home (``tour.home_mm``) is the stop past the selection: no camera there.
    """
    order = np.asarray(tour_arrays["order"], dtype=np.int64)
    selected = store.read_artifact(selection, ["selected_index"])["selected_index"]
    home = order >= selected.size
    candidate = store.read_artifact(visibility, ["viewpoint_candidate"])["viewpoint_candidate"][
        selected[np.where(home, 0, order)]
    ]
    pose = store.read_artifact(poses, ["poses"])["poses"][candidate]
    return order, home, candidate, pose


def log_tour_trace(rec: rr.RecordingStream, tour: Ref, *, distances: Ref | None = None) -> None:
    """The tour solver's traces (``plots/tour/<trace>`` on ``tour_iteration``), and the distance
    matrix in tour order when ``distances`` is given (`log_distances`).

    Parameters
    ----------
    rec : the run's recording stream
    tour : the ``tour`` artifact: ``order`` (n,), ``trace_*`` (per iteration)
    distances : the ``distances`` artifact the tour ordered
    """
    t = store.read_artifact(tour)
    for key in sorted(t):
        if key.startswith("trace_") and t[key].ndim == 1:
            idx, vals = _decimate(t[key])
            series = key[len("trace_"):]
            _send_series(rec, Paths.tour_plot(series), Timelines.TOUR_ITERATION, idx, vals, name=series)
    if distances is not None:
        log_distances(rec, distances, order=np.asarray(t["order"], dtype=np.int64))


def log_tour_path(
    rec: rr.RecordingStream,
    tour: Ref,
    poses: Ref,
    visibility: Ref,
    selection: Ref,
    *,
    legs: Sequence[np.ndarray] | None = None,
    fov_deg: Sequence[float] | None = None,
    roll_deg: np.ndarray | None = None,
) -> None:
    """The tour's path, stops, the leg into each stop and the camera moving stop by stop.

    Static: ``world/tour/path`` (one line strip through every waypoint, in tour
    order) and ``world/tour/stops`` (labelled "stop i: viewpoint v").  On
    ``tour_step`` i: the camera ``world/camera`` (Transform3D of stop i), the
    leg arriving at stop i (``world/tour/leg``) and its length
    (``plots/tour/leg_length``).  With ``fov_deg`` a frustum of that field of
    view at ``world/camera/image`` (the masks' own intrinsics come with `log_masks`).

    Parameters
    ----------
    rec : the run's recording stream
    tour : the ``tour`` artifact (``order`` (n,); optionally ``waypoints`` (w, 3) and ``waypoint_indptr``)
    poses, visibility, selection : the artifacts that give the stops' poses
    legs : waypoints (w, 3) of the leg into each stop, in tour order (default: from
        the tour artifact, else straight segments between stops)
    fov_deg : horizontal and vertical field of view of a frustum, degrees (None: no frustum)
    roll_deg : (k,) float, optional, the roll about the optical axis per selected viewpoint
        (selection order) the robot cell takes it with (the ``robot_tour`` artifact's ``roll_deg``)
    """
    t = store.read_artifact(tour)
    order, home, candidate, pose = _tour_stops(t, poses, visibility, selection)
    if roll_deg is not None:
        a = np.radians(np.asarray(roll_deg, dtype=np.float64))[order[~home]]
        rz = np.zeros((a.size, 4, 4))
        rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1] = np.cos(a), -np.sin(a), np.sin(a), np.cos(a)
        rz[:, 2, 2] = rz[:, 3, 3] = 1.0
        pose[~home] = pose[~home] @ rz
    n = order.size
    steps = np.arange(n, dtype=np.int64)
    stops = pose[:, :3, 3]
    scan = _scan_distance(poses)
    if legs is None:
        legs = _tour_legs(t)
    if legs is None:
        legs = [stops[:1]] + [stops[i - 1 : i + 1] for i in range(1, n)]
    legs = [np.asarray(leg, dtype=np.float64).reshape(-1, 3) for leg in legs]
    if len(legs) != n:
        raise ValueError(f"{len(legs)} legs for {n} stops")
    for i in np.flatnonzero(home):
        # the home position is where the leg out of it starts (or where the leg into it ends)
        out_leg = legs[i + 1] if i + 1 < n else np.zeros((0, 3))
        at = out_leg[0] if len(out_leg) else (legs[i][-1] if len(legs[i]) else pose[i, :3, 3])
        pose[i] = np.eye(4)
        pose[i, :3, 3] = at
        candidate[i] = -1
    stops = pose[:, :3, 3]
    path = np.concatenate([leg for leg in legs if leg.size] or [stops])
    width = 0.02 * scan
    rec.log(Paths.TOUR_PATH, rr.LineStrips3D([path.astype(np.float32)], radii=width, colors=_TOUR_COLOR),
            static=True, strict=True)
    labels = [f"stop {i}: viewpoint {int(c)}" for i, c in enumerate(candidate)]
    rec.log(Paths.TOUR_STOPS, rr.Points3D(stops.astype(np.float32), radii=2 * width, colors=_TOUR_COLOR,
                                          labels=labels, show_labels=False), static=True, strict=True)

    # the leg into each stop, and its length
    rec.log(Paths.TOUR_LEG, rr.LineStrips3D.from_fields(colors=(255, 255, 0), radii=2 * width),
            static=True, strict=True)
    strips = [leg.astype(np.float32) if leg.shape[0] >= 2 else np.repeat(stops[i : i + 1], 2, 0).astype(np.float32)
              for i, leg in enumerate(legs)]
    rec.send_columns(
        Paths.TOUR_LEG,
        indexes=[rr.TimeColumn(Timelines.TOUR_STEP, sequence=steps)],
        columns=rr.LineStrips3D.columns(strips=strips),
        strict=True,
    )
    leg_length = np.array([np.linalg.norm(np.diff(leg, axis=0), axis=1).sum() if leg.shape[0] > 1 else 0.0
                           for leg in legs])
    _send_series(rec, Paths.tour_plot("leg_length"), Timelines.TOUR_STEP, steps, leg_length, name="leg length (mm)")

    # the camera, stop by stop
    _send_poses(rec, Paths.CAMERA, Timelines.TOUR_STEP, pose)
    if fov_deg is not None:
        rec.log(Paths.CAMERA_IMAGE, _pinhole_from_fov(fov_deg, _DEFAULT_RESOLUTION, scan, _TOUR_COLOR),
                static=True, strict=True)


def log_masks(rec: rr.RecordingStream, masks: Ref, tour: Ref, selection: Ref, *, poses: Ref | None = None) -> None:
    """Each stop's mask on ``tour_step`` at ``world/camera/image/mask``, with the masks' intrinsics.

    The Pinhole at ``world/camera/image`` takes the masks' intrinsics (image
    plane at the scanning distance); a fixed home stop shows an empty mask.

    Parameters
    ----------
    rec : the run's recording stream
    masks : the ``masks`` artifact, (c, h, w) bool for the camera stops in tour order, intrinsics in its attributes
    tour, selection : the tour the masks follow and the selection it orders
    poses : the ``poses`` artifact (gives the scanning distance; default 20 mm)
    """
    order = np.asarray(store.read_artifact(tour, ["order"])["order"], dtype=np.int64)
    k = store.read_artifact(selection, ["selected_index"])["selected_index"].size
    home = order >= k
    n = order.size
    steps = np.arange(n, dtype=np.int64)
    mk = np.asarray(store.read_artifact(masks, ["masks"])["masks"])
    if mk.shape[0] != n - int(home.sum()):
        raise ValueError(f"{mk.shape[0]} masks for {n - int(home.sum())} camera stops")
    if home.any():
        full = np.zeros((n,) + mk.shape[1:], dtype=mk.dtype)
        full[~home] = mk
        mk = full
    h, w = mk.shape[1:]
    intr = _mask_intrinsics(masks, (h, w))
    rec.log(Paths.CAMERA_IMAGE, _pinhole(intr["fx"], intr["fy"], intr["cx"], intr["cy"], int(intr["width"]),
                                         int(intr["height"]), _scan_distance(poses), _TOUR_COLOR), static=True, strict=True)
    classes = [(0, "background", (0, 0, 0, 0)), (1, "measurable", _MASK_COLOR)]
    rec.log(Paths.CAMERA_MASK, rr.AnnotationContext(classes), static=True, strict=True)
    fmt = rr.components.ImageFormat(width=w, height=h, channel_datatype=rr.ChannelDatatype.U8)
    rec.send_columns(
        Paths.CAMERA_MASK,
        indexes=[rr.TimeColumn(Timelines.TOUR_STEP, sequence=steps)],
        columns=rr.SegmentationImage.columns(
            buffer=[np.ascontiguousarray(mk[i], dtype=np.uint8).tobytes() for i in range(n)],
            format=[fmt] * n,
        ),
        strict=True,
    )


def log_tour(
    rec: rr.RecordingStream,
    tour: Ref,
    poses: Ref,
    visibility: Ref,
    selection: Ref,
    *,
    masks: Ref | None = None,
    distances: Ref | None = None,
    legs: Sequence[np.ndarray] | None = None,
    fov_deg: Sequence[float] = _DEFAULT_FOV_DEG,
) -> None:
    """The whole tour at once: `log_tour_path`, `log_masks` (or a frustum of ``fov_deg``
    without masks) and `log_tour_trace` (with the distance matrix in tour order).

    Parameters
    ----------
    rec : the run's recording stream
    tour, poses, visibility, selection : see `log_tour_path`
    masks : the ``masks`` artifact (see `log_masks`)
    distances : the ``distances`` artifact (``matrix`` (n, n) over the selection)
    legs : waypoints of the leg into each stop, in tour order
    fov_deg : field of view of the frustum when there are no masks
    """
    log_tour_path(rec, tour, poses, visibility, selection, legs=legs, fov_deg=None if masks is not None else fov_deg)
    if masks is not None:
        log_masks(rec, masks, tour, selection, poses=poses)
    log_tour_trace(rec, tour, distances=distances)


def log_diagnosis(rec: rr.RecordingStream, part: Ref, diagnosis: Ref) -> None:
    """Why faces are not covered: one static colour layer per reason, and area per reason.

    ``world/diagnosis/<slug>`` (`DIAGNOSIS_SLUGS`, covered faces in light grey)
    and the bar chart ``plots/diagnosis/area_by_reason`` (mm^2, index = code).

    Parameters
    ----------
    rec : the run's recording stream
    part : the ``part`` artifact
    diagnosis : the ``diagnosis`` artifact, ``reason`` (f,) uint8 per face
    """
    p = store.read_artifact(part, ["vertices", "faces", "face_area"])
    reason = np.asarray(store.read_artifact(diagnosis, ["reason"])["reason"], dtype=np.int64)
    if reason.size != p["faces"].shape[0]:
        raise ValueError(f"diagnosis has {reason.size} reasons for {p['faces'].shape[0]} faces")
    for code in np.unique(reason):
        code = int(code)
        pos, nrm = _soup(p["vertices"], p["faces"], np.flatnonzero(reason == code))
        color = _DIAGNOSIS_COLORS.get(code, (128, 128, 128))
        rec.log(Paths.diagnosis(DIAGNOSIS_SLUGS.get(code, f"reason_{code}")),
                rr.Mesh3D(vertex_positions=pos, vertex_normals=nrm, albedo_factor=color), static=True, strict=True)
    area = np.bincount(reason, weights=p["face_area"], minlength=len(DIAGNOSIS_SLUGS))
    rec.log(Paths.DIAGNOSIS_PLOT, rr.BarChart(area, color=(220, 120, 60)), static=True, strict=True)


# ---------------------------------------------------------------- the run's facts (issue 5: audit)

#: a TextDocument with the run's facts as JSON (`log_meta`); belongs in `Paths` once that file is open again
META_SUMMARY = "meta/summary"
_TIMING_ATTRS = frozenset({"started", "finished", "seconds"})


def _small(value: Any) -> bool:
    if isinstance(value, (bool, int, float, str)) or value is None:
        return True
    return isinstance(value, dict) and all(isinstance(v, (bool, int, float, str)) or v is None for v in value.values())


def log_meta(rec: rr.RecordingStream, refs: Mapping[str, Any]) -> None:
    """The run's facts as a static JSON TextDocument at ``meta/summary``, for `viewplan audit`.

    ``artifacts``: stage -> list of ``{"key", "hash"}`` of every artifact recorded
    (so an audit can tell that the recording was made from exactly the run's
    artifacts); ``counts``: stage -> its artifact's small scalar attributes (no
    timings); ``code_version``.
    """
    artifacts: dict[str, list[dict]] = {}
    counts: dict[str, dict] = {}
    for name in sorted(refs):
        items = refs[name] if isinstance(refs[name], list) else [refs[name]]
        items = [r for r in items if isinstance(r, Mapping) and {"key", "hash", "path"} <= r.keys()]
        if not items:
            continue
        artifacts[name] = [{"key": r["key"], "hash": r["hash"]} for r in items]
        if len(items) == 1:
            attrs = _attrs(items[0])
            counts[name] = {k: v for k, v in sorted(attrs.items()) if k not in _TIMING_ATTRS and not k.endswith("seconds") and _small(v)}
    doc = {"artifacts": artifacts, "counts": counts, "code_version": store.code_version()}
    rec.log(META_SUMMARY, rr.TextDocument(json.dumps(doc, indent=1, sort_keys=True)), static=True, strict=True)


# ---------------------------------------------------------------- the run


def _tour_selection(refs: Mapping[str, Any]) -> tuple[str, Ref] | None:
    """The selection the tour was built from: ``tour_selection``, else the one in the tour's lineage, else greedy."""
    if "tour_selection" in refs:
        ref = refs["tour_selection"]
        return ref["stage"].removeprefix("select_"), ref
    present = [(m, refs[f"select_{m}"]) for m in METHODS if f"select_{m}" in refs]
    inputs = set(store.read_attrs(refs["tour"]).get("lineage", {}).get("inputs", {}).values())
    for m, ref in present:
        if ref["hash"] in inputs:
            return m, ref
    return present[0] if present else None


def _legs_from(value: Any) -> list[np.ndarray] | None:
    """Legs given directly (list of arrays) or as a ``toolpath.json`` path (per stop ``waypoints``)."""
    if value is None:
        return None
    if isinstance(value, dict) and "hash" in value:
        # a ``toolpath`` artifact: leg i goes from stop i to stop i+1 (the last one closes the tour)
        a = store.read_artifact(value, ["waypoints", "waypoint_indptr"])
        ptr = a["waypoint_indptr"]
        legs = [a["waypoints"][ptr[i] : ptr[i + 1]] for i in range(len(ptr) - 1)]
        closed = bool(store.read_attrs(value)["lineage"]["params"].get("closed", False))
        first = legs[-1] if closed and legs else np.zeros((0, 3))
        n = len(legs) if closed else len(legs) + 1
        return [first] + legs[: n - 1]
    if isinstance(value, (str, os.PathLike)):
        doc = json.loads(Path(value).read_text(encoding="utf-8"))
        stops = doc.get("stops", doc if isinstance(doc, list) else [])
        return [np.asarray(s.get("waypoints", []), dtype=np.float64).reshape(-1, 3) for s in stops]
    return [np.asarray(leg, dtype=np.float64) for leg in value]


def record_run(run_dir: str, refs: dict[str, Any], *, app_id: str = APP_ID) -> str:
    """Write the run's recording ``<run_dir>/recording.rrd`` and return its path.

    Assembled from the artifacts' recording segments (`tasks.segments`): each
    stage logged its own when it finished; one that is missing is written now.
    The file is written beside it and renamed into place once complete: a
    reader sees the previous recording or the new one, never half of one.
    Artifacts missing from ``refs`` are skipped.

    Parameters
    ----------
    run_dir : the run folder
    refs : artifact references by stage: ``part``, ``samples``, ``seeds``, ``poses``,
        ``validity``, ``visibility``, ``select_greedy``, ``select_pso``, ``select_sa``,
        ``select_exact``, ``grid``, ``distances``, ``tour``, ``toolpath``, ``masks``,
        ``diagnosis``; optional ``visibility_chunk`` (list; gives the camera's field of
        view), ``tour_selection`` (the selection the tour orders, default: found by
        lineage); ``toolpath`` may also be the legs as a list of (w, 3) arrays, or the
        path of toolpath.json.  Other keys are ignored.
    app_id : Rerun application id (the blueprint's)

    Returns
    -------
    str : path of the recording
    """
    import importlib

    # by name: the segment machinery imports this module (and is no input of any stage's code version)
    return importlib.import_module("tasks.segments").assemble_recording(run_dir, refs, app_id=app_id)


#: the recording as a Prefect task (never cached: it is cheap and its file is the product)
record_run_task = task(name="record", cache_policy=NO_CACHE, persist_result=False)(record_run)
