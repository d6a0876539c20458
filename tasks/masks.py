"""Tasks: one binary mask per tour stop, rendered in chunks, joined into one Zarr array."""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_measurable, load_mesh
from tasks._prefect import current_key, run_logger, stage_task
from tasks.ordering import _scene, stop_positions
from viewplan.masks import camera_intrinsics, render_masks

__all__ = ["mask_chunks", "render_masks_task", "assemble_masks_task"]


def mask_chunks(count: int, chunk: int) -> list[list[int]]:
    """[start, stop) ranges of tour stops, one per mapped task."""
    return [[s, min(s + chunk, count)] for s in range(0, count, chunk)] or [[0, 0]]


def _camera_stops(tour: dict, k: int) -> np.ndarray:
    """Tour order without the home stop (index k when present): (k,) indices into the selection."""
    order = store.read_artifact(tour, ["order"])["order"]
    return order[order < k]


@stage_task("mask_chunk", retries=2)
def render_masks_task(
    run_dir: str, part: dict, poses: dict, visibility: dict, selection: dict, tour: dict, masks: dict,
    fov_h_deg: float, fov_v_deg: float, span: list[int],
) -> dict:
    """Masks of camera stops ``span[0]:span[1]`` in tour order: ``masks`` (c, h, w) bool."""
    key = current_key()
    mesh = load_mesh(part)
    sel_poses, _ = stop_positions(poses, visibility, selection, None)
    stops = _camera_stops(tour, len(sel_poses))[span[0] : span[1]]
    m = load_measurable(visibility)
    selected = store.read_artifact(selection, ["selected_index"])["selected_index"]
    faces = [m.indices[m.indptr[j] : m.indptr[j + 1]] for j in selected[stops]]
    with Stopwatch() as sw:
        out = render_masks(
            _scene(part), sel_poses[stops], faces, fov_h_deg=fov_h_deg, fov_v_deg=fov_v_deg,
            width_px=masks["width_px"], height_px=masks["height_px"], sigma_px=masks["sigma_px"],
            vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces),
        )
    run_logger().info("masks of stops %d-%d: %.2f s", span[0], span[1], sw.seconds)
    return store.write_artifact(
        run_dir, "mask_chunk", key, {"masks": out}, params={"masks": masks, "span": span},
        inputs={"part": part["hash"], "poses": poses["hash"], "visibility": visibility["hash"],
                "selection": selection["hash"], "tour": tour["hash"]},
        attrs=sw.attrs(), chunks={"masks": (1, masks["height_px"], masks["width_px"])},
    )


@stage_task("masks")
def assemble_masks_task(
    run_dir: str, visibility: dict, selection: dict, tour: dict, chunks: list[dict], masks: dict,
    fov_h_deg: float, fov_v_deg: float,
) -> dict:
    """All masks in tour order: ``masks`` (n, h, w) bool (one chunk per stop), ``viewpoint_id`` (n,)."""
    key = current_key()
    with Stopwatch() as sw:
        parts = [store.read_artifact(c, ["masks"])["masks"] for c in chunks]
        h, w = masks["height_px"], masks["width_px"]
        arr = np.concatenate(parts) if parts else np.zeros((0, h, w), dtype=bool)
        selected = store.read_artifact(selection, ["selected_index"])["selected_index"]
        candidate = store.read_artifact(visibility, ["viewpoint_candidate"])["viewpoint_candidate"]
        stops = _camera_stops(tour, len(selected))
        ids = candidate[selected[stops]].astype(np.int64)
    intr = camera_intrinsics(fov_h_deg, fov_v_deg, w, h)
    intrinsics = {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in intr.items()}
    ref = store.write_artifact(
        run_dir, "masks", key, {"masks": arr, "viewpoint_id": ids, "stop": np.arange(len(ids), dtype=np.int64)},
        params={"masks": masks, "fov_h_deg": fov_h_deg, "fov_v_deg": fov_v_deg},
        inputs={"chunks": "".join(c["hash"] for c in chunks), "tour": tour["hash"]},
        attrs={"intrinsics": intrinsics, **intrinsics, "count": int(len(ids)), **sw.attrs()},
        chunks={"masks": (1, h, w)},
    )
    ref["meta"] = {"count": int(len(ids))}
    return ref
