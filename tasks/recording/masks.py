"""Recording of the masks: each stop's mask as a segmentation image under its camera."""

from __future__ import annotations

import numpy as np
import rerun as rr

from rerun_blueprints.paths import Paths, Timelines
from tasks import store
from tasks.recording._common import Ref, _TOUR_COLOR, _attrs, _pinhole, _scan_distance, _send_poses
from tasks.recording.context import Context

_MASK_COLOR = (40, 220, 90, 200)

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


def _log_masks(rec: rr.RecordingStream, ref: Ref, ctx: Context) -> None:
    tour, selection = ctx.get("tour"), ctx.get("selection")
    if tour is not None and selection is not None:
        log_masks(rec, ref, tour, selection, poses=ctx.get("poses"))


#: stage -> logger(rec, ref, context)
LOGGERS = {"masks": _log_masks}


def _jpegs(views: np.ndarray) -> list[bytes]:
    """(n, h, w, 3) uint8 -> n JPEG blobs."""
    import io

    from PIL import Image

    blobs = []
    for img in views:
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, format="JPEG", quality=85)
        blobs.append(buf.getvalue())
    return blobs


def _send_views(rec: rr.RecordingStream, view_path: str, image_path: str, timeline: str, steps: np.ndarray,
                views: Ref, v: np.ndarray, plane_mm: float) -> None:
    """A Pinhole of the views' intrinsics at ``view_path`` and each view (JPEG) at ``image_path`` on ``steps``."""
    intr = _attrs(views)["intrinsics"]
    rec.log(view_path, _pinhole(intr["fx"], intr["fy"], intr["cx"], intr["cy"], int(intr["width"]),
                                int(intr["height"]), plane_mm, _TOUR_COLOR), static=True, strict=True)
    blobs = _jpegs(v)
    if not blobs:
        return
    rec.send_columns(
        image_path,
        indexes=[rr.TimeColumn(timeline, sequence=steps)],
        columns=rr.EncodedImage.columns(blob=blobs, media_type=["image/jpeg"] * len(blobs)),
        strict=True,
    )


def log_views(rec: rr.RecordingStream, views: Ref, tour: Ref, selection: Ref, *, poses: Ref | None = None) -> None:
    """Each stop's view on ``tour_step`` at ``world/camera/view/image`` (JPEG), under a Pinhole of the
    views' intrinsics at ``world/camera/view``: the 3D view shows the frustum and what the camera sees."""
    order = np.asarray(store.read_artifact(tour, ["order"])["order"], dtype=np.int64)
    k = store.read_artifact(selection, ["selected_index"])["selected_index"].size
    steps = np.flatnonzero(order < k).astype(np.int64)  # the camera stops' tour steps (a home has no view)
    v = np.asarray(store.read_artifact(views, ["views"])["views"])
    if v.shape[0] != steps.size:
        raise ValueError(f"{v.shape[0]} views for {steps.size} camera stops")
    _send_views(rec, Paths.CAMERA_VIEW, Paths.CAMERA_VIEW_IMAGE, Timelines.TOUR_STEP, steps, views, v,
                _scan_distance(poses))


def _log_views(rec: rr.RecordingStream, ref: Ref, ctx: Context) -> None:
    tour, selection = ctx.get("tour"), ctx.get("selection")
    if tour is not None and selection is not None:
        log_views(rec, ref, tour, selection, poses=ctx.get("poses"))


LOGGERS["stop_views"] = _log_views


def log_setup_views(rec: rr.RecordingStream, views: Ref, *, poses: Ref | None = None) -> None:
    """A further setup's views as the first setup's: its camera (``Paths.setup_camera(k)``, a Transform3D per
    stop, part frame) on ``tour_step_setup_<k>``, a Pinhole of the views' intrinsics under it and each view.

    Parameters
    ----------
    views : the ``setup_views`` artifact (``views``, ``poses`` (n, 4, 4) mm, attribute ``setup``)
    poses : the ``poses`` artifact (gives the scanning distance; default 20 mm)
    """
    setup = int(_attrs(views)["setup"])
    a = store.read_artifact(views, ["views", "poses"])
    v, T = np.asarray(a["views"]), np.asarray(a["poses"], np.float64).reshape(-1, 4, 4)
    if v.shape[0] != T.shape[0]:
        raise ValueError(f"setup {setup}: {v.shape[0]} views for {T.shape[0]} stops")
    timeline = Timelines.setup_step(setup)
    if T.shape[0]:
        _send_poses(rec, Paths.setup_camera(setup), timeline, T)
    _send_views(rec, Paths.setup_camera_view(setup), Paths.setup_camera_view_image(setup), timeline,
                np.arange(v.shape[0], dtype=np.int64), views, v, _scan_distance(poses))


LOGGERS["setup_views"] = lambda rec, ref, ctx: log_setup_views(rec, ref, poses=ctx.get("poses"))
