"""Recording of the ordering: distance matrix, the tour's traces, the tool path with a camera per stop."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import rerun as rr

from rerun_blueprints.paths import Paths, Timelines
from tasks import store
from tasks.recording._common import (
    Ref, _DEFAULT_FOV_DEG, _DEFAULT_RESOLUTION, _TOUR_COLOR, _colormap, _decimate, _pinhole_from_fov,
    _scan_distance, _send_poses, _send_series,
)
from tasks.recording.context import Context, is_ref
from tasks.recording.masks import log_masks
from tasks.recording.robot import robot_rolls

#: the distance-matrix image is block-averaged down to at most this many pixels a side
_MAX_MATRIX_PIXELS = 512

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


def _log_toolpath(rec: rr.RecordingStream, ref: Ref, ctx: Context) -> None:
    need = [ctx.get(s) for s in ("tour", "poses", "visibility", "selection")]
    if all(n is not None for n in need):
        robot_tour = ctx.refs.get("robot_tour")  # a robot cell: the camera takes the arm's roll per stop
        roll = robot_rolls(robot_tour) if is_ref(robot_tour) else None
        log_tour_path(rec, *need, legs=_legs_from(ref), roll_deg=roll)


def log_setup_toolpath(rec: rr.RecordingStream, toolpath: Ref) -> None:
    """A further setup's tool path (static, part frame): ``Paths.setup_toolpath(k)`` holds one line strip
    per leg, ``.../stops`` the stops labelled "stop i: viewpoint v" in its program's order."""
    setup = int(store.read_attrs(toolpath)["attrs"]["setup"])
    a = store.read_artifact(toolpath, ["waypoints", "waypoint_indptr", "toolpath_json"])
    ptr = a["waypoint_indptr"]
    legs = [a["waypoints"][ptr[i] : ptr[i + 1]].astype(np.float32) for i in range(len(ptr) - 1)]
    stops = json.loads(a["toolpath_json"].tobytes())["stops"]
    path = Paths.setup_toolpath(setup)
    rec.log(path, rr.LineStrips3D([leg for leg in legs if len(leg) > 1], colors=[(255, 170, 0)]), static=True,
            strict=True)
    rec.log(f"{path}/stops", rr.Points3D([s["position_mm"] for s in stops],
                                         labels=[f"stop {s['stop']}: viewpoint {s['viewpoint_id']}" for s in stops],
                                         colors=[(255, 170, 0)]), static=True, strict=True)


#: stage -> logger(rec, ref, context)
LOGGERS = {
    "setup_toolpath": lambda rec, ref, ctx: log_setup_toolpath(rec, ref),
    "tour": lambda rec, ref, ctx: log_tour_trace(rec, ref, distances=ctx.get("distances")),
    "toolpath": _log_toolpath,
}
