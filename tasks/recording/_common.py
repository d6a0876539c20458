"""What every stage family's loggers share: colours, camera drawing, poses and series as columns.

Private to `tasks.recording`: the stage families (`geometry`, `coverage`, `selection`,
`ordering`, `masks`, `diagnosis`, `robot`, `meta`) import these; nothing else should.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import rerun as rr

from tasks import store
import tasks.recording.display as display  # the module: the budgets are read when a logger runs

Ref = Mapping[str, Any]

_UNMEASURABLE_COLOR = (70, 70, 70)
_POSE_COLOR = (30, 140, 255)
_TOUR_COLOR = (255, 120, 0)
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
    colours per face.  More than `display.DISPLAY_FACES` chosen faces (a
    one-colour layer of a large part) are drawn vertex-clustered
    (`display.display_mesh`); a caller colouring per face reduces its mesh with
    `_display_soup` first, which keeps its colours.
    """
    chosen = faces if face_index is None else faces[face_index]
    if chosen.shape[0] > display.DISPLAY_FACES:
        vertices, chosen, _, _ = display.display_mesh(vertices, chosen, np.zeros(chosen.shape[0], dtype=bool),
                                                      max_faces=display.DISPLAY_FACES, prefer="first")
    tri = np.asarray(vertices, dtype=np.float64)[chosen]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return tri.reshape(-1, 3).astype(np.float32), np.repeat(n, 3, axis=0).astype(np.float32)


def _display_soup(
    vertices: np.ndarray, faces: np.ndarray, face_values: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The soup (`_soup`) of a whole-part mesh coloured per face, within `display.DISPLAY_FACES` faces.

    Up to the budget, every face as it is; above it, the vertex-clustered mesh of
    `display.display_mesh`, each drawn face standing for the least of the faces
    merged into it (``face_values``, e.g. times seen: an uncovered spot stays visible).

    Returns
    -------
    positions, normals : (3m, 3) float32
    face_map : (m,) int64, the original face whose value each drawn face shows (``arange(f)`` up to the budget)
    """
    v, drawn, _, face_map = display.display_mesh(vertices, faces, face_values, max_faces=display.DISPLAY_FACES)
    pos, nrm = _soup(v, drawn)
    return pos, nrm, face_map


def _log_display_note(rec: rr.RecordingStream, path: str, *, shown: int, total: int, what: str) -> None:
    """Say on the entity itself that it draws ``shown`` of ``total`` (static ``display_*`` components)."""
    rec.log(path, rr.AnyValues(display_shown=int(shown), display_total=int(total),
                               display_note=f"display budget: {shown} of {total} {what}"), static=True, strict=True)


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


def lineage_params(ref: Ref) -> dict:
    """The parameters an artifact was made with (its lineage's ``params``).

    Every artifact has a lineage (`tasks.store.write_artifact` writes it), so one without is
    damaged: a KeyError here, never defaults read as if they were the artifact's settings.
    """
    return store.read_attrs(ref)["lineage"]["params"]


def _scan_distance(poses: Ref | None, default: float = 20.0) -> float:
    if poses is None:
        return default
    return float(lineage_params(poses).get("scan_distance_mm", default))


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
