"""Tasks: the collision-free distance matrix between the tour's stops, in chunks of rows."""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import Stopwatch
from tasks.progress import chunk_reporter
from tasks._prefect import current_key, run_logger, stage_task
from tasks._stops import part_scene, selected_poses
from tasks.grid import load_grid
from viewplan.ordering.distances import assemble_distance_matrix, compute_distance_rows
from viewplan.ordering.stops import stop_positions

__all__ = ["distance_chunks", "distance_rows_task", "assemble_distances_task"]


def distance_chunks(count: int, chunk: int) -> list[list[int]]:
    """[start, stop) ranges of source stops, one per mapped task."""
    return [[s, min(s + chunk, count)] for s in range(0, count, chunk)] or [[0, 0]]


@stage_task("distance_rows", retries=2)
def distance_rows_task(
    run_dir: str, part: dict, grid: dict, poses: dict, visibility: dict, selection: dict, home_mm, span: list[int]
) -> dict:
    """Rows ``span[0]:span[1]`` of the collision-free distance matrix: ``rows`` (c, n) mm."""
    g = load_grid(grid)
    positions = stop_positions(selected_poses(poses, visibility, selection), home_mm)
    source = np.arange(span[0], span[1], dtype=np.int64)
    with Stopwatch() as sw:
        rows = compute_distance_rows(g, positions, source, mesh_scene_or_mesh=part_scene(part), clearance_mm=g.clearance_mm,
                                     on_progress=chunk_reporter(run_dir, "distance_rows", span))
    run_logger().info("distance rows %d-%d of %d: %.2f s", span[0], span[1], len(positions), sw.seconds)
    return store.write_artifact(run_dir, "distance_rows", current_key(), {"rows": rows, "source_index": source}, attrs=sw.attrs())


@stage_task("distances")
def assemble_distances_task(run_dir: str, chunks: list[dict]) -> dict:
    """The symmetric (n, n) distance matrix ``matrix`` (mm), zero diagonal."""
    with Stopwatch() as sw:
        parts = [store.read_artifact(c, ["rows", "source_index"]) for c in chunks]
        matrix = assemble_distance_matrix([p["rows"] for p in parts], [p["source_index"] for p in parts])
    n = matrix.shape[0]
    return store.write_artifact(
        run_dir, "distances", current_key(), {"matrix": matrix},
        attrs={"stops": int(n), **sw.attrs()}, chunks={"matrix": (min(n, 512) or 1, min(n, 512) or 1)},
    )
