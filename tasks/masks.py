"""Tasks: one binary mask per tour stop, rendered in chunks, joined into one Zarr array."""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_column_faces, load_mesh
from tasks.progress import Progress, chunk_reporter
from tasks._prefect import current_key, run_logger, stage_task
from tasks._stops import part_scene, selected_poses, selected_viewpoint_ids
from viewplan.masks import camera_intrinsics, render_masks
from viewplan.ordering.stops import camera_stops

__all__ = ["mask_chunks", "render_masks_task", "assemble_masks_task"]


def mask_chunks(count: int, chunk: int) -> list[list[int]]:
    """[start, stop) ranges of tour stops, one per mapped task."""
    return [[s, min(s + chunk, count)] for s in range(0, count, chunk)] or [[0, 0]]


def _camera_stops(tour: dict, k: int) -> np.ndarray:
    """Tour order without the home stop: (k,) indices into the selection."""
    return camera_stops(store.read_artifact(tour, ["order"])["order"], k)


@stage_task("mask_chunk", retries=2)
def render_masks_task(
    run_dir: str, part: dict, poses: dict, visibility: dict, selection: dict, tour: dict, masks: dict,
    fov_h_deg: float, fov_v_deg: float, span: list[int], robot_tour: dict | None = None,
) -> dict:
    """Masks of camera stops ``span[0]:span[1]`` in tour order: ``masks`` (c, h, w) bool.

    With ``robot_tour`` each camera is turned by the roll the arm takes it with (`selected_poses`).
    """
    mesh = load_mesh(part)
    sel_poses = selected_poses(poses, visibility, selection, robot_tour)
    stops = _camera_stops(tour, len(sel_poses))[span[0] : span[1]]
    selected = store.read_artifact(selection, ["selected_index"])["selected_index"]
    faces = load_column_faces(visibility, selected[stops])
    with Stopwatch() as sw:
        out = render_masks(
            part_scene(part), sel_poses[stops], faces, fov_h_deg=fov_h_deg, fov_v_deg=fov_v_deg,
            width_px=masks["width_px"], height_px=masks["height_px"], sigma_px=masks["sigma_px"],
            vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces),
            on_progress=chunk_reporter(run_dir, "mask_chunk", span),
        )
    run_logger().info("masks of stops %d-%d: %.2f s", span[0], span[1], sw.seconds)
    return store.write_artifact(
        run_dir, "mask_chunk", current_key(), {"masks": out},
        attrs=sw.attrs(), chunks={"masks": (1, masks["height_px"], masks["width_px"])},
    )


@stage_task("masks")
def assemble_masks_task(
    run_dir: str, visibility: dict, selection: dict, tour: dict, chunks: list[dict], masks: dict,
    fov_h_deg: float, fov_v_deg: float,
) -> dict:
    """All masks in tour order: ``masks`` (n, h, w) bool (one chunk per stop), ``viewpoint_id`` (n,)."""
    with Stopwatch() as sw, Progress("masks assembled", len(chunks), unit="chunks", stage="masks",
                                     run_dir=run_dir) as bar:
        parts = []
        for i, c in enumerate(chunks):
            parts.append(store.read_artifact(c, ["masks"])["masks"])
            bar.update(i + 1)
        h, w = masks["height_px"], masks["width_px"]
        arr = np.concatenate(parts) if parts else np.zeros((0, h, w), dtype=bool)
        viewpoint_id = selected_viewpoint_ids(visibility, selection)
        ids = viewpoint_id[_camera_stops(tour, len(viewpoint_id))]
    intr = camera_intrinsics(fov_h_deg, fov_v_deg, w, h)
    intrinsics = {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in intr.items()}
    ref = store.write_artifact(
        run_dir, "masks", current_key(), {"masks": arr, "viewpoint_id": ids, "stop": np.arange(len(ids), dtype=np.int64)},
        attrs={"intrinsics": intrinsics, **intrinsics, "count": int(len(ids)), **sw.attrs()},
        chunks={"masks": (1, h, w)},
    )
    ref["meta"] = {"count": int(len(ids))}
    return ref
