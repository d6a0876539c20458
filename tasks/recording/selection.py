"""Recording of the selection methods: the steps, the coverage, the traces, the chosen poses."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import rerun as rr

from rerun_blueprints.paths import METHODS, Paths, Timelines
from tasks import store
from tasks._io import load_measurable
from tasks.recording._common import (
    Ref, _DEFAULT_FOV_DEG, _DEFAULT_RESOLUTION, _POSE_COLOR, _UNMEASURABLE_COLOR, _colormap, _decimate,
    _pinhole_from_fov, _point_radius, _scan_distance, _send_poses, _send_series, _soup,
)
from tasks.recording.context import Context

_UNCOVERED_COLOR = (230, 40, 40)
_ADDED_COLOR = (255, 200, 0)
#: selection traces indexed by selection step (others get the method's iteration timeline)
_STEP_TRACES = frozenset({"area_added", "missing_area"})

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


def _log_selection(rec: rr.RecordingStream, ref: Ref, ctx: Context) -> None:
    part, vis = ctx.get("part"), ctx.get("visibility")
    if part is not None and vis is not None:
        log_selection(rec, part, vis, ref, ref["stage"].removeprefix("select_"), poses=ctx.get("poses"),
                      fov_deg=ctx.fov_deg())


#: stage -> logger(rec, ref, context)
LOGGERS = {f"select_{m}": _log_selection for m in METHODS}
