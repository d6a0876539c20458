"""Tasks: occupancy grid, distance matrix in chunks, tour, tool path export.

The stops are the chosen selection's viewpoints (in selection order), plus the
robot's home position as the last stop when the configuration fixes one.
"""

from __future__ import annotations

import csv
import io
import json

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_mesh, load_scene
from tasks._prefect import current_key, run_logger, stage_task
from viewplan.distances import assemble_distance_matrix, compute_distance_rows, tour_legs
from viewplan.grid import OccupancyGrid, build_occupancy_grid
from viewplan.toolpath import build_toolpath, toolpath_rows
from viewplan.tour import order_tour_aco

__all__ = [
    "stop_positions",
    "distance_chunks",
    "build_grid_task",
    "distance_rows_task",
    "assemble_distances_task",
    "order_tour_task",
    "export_toolpath_task",
]


def stop_positions(poses_ref: dict, visibility: dict, selection: dict, home_mm) -> tuple[np.ndarray, np.ndarray]:
    """Poses (k, 4, 4) of the selected viewpoints and the stop positions (n, 3) mm (home last)."""
    candidate = store.read_artifact(visibility, ["viewpoint_candidate"])["viewpoint_candidate"]
    selected = store.read_artifact(selection, ["selected_index"])["selected_index"]
    poses = store.read_artifact(poses_ref, ["poses"])["poses"][candidate[selected]]
    positions = poses[:, :3, 3]
    if home_mm is not None:
        positions = np.vstack([positions, np.asarray(home_mm, dtype=np.float64)[None]])
    return poses, positions


def distance_chunks(count: int, chunk: int) -> list[list[int]]:
    """[start, stop) ranges of source stops, one per mapped task."""
    return [[s, min(s + chunk, count)] for s in range(0, count, chunk)] or [[0, 0]]


def _load_grid(grid: dict) -> OccupancyGrid:
    a = store.read_artifact(grid, ["occupied"])
    attrs = store.read_attrs(grid)["attrs"]
    return OccupancyGrid(
        occupied=a["occupied"],
        origin_mm=np.asarray(attrs["origin_mm"]),
        spacing_mm=np.asarray(attrs["spacing_mm"]),
        clearance_mm=attrs["clearance_mm"],
    )


def _scene(part: dict):
    """The process's one Open3D scene of the part (shared with visibility, via `load_scene`)."""
    return load_scene(part).scene


@stage_task("grid")
def build_grid_task(run_dir: str, part: dict, points_per_axis: int, margin_mm: float, clearance_mm: float) -> dict:
    """Occupancy grid: ``occupied`` (nx, ny, nz) bool; origin, spacing, clearance in the attributes."""
    key = current_key()
    mesh = load_mesh(part)
    with Stopwatch() as sw:
        grid = build_occupancy_grid(
            mesh, points_per_axis=points_per_axis, margin_mm=margin_mm, clearance_mm=clearance_mm, scene=_scene(part)
        )
    n = int(points_per_axis)
    ref = store.write_artifact(
        run_dir, "grid", key, {"occupied": grid.occupied},
        params={"points_per_axis": n, "margin_mm": margin_mm, "clearance_mm": clearance_mm},
        inputs={"part": part["hash"]},
        attrs={"origin_mm": grid.origin_mm.tolist(), "spacing_mm": grid.spacing_mm.tolist(), "clearance_mm": clearance_mm,
               "occupied": int(grid.occupied.sum()), **sw.attrs()},
        chunks={"occupied": (min(n, 64), min(n, 64), min(n, 64))},
    )
    return ref


@stage_task("distance_rows", retries=2)
def distance_rows_task(
    run_dir: str, part: dict, grid: dict, poses: dict, visibility: dict, selection: dict, home_mm, span: list[int]
) -> dict:
    """Rows ``span[0]:span[1]`` of the collision-free distance matrix: ``rows`` (c, n) mm."""
    key = current_key()
    g = _load_grid(grid)
    _, positions = stop_positions(poses, visibility, selection, home_mm)
    source = np.arange(span[0], span[1], dtype=np.int64)
    with Stopwatch() as sw:
        rows = compute_distance_rows(g, positions, source, mesh_scene_or_mesh=_scene(part), clearance_mm=g.clearance_mm)
    run_logger().info("distance rows %d-%d of %d: %.2f s", span[0], span[1], len(positions), sw.seconds)
    return store.write_artifact(
        run_dir, "distance_rows", key, {"rows": rows, "source_index": source},
        params={"span": span, "home_mm": home_mm},
        inputs={"part": part["hash"], "grid": grid["hash"], "poses": poses["hash"], "visibility": visibility["hash"],
                "selection": selection["hash"]},
        attrs=sw.attrs(),
    )


@stage_task("distances")
def assemble_distances_task(run_dir: str, chunks: list[dict]) -> dict:
    """The symmetric (n, n) distance matrix ``matrix`` (mm), zero diagonal."""
    key = current_key()
    with Stopwatch() as sw:
        parts = [store.read_artifact(c, ["rows", "source_index"]) for c in chunks]
        matrix = assemble_distance_matrix([p["rows"] for p in parts], [p["source_index"] for p in parts])
    n = matrix.shape[0]
    return store.write_artifact(
        run_dir, "distances", key, {"matrix": matrix},
        params={}, inputs={"chunks": "".join(c["hash"] for c in chunks)},
        attrs={"stops": int(n), **sw.attrs()}, chunks={"matrix": (min(n, 512) or 1, min(n, 512) or 1)},
    )


