"""Tasks: a further setup's Cartesian tool path and masks, in the order of its program.

The first setup's tool path and masks follow the plan's Cartesian tour (`tasks.toolpath`,
`tasks.masks`).  A further setup k (``setups`` artifact, opened index k - 1) has no Cartesian
tour: its stops are visited in its joint-space program's order (``robot_tour`` artifact of
`tasks.setups.setup_tour_task`), each camera turned by the roll its configuration takes.
The part frame is the same in every setup (the part is the world, the arm stands elsewhere),
so the occupancy grid and the part's scene are the first setup's.

    setup_toolpath   legs between the program's stops kept clear of the part, toolpath.json / .csv
    setup_masks      one binary mask per stop of the program, what that viewpoint measures
"""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import Stopwatch, faces_of_units, load_mesh
from tasks._prefect import current_key, run_logger, stage_task
from tasks._stops import part_scene
from tasks.grid import load_grid
from viewplan.masks import camera_intrinsics, render_masks
from viewplan.ordering.toolpath import plan_toolpath

__all__ = ["setup_stops", "setup_toolpath_task", "setup_masks_task"]


def _rolled(T: np.ndarray, roll_deg: np.ndarray) -> np.ndarray:
    """(k, 4, 4): each pose turned about its optical axis by its roll, ``T @ Rz(roll)``."""
    r = np.radians(np.asarray(roll_deg, np.float64))
    Rz = np.zeros((r.size, 4, 4))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1] = np.cos(r), -np.sin(r), np.sin(r), np.cos(r)
    Rz[:, 2, 2] = Rz[:, 3, 3] = 1.0
    return T @ Rz


def setup_stops(setups: dict, robot_tour: dict) -> dict:
    """A further setup's viewpoints as its program takes them.

    Returns
    -------
    dict
        ``setup`` (1-based), ``poses`` (k, 4, 4) mm (part frame, rolled as the arm takes
        them; the setup's viewpoint order), ``order`` (k,) the program's visiting order,
        ``viewpoint_id`` (k,) int64 and ``units`` (list of k index arrays: what each measures).

    Raises
    ------
    ValueError
        ``robot_tour`` is the first setup's, or its stops are not the setup's viewpoints.
    """
    setup = int(store.read_attrs(robot_tour)["attrs"].get("setup", 1))
    if setup < 2:
        raise ValueError("the first setup's tool path and masks follow the Cartesian tour (stages toolpath, masks)")
    a = store.read_artifact(setups, ["setup_indptr", "viewpoint_candidate", "viewpoint_pose", "viewpoint_unit_indptr",
                                     "viewpoint_unit"])
    t = store.read_artifact(robot_tour, ["order", "roll_deg", "viewpoint_id"])
    lo, hi = int(a["setup_indptr"][setup - 2]), int(a["setup_indptr"][setup - 1])
    ids = np.asarray(a["viewpoint_candidate"][lo:hi], np.int64)
    if not np.array_equal(np.sort(t["viewpoint_id"]), np.sort(ids)) or t["roll_deg"].shape != ids.shape:
        raise ValueError(f"the robot_tour of setup {setup} does not visit that setup's {ids.size} viewpoints")
    uptr, units = a["viewpoint_unit_indptr"], a["viewpoint_unit"]
    return {"setup": setup, "poses": _rolled(a["viewpoint_pose"][lo:hi], t["roll_deg"]),
            "order": np.asarray(t["order"], np.int64), "viewpoint_id": ids,
            "units": [np.asarray(units[uptr[i] : uptr[i + 1]], np.int64) for i in range(lo, hi)]}


