"""Tasks: what the camera sees at every stop (the part shaded, the mask tinted and outlined).

``stop_views`` holds ``views`` (n, hv, wv, 3) uint8 in tour order (the masks' order, one
chunk per stop) and ``viewpoint_id`` (n,); its attributes the views' own intrinsics (the
masks' scaled by the step, `viewplan.views.view_step`).  PNG files in ``views/`` (named as the masks) are
written by the report (`tasks.report_html`), which runs on every plan.

``setup_views`` is the same for a further setup k, in its program's order (the order of its
``setup_masks``), from each stop's camera pose as the arm takes it (rolled, part frame: the
part frame is the same in every setup, so the part seen from there is the part as it rests in
that setup); it also holds the stops' ``poses`` (n, 4, 4) mm for the recording, and the
attribute ``setup``.  Its PNG files go to ``setup_<k>/views/``, beside that setup's masks.
"""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_mesh, load_scene
from tasks._prefect import current_key, run_logger, stage_task
from tasks._stops import selected_poses
from tasks.setup_outputs import setup_stops
from tasks.progress import Progress
from viewplan.masks import camera_intrinsics
from viewplan.ordering.stops import camera_stops
from viewplan.views import VIEW_MAX_PX, render_stop_views, view_step

__all__ = ["render_views_task", "render_setup_views_task", "view_png_name"]


def view_png_name(stop: int, viewpoint_id: int) -> str:
    """File name of one stop's view in ``views/``: the name of its mask in ``masks/``."""
    return f"stop{stop:04d}_vp{viewpoint_id:06d}.png"


@stage_task("stop_views")
def render_views_task(
    run_dir: str, part: dict, poses: dict, visibility: dict, selection: dict, tour: dict, masks: dict,
    robot_tour: dict | None = None, max_px: int = VIEW_MAX_PX,
) -> dict:
    """Each camera stop's view in tour order (see the module docstring)."""
    mesh = load_mesh(part)
    sel_poses = selected_poses(poses, visibility, selection, robot_tour)
    stops = camera_stops(store.read_artifact(tour, ["order"])["order"], len(sel_poses))
    a = store.read_artifact(masks, ["masks", "viewpoint_id"])
    intr = store.read_attrs(masks)["attrs"]["intrinsics"]
    with Stopwatch() as sw, Progress("stop views", len(stops), unit="stops", stage="stop_views", run_dir=run_dir) as bar:
        views = render_stop_views(load_scene(part), sel_poses[stops], a["masks"], intr,
                                  np.asarray(mesh.face_normals), max_px=max_px, on_progress=bar.update)
    run_logger().info("views of %d stops: %.2f s", len(stops), sw.seconds)
    return _write_views(run_dir, "stop_views", views, {"viewpoint_id": a["viewpoint_id"]}, intr, max_px, sw, {})


def _write_views(run_dir: str, stage: str, views: np.ndarray, arrays: dict, intr: dict, max_px: int, sw: Stopwatch,
                 attrs: dict) -> dict:
    """The views' artifact: ``views`` and ``arrays``, the views' intrinsics, step and count."""
    s = view_step(intr["width"], intr["height"], max_px)
    hv, wv = views.shape[1:3] if views.ndim == 4 else (0, 0)
    view_intr = camera_intrinsics(intr["fov_h_deg"], intr["fov_v_deg"], int(wv) or 1, int(hv) or 1)
    view_intr = {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in view_intr.items()}
    count = int(views.shape[0])
    ref = store.write_artifact(
        run_dir, stage, current_key(), {"views": views, **arrays},
        attrs={"intrinsics": view_intr, "step_px": int(s), "count": count, **attrs, **sw.attrs()},
        chunks={"views": (1, max(int(hv), 1), max(int(wv), 1), 3)},
    )
    ref["meta"] = {"count": count, **attrs}
    return ref


@stage_task("setup_views")
def render_setup_views_task(run_dir: str, part: dict, setups: dict, robot_tour: dict, setup_masks: dict,
                            max_px: int = VIEW_MAX_PX) -> dict:
    """Each stop's view of a further setup, in its program's order (see the module docstring)."""
    mesh = load_mesh(part)
    s = setup_stops(setups, robot_tour)
    poses = s["poses"][s["order"]]  # (n, 4, 4) mm, camera to part, as the arm takes them
    a = store.read_artifact(setup_masks, ["masks", "viewpoint_id"])
    if not np.array_equal(a["viewpoint_id"], s["viewpoint_id"][s["order"]]):
        raise ValueError(f"the setup_masks given are not setup {s['setup']}'s (their stops differ from its program's)")
    intr = store.read_attrs(setup_masks)["attrs"]["intrinsics"]
    with Stopwatch() as sw, Progress(f"setup {s['setup']} views", len(poses), unit="stops", stage="setup_views",
                                     run_dir=run_dir) as bar:
        views = render_stop_views(load_scene(part), poses, a["masks"], intr, np.asarray(mesh.face_normals),
                                  max_px=max_px, on_progress=bar.update)
    run_logger().info("setup %d: views of %d stops: %.2f s", s["setup"], len(poses), sw.seconds)
    return _write_views(run_dir, "setup_views", views, {"viewpoint_id": a["viewpoint_id"], "poses": poses}, intr,
                        max_px, sw, {"setup": int(s["setup"])})
