"""Benchmark of the ordering stages (grid, distance matrix, tour, masks) beside the study (4.4, 4.5, 5.4).

    python -m bench.ordering [PART] [--poses N] [--workers W] [--reference-s S]

Without real poses, ``make_bench_poses`` places N cameras at the scanning distance
along the normals of random faces, and ``approximate_measurable_faces`` stands in for
the visibility stage's measurable faces (centroid in the frustum and depth of view,
glance angle within limit, first hit from the camera).  OR-Tools' routing solver with
guided local search is the reference tour on the same matrix (bench only).
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

from viewplan._open3d import o3d
from viewplan.config import CameraConfig, PlanConfig
from viewplan.distances import compute_distance_matrix, polyline_length, tour_legs
from viewplan.grid import build_occupancy_grid, mesh_scene
from viewplan.masks import render_masks
from viewplan.tour import order_tour_aco, tour_length

__all__ = ["STUDY", "make_bench_poses", "approximate_measurable_faces", "reference_tour_ortools", "run_ordering_bench", "format_table"]

#: the study's results (bunny, 382 viewpoints, 200^3 grid, i7-9700): 4.4, Table 5.2, 5.4
STUDY = {
    "viewpoints": 382,
    "grid_points": "200^3",
    "tour_length_mm": 9045.5,
    "distance_matrix_s": 120 * 60.0,
    "aco_s": 60 * 60.0,
}


def make_bench_poses(
    mesh: trimesh.Trimesh, *, count: int = 400, scan_distance_mm: float = 20.0, sphere_radius_mm: float = 4.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Camera poses at the scanning distance along random faces' normals, looking back.

    Poses whose origin is closer than ``sphere_radius_mm`` to the part are skipped.

    Returns
    -------
    poses : (k, 4, 4) float
        Camera-to-part; z axis = -normal; k <= count.
    seed_face : (k,) int64
    """
    rng = np.random.default_rng(seed)
    scene = mesh_scene(mesh)
    picks = rng.permutation(len(mesh.faces))[: 4 * count]
    origin = mesh.triangles_center[picks] + scan_distance_mm * mesh.face_normals[picks]
    dist = scene.compute_distance(o3d.core.Tensor(origin.astype(np.float32))).numpy()
    keep = np.flatnonzero(dist >= sphere_radius_mm)[:count]
    picks, origin = picks[keep], origin[keep]
    z = -mesh.face_normals[picks]
    helper = np.where(np.abs(z[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    poses = np.tile(np.eye(4), (len(picks), 1, 1))
    poses[:, :3, 0], poses[:, :3, 1], poses[:, :3, 2], poses[:, :3, 3] = x, y, z, origin
    return poses, picks.astype(np.int64)


def approximate_measurable_faces(mesh: trimesh.Trimesh, poses: np.ndarray, camera: CameraConfig) -> list[np.ndarray]:
    """Faces whose centroid is in the frustum and axial depth of view, within the glance
    angle, and the first surface hit from the camera origin (a stand-in for the
    visibility stage).  Returns k (m_i,) int64 arrays."""
    scene = mesh_scene(mesh)
    centroids = mesh.triangles_center
    normals = mesh.face_normals
    tan_h = np.tan(np.radians(camera.fov_h_deg) / 2)
    tan_v = np.tan(np.radians(camera.fov_v_deg) / 2)
    cos_glance = np.cos(np.radians(camera.glance_max_deg))
    out = []
    for pose in poses:
        R, t = pose[:3, :3], pose[:3, 3]
        cam = (centroids - t) @ R  # (f, 3)
        z = cam[:, 2]
        ok = (z >= camera.dov_min_mm) & (z <= camera.dov_max_mm)
        ok &= (np.abs(cam[:, 0]) <= tan_h * z) & (np.abs(cam[:, 1]) <= tan_v * z)
        to_cam = t - centroids
        ok &= np.einsum("ij,ij->i", normals, to_cam) >= cos_glance * np.linalg.norm(to_cam, axis=1)
        cand = np.flatnonzero(ok)
        if cand.size:
            rays = np.concatenate([np.broadcast_to(t, (cand.size, 3)), centroids[cand] - t], axis=1).astype(np.float32)
            hit = scene.cast_rays(o3d.core.Tensor(rays))["primitive_ids"].numpy().astype(np.int64)
            cand = cand[hit == cand]
        out.append(cand.astype(np.int64))
    return out


def reference_tour_ortools(distance: np.ndarray, *, closed: bool = True, time_limit_s: int = 30) -> np.ndarray | None:
    """OR-Tools routing with guided local search on the matrix scaled to micrometres.

    Returns the order, or None when OR-Tools is not installed.
    """
    try:
        from ortools.constraint_solver import pywrapcp, routing_enums_pb2
    except ImportError:
        return None
    n = len(distance)
    d = np.asarray(distance, dtype=np.float64)
    if not closed:  # a dummy depot at distance 0 turns the open path into a tour
        d = np.pad(d, ((0, 1), (0, 1)))
    di = np.rint(d * 1000.0).astype(np.int64)
    manager = pywrapcp.RoutingIndexManager(len(d), 1, len(d) - 1 if not closed else 0)
    routing = pywrapcp.RoutingModel(manager)
    cb = routing.RegisterTransitCallback(lambda i, j: int(di[manager.IndexToNode(i), manager.IndexToNode(j)]))
    routing.SetArcCostEvaluatorOfAllVehicles(cb)
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    params.time_limit.seconds = int(time_limit_s)
    sol = routing.SolveWithParameters(params)
    if sol is None:
        return None
    idx, order = routing.Start(0), []
    while not routing.IsEnd(idx):
        node = manager.IndexToNode(idx)
        if node < n:
            order.append(node)
        idx = sol.Value(routing.NextVar(idx))
    return np.asarray(order, dtype=np.int64)


def run_ordering_bench(
    mesh: trimesh.Trimesh,
    poses: np.ndarray,
    config: PlanConfig,
    *,
    measurable_face_index: list[np.ndarray] | None = None,
    workers: int = 2,
    reference_time_limit_s: int = 30,
) -> dict:
    """Time every ordering stage on one part with the study's settings and the default clearance.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    poses : (k, 4, 4) float
        Selected viewpoints' poses.
    config : PlanConfig
        Grid size, tour parameters, mask resolution, camera (clearance 0 is always run too).
    measurable_face_index : list of k (m_i,) int, optional
        Per-pose measurable faces for the masks; approximated when None.
    workers : int
        Processes for the distance matrix.
    reference_time_limit_s : int
        OR-Tools' time limit per reference solve.

    Returns
    -------
    dict of measured values (seconds, lengths in mm, ratios).
    """
    poses = np.asarray(poses, dtype=np.float64)
    positions = np.ascontiguousarray(poses[:, :3, 3])
    res: dict = {"viewpoints": int(len(poses)), "grid_points": f"{config.grid.points_per_axis}^3", "workers": workers}
    tc = config.tour
    scene = mesh_scene(mesh)
    for label, clearance in (("clearance0", 0.0), ("default", float(config.clearance_mm))):
        t, c = time.perf_counter(), time.process_time()
        grid = build_occupancy_grid(
            mesh, points_per_axis=config.grid.points_per_axis, margin_mm=config.camera.scan_distance_mm,
            clearance_mm=clearance, scene=scene,
        )
        res[f"grid_s_{label}"] = time.perf_counter() - t
        res[f"grid_cpu_s_{label}"] = time.process_time() - c
        t, c = time.perf_counter(), _children_cpu()
        d = compute_distance_matrix(
            grid, positions, mesh=mesh, clearance_mm=clearance, chunk_sources=config.distances.chunk_sources, workers=workers
        )
        res[f"distance_s_{label}"] = time.perf_counter() - t
        res[f"distance_cpu_s_{label}"] = _children_cpu() - c  # the worker processes' CPU time
        straight = np.linalg.norm(positions[:, None] - positions[None], axis=2)
        res[f"detour_pairs_{label}"] = float(np.mean(d[np.triu_indices(len(d), 1)] > straight[np.triu_indices(len(d), 1)] + 1e-9))
        t, c = time.perf_counter(), time.process_time()
        tour = order_tour_aco(
            d, ants=tc.ants, iterations=tc.iterations, alpha=tc.alpha, beta=tc.beta, rho=tc.rho, q=tc.q,
            polish=True, closed=tc.closed, seed=config.seed,
        )
        res[f"tour_s_{label}"] = time.perf_counter() - t
        res[f"tour_cpu_s_{label}"] = time.process_time() - c
        res[f"tour_mm_{label}"] = tour.length
        res[f"aco_before_polish_mm_{label}"] = tour.info["aco_length"]
        t = time.perf_counter()
        plain = order_tour_aco(
            d, ants=tc.ants, iterations=tc.iterations, alpha=tc.alpha, beta=tc.beta, rho=tc.rho, q=tc.q,
            polish=False, closed=tc.closed, seed=config.seed,
        )
        res[f"plain_aco_s_{label}"] = time.perf_counter() - t
        res[f"plain_aco_mm_{label}"] = plain.length
        res[f"plain_over_polished_{label}"] = plain.length / tour.length
        ref = reference_tour_ortools(d, closed=tc.closed, time_limit_s=reference_time_limit_s)
        if ref is not None:
            ref_len = tour_length(d, ref, closed=tc.closed)
            res[f"ortools_mm_{label}"] = ref_len
            res[f"ratio_vs_ortools_{label}"] = tour.length / ref_len
        # the legs of the tour, as the pipeline will export them
        t = time.perf_counter()
        legs = tour_legs(grid, positions, tour.order, mesh_scene_or_mesh=scene, closed=tc.closed, clearance_mm=clearance)
        res[f"legs_s_{label}"] = time.perf_counter() - t
        nxt = np.roll(tour.order, -1)
        res[f"detour_legs_{label}"] = int(sum(len(w) > 2 for w in legs))
        res[f"leg_vs_matrix_max_abs_mm_{label}"] = float(
            max(abs(polyline_length(w) - d[a, b]) for w, a, b in zip(legs, tour.order, nxt))
        )
    if measurable_face_index is None:
        t = time.perf_counter()
        measurable_face_index = approximate_measurable_faces(mesh, poses, config.camera)
        res["measurable_approx_s"] = time.perf_counter() - t
    mc = config.masks
    t, c = time.perf_counter(), time.process_time()
    masks = render_masks(
        scene, poses, measurable_face_index, fov_h_deg=config.camera.fov_h_deg, fov_v_deg=config.camera.fov_v_deg,
        width_px=mc.width_px, height_px=mc.height_px, sigma_px=mc.sigma_px,
        vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces),
    )
    res["masks_s"] = time.perf_counter() - t
    res["masks_cpu_s"] = time.process_time() - c
    res["mask_resolution"] = f"{mc.width_px}x{mc.height_px}"
    res["mask_mean_fill"] = float(masks.mean())
    return res


def _children_cpu() -> float:
    u = resource.getrusage(resource.RUSAGE_CHILDREN)
    return u.ru_utime + u.ru_stime


def format_table(results: dict) -> str:
    """The measured values beside the study's, as a text table."""
    r = results

    def s(key, fmt="{:.1f} s"):
        return fmt.format(r[key]) if key in r else "-"

    rows = [
        ("viewpoints", str(r.get("viewpoints", "-")), str(STUDY["viewpoints"])),
        ("grid", f"{r.get('grid_points')}: {s('grid_s_clearance0')} (clearance 0), {s('grid_s_default')} (default)", STUDY["grid_points"] + ", time not given"),
        ("distance matrix", f"{s('distance_s_clearance0')} / {s('distance_s_default')} on {r.get('workers')} processes", "120 min"),
        ("  (CPU, all workers)", f"{s('distance_cpu_s_clearance0')} / {s('distance_cpu_s_default')}", "-"),
        ("pairs needing a detour", f"{s('detour_pairs_clearance0', '{:.0%}')} / {s('detour_pairs_default', '{:.0%}')}", "-"),
        ("tour (ACO + polish)", f"{s('tour_s_clearance0')} / {s('tour_s_default')}", "60 min (ACO)"),
        ("plain ACO", f"{s('plain_aco_s_clearance0')}", "60 min"),
        ("tour length, clearance 0", s("tour_mm_clearance0", "{:,.1f} mm"), f"{STUDY['tour_length_mm']:,.1f} mm"),
        ("tour length, default clearance", s("tour_mm_default", "{:,.1f} mm"), "-"),
        ("tour / OR-Tools GLS", f"{s('ratio_vs_ortools_clearance0', '{:.4f}')} / {s('ratio_vs_ortools_default', '{:.4f}')}", "-"),
        ("plain ACO / polished", f"{s('plain_over_polished_clearance0', '{:.4f}')} / {s('plain_over_polished_default', '{:.4f}')}", "-"),
        ("detour legs in the tour", f"{r.get('detour_legs_clearance0', '-')} / {r.get('detour_legs_default', '-')}", "-"),
        ("tour legs (waypoints)", f"{s('legs_s_clearance0')} / {s('legs_s_default')}", "-"),
        (f"masks {r.get('mask_resolution', '')}", f"{s('masks_s')} (CPU {s('masks_cpu_s')})", "time not given"),
    ]
    w0 = max(len(a) for a, _, _ in rows)
    w1 = max(len(b) for _, b, _ in rows)
    lines = [f"{'':{w0}}  {'viewplan (clearance 0 / default)':{w1}}  study (i7-9700)", "-" * (w0 + w1 + 20)]
    lines += [f"{a:{w0}}  {b:{w1}}  {c}" for a, b, c in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("part", nargs="?", default=str(Path(__file__).resolve().parents[2] / "shared" / "parts" / "bunny_45k.ply"))
    ap.add_argument("--poses", type=int, default=400)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--reference-s", type=int, default=30)
    args = ap.parse_args(argv)
    mesh = trimesh.load(args.part, force="mesh")
    config = PlanConfig()
    poses, _ = make_bench_poses(
        mesh, count=args.poses, scan_distance_mm=config.camera.scan_distance_mm,
        sphere_radius_mm=config.camera.sphere_radius_mm, seed=config.seed,
    )
    res = run_ordering_bench(mesh, poses, config, workers=args.workers, reference_time_limit_s=args.reference_s)
    print(format_table(res))
    for k, v in res.items():
        print(f"{k} = {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