@stage_task("setup_toolpath")
def setup_toolpath_task(run_dir: str, part: dict, grid: dict, setups: dict, robot_tour: dict, closed: bool) -> dict:
    """A further setup's tool path: `viewplan.ordering.toolpath.plan_toolpath` over its program's stops.

    The ``toolpath`` artifact's layout (`tasks.toolpath.export_toolpath_task`: ``waypoints``,
    ``waypoint_indptr``, ``leg_length``, ``detour``, ``min_distance``, ``clearance_ok``,
    ``rerouted``, ``toolpath_json``, ``toolpath_csv``), no home stop (the program's home is
    a joint configuration), each leg's length its path's; attribute ``setup``.
    """
    s = setup_stops(setups, robot_tour)
    g = load_grid(grid)
    with Stopwatch() as sw:
        path = plan_toolpath(
            g, s["poses"], s["order"], None, s["viewpoint_id"], mesh_scene_or_mesh=part_scene(part), home_mm=None,
            closed=closed, provenance={
                "setup": s["setup"], "robot_tour_hash": robot_tour["hash"], "setups_hash": setups["hash"],
                "grid_hash": grid["hash"], "home_mm": None, "home_is_stop_0": False,
                "order": "the setup's joint-space program",
                "viewpoint_id": "candidate index (poses artifact row), or an arm alternative's id (setups artifact)",
            },
        )
    clearance = path.document["clearance"]
    if clearance["legs_below"]:
        run_logger().warning("setup %d: %d of %d legs come closer than %.2f mm to the part: legs %s", s["setup"],
                             len(clearance["legs_below"]), len(path.leg_length), clearance["required_mm"],
                             clearance["legs_below"][:10])
    text, table = path.json_text(), path.csv_text()
    summary = {"setup": s["setup"], "total_length_mm": float(path.document["total_length_mm"]),
               "detour_legs": int(path.detour.sum()), "rerouted_legs": len(clearance["rerouted_legs"]),
               "legs_below_clearance": len(clearance["legs_below"]), "min_clearance_mm": clearance["min_distance_mm"],
               "required_clearance_mm": clearance["required_mm"]}
    ref = store.write_artifact(
        run_dir, "setup_toolpath", current_key(),
        {"waypoints": path.waypoints, "waypoint_indptr": path.waypoint_indptr, "leg_length": path.leg_length,
         "detour": path.detour, "min_distance": path.min_distance_mm, "clearance_ok": path.clearance_ok,
         "rerouted": path.rerouted, "toolpath_json": np.frombuffer(text.encode(), dtype=np.uint8),
         "toolpath_csv": np.frombuffer(table.encode(), dtype=np.uint8)},
        attrs={**summary, "json_sha256": store.hash_bytes(text.encode()), **sw.attrs()},
    )
    ref["meta"] = summary
    return ref


@stage_task("setup_masks")
def setup_masks_task(run_dir: str, part: dict, visibility: dict, setups: dict, robot_tour: dict, masks: dict,
                     fov_h_deg: float, fov_v_deg: float) -> dict:
    """A further setup's masks, one per stop in its program's order: the ``masks`` artifact's layout.

    Arrays ``masks`` (n, h, w) bool (what the viewpoint of stop i measures, `viewplan.masks.render_masks`
    with the ``[masks]`` settings ``masks``), ``viewpoint_id`` (n,) int64, ``stop`` (n,); attributes
    ``intrinsics``, ``count`` and ``setup``.  ``visibility`` says what a unit is (faces or samples).
    """
    s = setup_stops(setups, robot_tour)
    mesh = load_mesh(part)
    order = s["order"]
    faces = faces_of_units(visibility, [s["units"][i] for i in order])
    h, w = masks["height_px"], masks["width_px"]
    with Stopwatch() as sw:
        out = render_masks(
            part_scene(part), s["poses"][order], faces, fov_h_deg=fov_h_deg, fov_v_deg=fov_v_deg, width_px=w,
            height_px=h, sigma_px=masks["sigma_px"], vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces),
        ) if order.size else np.zeros((0, h, w), bool)
    run_logger().info("setup %d: %d masks, %.2f s", s["setup"], order.size, sw.seconds)
    intr = camera_intrinsics(fov_h_deg, fov_v_deg, w, h)
    intrinsics = {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in intr.items()}
    ids = s["viewpoint_id"][order]
    ref = store.write_artifact(
        run_dir, "setup_masks", current_key(),
        {"masks": np.asarray(out, bool), "viewpoint_id": ids, "stop": np.arange(ids.size, dtype=np.int64)},
        attrs={"intrinsics": intrinsics, **intrinsics, "count": int(ids.size), "setup": s["setup"], **sw.attrs()},
        chunks={"masks": (1, h, w)},
    )
    ref["meta"] = {"count": int(ids.size), "setup": s["setup"]}
    return ref
