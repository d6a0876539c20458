"""Task: the tool path of the tour (legs kept clear of the part) and its documents."""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import Stopwatch
from tasks._prefect import current_key, run_logger, stage_task
from tasks.progress import Progress
from tasks._stops import part_scene, selected_poses, selected_viewpoint_ids
from tasks.grid import load_grid
from viewplan.ordering.toolpath import plan_toolpath

__all__ = ["export_toolpath_task"]


@stage_task("toolpath")
def export_toolpath_task(
    run_dir: str, part: dict, grid: dict, poses: dict, visibility: dict, selection: dict, distances: dict, tour: dict,
    home_mm, closed: bool, robot_tour: dict | None = None,
) -> dict:
    """Collision-free legs of the tour and the tool path documents.

    With ``robot_tour`` (a robot cell) the camera poses carry the roll the arm takes them with.

    Artifact arrays: ``waypoints`` (w, 3) mm of every leg joined, ``waypoint_indptr`` (legs + 1,),
    ``leg_length`` (legs,) mm, ``detour`` (legs,) bool, ``min_distance`` (legs,) mm (lower bound
    of each leg's distance to the part, checked against the mesh), ``clearance_ok`` and
    ``rerouted`` (legs,) bool (pushed off the part or, past a feature thinner than the grid,
    re-planned on a fine local grid: ``replanned_legs`` in the summary), and the bytes of
    ``toolpath.json`` and ``toolpath.csv``
    (``toolpath_json``, ``toolpath_csv``; written into the run folder by
    `tasks.export.export_files_task`, so a deleted file comes back on the next run).
    """
    g = load_grid(grid)
    stop_poses = selected_poses(poses, visibility, selection, robot_tour)
    order = store.read_artifact(tour, ["order"])["order"]
    matrix = store.read_artifact(distances, ["matrix"])["matrix"]
    viewpoint_id = selected_viewpoint_ids(visibility, selection)
    scene = part_scene(part)
    legs_bar = Progress("tool path legs", 0, unit="leg steps", stage="toolpath", run_dir=run_dir)
    replan_bar: list[Progress] = []  # opened once legs to re-plan are known

    def on_replan(done: int, total: int) -> None:
        if not replan_bar and total > 0:
            legs_bar.finish()
            replan_bar.append(Progress("leg re-planning", total, unit="local grids (est.)", stage="toolpath",
                                       run_dir=run_dir))
        if replan_bar:
            replan_bar[0].update(done, total=total)

    with Stopwatch() as sw, legs_bar:
        path = plan_toolpath(
            g, stop_poses, order, matrix, viewpoint_id, mesh_scene_or_mesh=scene, home_mm=home_mm, closed=closed,
            provenance={
                "tour_hash": tour["hash"], "distances_hash": distances["hash"],
                "selection_hash": selection["hash"], "grid_hash": grid["hash"], "home_mm": home_mm,
                "home_is_stop_0": home_mm is not None, "viewpoint_id": "candidate index (poses artifact row); -1 = home",
            },
            on_legs=lambda done, total: legs_bar.update(done, total=total), on_replan=on_replan,
        )
        legs_bar.finish()
        for bar in replan_bar:
            bar.finish()
    clearance = path.document["clearance"]
    replanned = clearance.get("replanned_legs", [])
    if replanned:
        run_logger().info(
            "%d legs came closer than %.2f mm to the part (a feature thinner than the %.1f mm grid) and were "
            "re-planned on a fine local grid: legs %s", len(replanned), clearance["required_mm"],
            float(np.max(g.spacing_mm)), replanned[:10],
        )
    if clearance["legs_below"]:
        run_logger().warning(
            "%d of %d legs come closer than %.2f mm to the part and could not be re-routed: legs %s",
            len(clearance["legs_below"]), len(path.leg_length), clearance["required_mm"], clearance["legs_below"][:10],
        )
    text, table = path.json_text(), path.csv_text()
    summary = {
        "total_length_mm": float(path.document["total_length_mm"]), "detour_legs": int(path.detour.sum()),
        "rerouted_legs": len(clearance["rerouted_legs"]), "replanned_legs": len(replanned),
        "legs_below_clearance": len(clearance["legs_below"]),
        "min_clearance_mm": clearance["min_distance_mm"], "required_clearance_mm": clearance["required_mm"],
    }
    ref = store.write_artifact(
        run_dir, "toolpath", current_key(),
        {"waypoints": path.waypoints, "waypoint_indptr": path.waypoint_indptr, "leg_length": path.leg_length,
         "detour": path.detour, "min_distance": path.min_distance_mm, "clearance_ok": path.clearance_ok,
         "rerouted": path.rerouted,
         "toolpath_json": np.frombuffer(text.encode(), dtype=np.uint8),
         "toolpath_csv": np.frombuffer(table.encode(), dtype=np.uint8)},
        attrs={**summary, "json_sha256": store.hash_bytes(text.encode()), **sw.attrs()},
    )
    ref["meta"] = summary
    return ref