@stage_task("tour")
def order_tour_task(run_dir: str, distances: dict, tour: dict, home: bool, seed: int) -> dict:
    """ACO + local search: ``order`` (n,) stops (indices into the selection; home is n-1 when fixed)."""
    key = current_key()
    d = store.read_artifact(distances, ["matrix"])["matrix"]
    n = d.shape[0]
    with Stopwatch() as sw:
        result = order_tour_aco(
            d, ants=tour["ants"], iterations=tour["iterations"], alpha=tour["alpha"], beta=tour["beta"],
            rho=tour["rho"], q=tour["q"], polish=tour["polish"], closed=tour["closed"],
            start_index=(n - 1) if home else None, seed=seed,
        )
    info = {k: v for k, v in result.info.items() if isinstance(v, (int, float, str, bool)) or v is None}
    arrays = {"order": result.order}
    arrays.update({f"trace_{k}": np.asarray(v) for k, v in result.trace.items()})
    ref = store.write_artifact(
        run_dir, "tour", key, arrays, params={"tour": tour, "home": home, "seed": seed},
        inputs={"distances": distances["hash"]},
        attrs={"length_mm": float(result.length), "info": info, **sw.attrs()},
    )
    ref["meta"] = {"length_mm": float(result.length)}
    return ref


@stage_task("toolpath")
def export_toolpath_task(
    run_dir: str, part: dict, grid: dict, poses: dict, visibility: dict, selection: dict, distances: dict, tour: dict,
    home_mm, closed: bool,
) -> dict:
    """Collision-free legs of the tour and the tool path documents.

    Artifact arrays: ``waypoints`` (w, 3) mm of every leg joined, ``waypoint_indptr`` (legs + 1,),
    ``leg_length`` (legs,) mm, ``detour`` (legs,) bool, and the bytes of ``toolpath.json`` and
    ``toolpath.csv`` (``toolpath_json``, ``toolpath_csv``; written into the run folder by
    `tasks.export.export_files_task`, so a deleted file comes back on the next run).
    """
    key = current_key()
    g = _load_grid(grid)
    sel_poses, positions = stop_positions(poses, visibility, selection, home_mm)
    order = store.read_artifact(tour, ["order"])["order"]
    d = store.read_artifact(distances, ["matrix"])["matrix"]
    candidate = store.read_artifact(visibility, ["viewpoint_candidate"])["viewpoint_candidate"]
    selected = store.read_artifact(selection, ["selected_index"])["selected_index"]
    with Stopwatch() as sw:
        legs = tour_legs(g, positions, order, mesh_scene_or_mesh=_scene(part), closed=closed, clearance_mm=g.clearance_mm)
    nxt = np.roll(order, -1) if closed else order[1:]
    prev_len = d[order[: len(legs)], nxt[: len(legs)]] if len(legs) else np.zeros(0)
    straight = np.linalg.norm(positions[nxt[: len(legs)]] - positions[order[: len(legs)]], axis=1)
    detour = prev_len > straight * (1 + 1e-9) + 1e-9

    # tool path: stop s is reached by leg s-1; home (when fixed) is the start, not a camera stop
    home = home_mm is not None
    k = len(sel_poses)
    all_poses = sel_poses
    if home:
        home_pose = np.eye(4)
        home_pose[:3, 3] = positions[-1]
        all_poses = np.concatenate([sel_poses, home_pose[None]])
    ids = np.array([int(candidate[selected[i]]) if i < k else -1 for i in order], dtype=np.int64)
    stop_legs = [np.zeros((0, 3))] + [legs[i] for i in range(len(order) - 1)]
    stop_len = np.concatenate([[0.0], prev_len[: len(order) - 1]]) if len(order) else np.zeros(0)
    closing = legs[-1] if closed and len(order) > 1 else None
    toolpath = build_toolpath(
        all_poses, order, stop_legs, stop_len, ids, closed=closed and len(order) > 1,
        closing_leg=closing, closing_length=float(prev_len[-1]) if closing is not None else None,
        provenance={
            "tour_hash": tour["hash"], "distances_hash": distances["hash"],
            "selection_hash": selection["hash"], "grid_hash": grid["hash"], "home_mm": home_mm,
            "home_is_stop_0": home, "viewpoint_id": "candidate index (poses artifact row); -1 = home",
        },
    )
    text = json.dumps(toolpath, indent=1) + "\n"
    rows = toolpath_rows(toolpath)
    buf = io.StringIO()
    if rows:
        writer = csv.DictWriter(buf, fieldnames=list(rows[0].keys()))
        writer.writeheader()
        writer.writerows(rows)
    indptr = np.concatenate([[0], np.cumsum([len(leg) for leg in legs])]).astype(np.int64)
    waypoints = np.concatenate(legs) if legs else np.zeros((0, 3))
    ref = store.write_artifact(
        run_dir, "toolpath", key,
        {"waypoints": waypoints, "waypoint_indptr": indptr, "leg_length": prev_len, "detour": detour,
         "toolpath_json": np.frombuffer(text.encode(), dtype=np.uint8),
         "toolpath_csv": np.frombuffer(buf.getvalue().encode(), dtype=np.uint8)},
        params={"home_mm": home_mm, "closed": closed},
        inputs={"grid": grid["hash"], "tour": tour["hash"], "distances": distances["hash"], "selection": selection["hash"]},
        attrs={"total_length_mm": float(toolpath["total_length_mm"]), "detour_legs": int(detour.sum()),
               "json_sha256": store.hash_bytes(text.encode()),
               **sw.attrs()},
    )
    ref["meta"] = {"detour_legs": int(detour.sum()), "total_length_mm": float(toolpath["total_length_mm"])}
    return ref
