"""Recording of the selection methods: the steps, the coverage, the traces, the chosen poses."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import rerun as rr

from rerun_blueprints.paths import METHODS, Paths, Timelines
from tasks import store
from tasks._io import load_reduced
import tasks.recording.display as display  # the module: the budgets are read when a logger runs
from tasks.recording._common import (
    Ref, _DEFAULT_FOV_DEG, _DEFAULT_RESOLUTION, _POSE_COLOR, _UNMEASURABLE_COLOR, _colormap, _decimate,
    _display_soup, _log_display_note, _pinhole_from_fov, _point_radius, _scan_distance, _send_poses, _send_series,
)
from tasks.recording.context import Context
from viewplan.coverage.reduction import ReducedProblem

_UNCOVERED_COLOR = (230, 40, 40)
_ADDED_COLOR = (255, 200, 0)
#: selection traces indexed by selection step (others get the method's iteration timeline)
_STEP_TRACES = frozenset({"area_added", "missing_area"})

def _face_units(visibility: Ref, faces: int) -> tuple[np.ndarray, np.ndarray]:
    """``unit_face`` (u,) and ``face_unit`` (f,) of a visibility artifact; both ``arange(f)`` when the
    units are the faces (or the artifact predates coverage samples)."""
    names = set(store.array_names(visibility))
    if {"unit_face", "face_unit"} <= names:
        a = store.read_artifact(visibility, ["unit_face", "face_unit"])
        return np.asarray(a["unit_face"], dtype=np.int64), np.asarray(a["face_unit"], dtype=np.int64)
    identity = np.arange(faces, dtype=np.int64)
    return identity, identity


def _faces_added(red: ReducedProblem, unit_face: np.ndarray, face_unit: np.ndarray,
                 selected: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The faces each selected column adds, in selection order, increasing within a step.

    A face is in a column when one of its units is, or the unit holding its largest
    share is (as `tasks._io.load_column_faces`); it is added at the first step whose
    column holds it.  Walks the element matrix, never the units x viewpoints one.

    Returns
    -------
    faces : (m,) int64, the faces added, step after step
    lengths : (k,) int64, how many each step adds
    """
    k = selected.size
    m = red.matrix
    element_step = np.full(m.shape[0], k, dtype=np.int64)  # (e,) first step covering it, k: never
    for step, j in enumerate(selected):
        col = m.indices[m.indptr[j] : m.indptr[j + 1]]
        new = col[element_step[col] == k]
        element_step[new] = step
    measured = red.face_element >= 0
    unit_step = np.full(red.faces, k, dtype=np.int64)
    unit_step[measured] = element_step[red.face_element[measured]]
    del element_step, measured
    face_step = unit_step[face_unit]  # (f,) by the unit holding its largest share ...
    np.minimum.at(face_step, unit_face, unit_step)  # ... or by any unit on it
    order = np.argsort(face_step, kind="stable")
    added = order[: int(np.count_nonzero(face_step < k))]
    return added, np.bincount(face_step[added], minlength=k).astype(np.int64)


def _face_figures(visibility: Ref, s: dict, red: ReducedProblem, face_unit: np.ndarray,
                  selected: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Times seen (f,) int64 and measurable (f,) bool of every face.

    From the artifacts where they hold them (the selection's ``coverage_count``, the
    visibility's ``measurable_face``), else counted on the element matrix and read
    through ``face_unit`` (the unit holding each face's largest share).
    """
    if "coverage_count" in s:
        counts = np.asarray(s["coverage_count"], dtype=np.int64)
    else:
        m = red.matrix
        columns = [m.indices[m.indptr[j] : m.indptr[j + 1]] for j in selected]
        hits = np.concatenate(columns) if columns else np.zeros(0, dtype=np.int64)
        counts = red.face_counts(np.bincount(hits, minlength=m.shape[0]).astype(np.int64))[face_unit]
    if "measurable_face" in store.array_names(visibility):
        measurable = np.asarray(store.read_artifact(visibility, ["measurable_face"])["measurable_face"], dtype=bool)
    else:
        measurable = (red.face_element >= 0)[face_unit]
    return counts, measurable


def _log_faces_added(rec: rr.RecordingStream, name: str, centroids: np.ndarray, faces: np.ndarray,
                     lengths: np.ndarray, radius: float) -> None:
    """Centroids of the faces each step adds; above `display.DISPLAY_POINTS`, every k-th (said on the entity)."""
    path = Paths.faces_added(name)
    rec.log(path, rr.Points3D.from_fields(colors=_ADDED_COLOR, radii=radius), static=True, strict=True)
    if not lengths.size:
        return
    index, kept_lengths, stride = display.display_points(lengths, max_points=display.DISPLAY_POINTS)
    if stride > 1:
        _log_display_note(rec, path, shown=index.size, total=faces.size,
                          what=f"face centroids (every {stride}th of the faces added, in step order)")
        faces, lengths = faces[index], kept_lengths
    rec.send_columns(
        path,
        indexes=[rr.TimeColumn(Timelines.SELECTION_STEP, sequence=np.arange(lengths.size, dtype=np.int64))],
        columns=rr.Points3D.columns(positions=centroids[faces].astype(np.float32)).partition(lengths),
        strict=True,
    )


def _log_chosen_poses(rec: rr.RecordingStream, name: str, visibility: Ref, poses: Ref, selected: np.ndarray,
                      fov_deg: Sequence[float]) -> None:
    """The pose chosen at each step: an arrow, and a camera frustum."""
    steps = np.arange(selected.size, dtype=np.int64)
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


def _log_times_seen(rec: rr.RecordingStream, name: str, vertices: np.ndarray, faces: np.ndarray,
                    counts: np.ndarray, measurable: np.ndarray) -> None:
    """The faces coloured by times seen (within `display.DISPLAY_FACES`) and the histogram (every face).

    Above the budget a drawn face shows the least seen of its faces, in the order
    measurable but uncovered, unmeasurable, then by count: gaps stay visible.
    """
    # (f, 2): times seen, then unmeasurable (so that (0, measurable) comes first)
    order_values = np.stack([counts, ~measurable], axis=1).astype(np.int32)
    pos, nrm, face_map = _display_soup(vertices, faces, order_values)
    del order_values
    shown_counts, shown_measurable = counts[face_map], measurable[face_map]
    top = max(1, int(counts.max(initial=0)))
    if top > 1:
        colors = _colormap((shown_counts - 1) / max(1, top - 1))
    else:
        colors = np.tile(_colormap(np.ones(1)), (shown_counts.size, 1))
    colors[shown_counts == 0] = _UNCOVERED_COLOR
    colors[~shown_measurable] = _UNMEASURABLE_COLOR
    path = Paths.coverage(name)
    rec.log(path, rr.Mesh3D(vertex_positions=pos, vertex_normals=nrm, vertex_colors=np.repeat(colors, 3, axis=0)),
            static=True, strict=True)
    if face_map.size < counts.size:
        _log_display_note(rec, path, shown=face_map.size, total=counts.size,
                          what="faces (vertex-clustered; each drawn face shows the least seen of its faces)")
    hist = np.bincount(counts[measurable], minlength=top + 1)
    rec.log(Paths.times_seen(name), rr.BarChart(hist.astype(np.int64), abscissa=np.arange(hist.size, dtype=np.int64),
                                                color=(80, 140, 220)), static=True, strict=True)


def _log_traces(rec: rr.RecordingStream, name: str, s: dict, k: int) -> None:
    """Every 1-D ``trace_*`` array as a series: per step ones on ``selection_step``, others on the method's iterations."""
    for key in sorted(s):
        if not key.startswith("trace_") or s[key].ndim != 1:
            continue
        series = key[len("trace_"):]
        values = np.asarray(s[key], dtype=np.float64)
        if series in _STEP_TRACES and values.size == k:
            _send_series(rec, Paths.plot(name, series), Timelines.SELECTION_STEP, np.arange(k, dtype=np.int64), values,
                         name=series)
        else:
            idx, vals = _decimate(values)
            _send_series(rec, Paths.plot(name, series), Timelines.iteration(name), idx, vals, name=series)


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

    A large part is drawn within the display budget (`tasks.recording.display`):
    above ``DISPLAY_FACES`` faces the coverage mesh is vertex-clustered, above
    ``DISPLAY_POINTS`` faces added every k-th centroid is drawn; the entity then
    carries ``display_*`` components saying so.  The histogram counts every face.

    Parameters
    ----------
    rec : the run's recording stream
    part, visibility, selection : artifact references
    name : method name, used in entity paths (``greedy``, ``weighted``, ``annealing``, ``exact``)
    poses : the ``poses`` artifact; without it no pose or frustum is logged
    fov_deg : horizontal and vertical field of view of the frustum, degrees
    """
    p = store.read_artifact(part, ["vertices", "faces", "face_centroid", "face_area"])
    s = store.read_artifact(selection)
    selected = np.asarray(s["selected_index"], dtype=np.int64)
    red = load_reduced(visibility)
    unit_face, face_unit = _face_units(visibility, p["faces"].shape[0])
    added, lengths = _faces_added(red, unit_face, face_unit, selected)
    _log_faces_added(rec, name, p["face_centroid"], added, lengths, _point_radius(p["face_area"]))
    del added, unit_face
    if poses is not None and selected.size:
        _log_chosen_poses(rec, name, visibility, poses, selected, fov_deg)
    counts, measurable = _face_figures(visibility, s, red, face_unit, selected)
    del red, face_unit
    _log_times_seen(rec, name, p["vertices"], p["faces"], counts, measurable)
    _log_traces(rec, name, s, selected.size)


def _log_selection(rec: rr.RecordingStream, ref: Ref, ctx: Context) -> None:
    part, vis = ctx.get("part"), ctx.get("visibility")
    if part is not None and vis is not None:
        log_selection(rec, part, vis, ref, ref["stage"].removeprefix("select_"), poses=ctx.get("poses"),
                      fov_deg=ctx.fov_deg())


#: stage -> logger(rec, ref, context)
LOGGERS = {f"select_{m}": _log_selection for m in METHODS}
