"""Benchmark section ``ordering``: grid, distance matrix, tour and masks on the bunny, beside the study (4.4, 4.5, 5.4).

    python -m bench.run --only ordering      (or: python -m bench.ordering [PART])

The pipeline plans the part (`bench.pipeline.run_pipeline`) with the study's settings,
Method 1 feeding the tour (under the radial depth-of-view reading its count, about 440,
is the closest to the study's 382-402 viewpoints), once with the default clearance and
once with clearance 0 (the study's grid); every stage's time is the one its artifact
stores.  On the very matrix the tour stage ordered, the tour is then compared with two
references, each over several seeds with its run time:

* LKH-3 (``elkai``, a benchmark-only dependency: its licence is non-commercial), on the
  matrix in micrometres rounded to integers (LKH needs integer weights); a seed is a
  random relabelling of the stops, as elkai exposes no seed;
* OR-Tools routing with guided local search, the matrix (micrometres) registered on the
  C++ side (``RegisterTransitMatrix``, no Python callback per arc), a time limit per solve;
  a seed is again a relabelling.

Our own tour runs through the tour stage's body (``order_tour_task.fn``) with each seed.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from bench.pipeline import artifacts, read_array, run_pipeline, stage_attrs
from viewplan.study import study

__all__ = ["ordering_config", "reference_tour_lkh", "reference_tour_ortools", "compare_tours", "run_section", "format_table"]

#: micrometres per millimetre: the integer scale of the references' matrices
SCALE = 1000.0


def ordering_config(dov_mode: str = "radial", clearance_mm: float | None = None, seed: int = 0):
    """The study's settings, Method 1 feeding the tour, with a depth-of-view reading and clearance."""
    from viewplan.config import PlanConfig

    grid = {} if clearance_mm is None else {"clearance_mm": clearance_mm}
    return PlanConfig(seed=seed).updated(camera={"dov_mode": dov_mode}, selection={"method": "greedy"}, grid=grid)


def _integer_matrix(distance: np.ndarray, closed: bool) -> np.ndarray:
    """The matrix in micrometres, rounded; an open path gets a dummy stop at distance 0 (its tour, cut there, is the path)."""
    d = np.asarray(distance, dtype=np.float64)
    if not np.all(np.isfinite(d)):
        raise ValueError("the distance matrix has unreachable pairs (inf): no reference tour")
    if not closed:
        d = np.pad(d, ((0, 1), (0, 1)))
    return np.rint(d * SCALE).astype(np.int64)


def _cut(order: list[int], n: int, closed: bool) -> np.ndarray:
    """A reference's cyclic order as stops 0..n-1 (the dummy removed and the path opened there)."""
    order = [int(i) for i in order]
    if len(order) > 1 and order[0] == order[-1]:
        order = order[:-1]
    if not closed:
        k = order.index(n)
        order = order[k + 1 :] + order[:k]
    return np.asarray(order, dtype=np.int64)


def reference_tour_lkh(distance: np.ndarray, *, closed: bool = True, runs: int = 10, seed: int = 0) -> tuple[np.ndarray, float]:
    """LKH-3 through elkai on the integer matrix; (order, seconds).

    Raises ImportError when elkai is not installed (``pip install -e ".[test]"``).
    """
    import elkai

    n = len(distance)
    di = _integer_matrix(distance, closed)
    perm = np.random.default_rng(seed).permutation(len(di))  # relabelled stop r is stop perm[r]
    t0 = time.perf_counter()
    order = elkai.DistanceMatrix(di[np.ix_(perm, perm)].tolist()).solve_tsp(runs=int(runs))
    seconds = time.perf_counter() - t0
    return _cut([int(perm[i]) for i in order], n, closed), seconds


def reference_tour_ortools(distance: np.ndarray, *, closed: bool = True, time_limit_s: int = 30, seed: int = 0) -> tuple[np.ndarray, float]:
    """OR-Tools routing, guided local search, the matrix registered on the C++ side; (order, seconds).

    Raises ImportError when OR-Tools is not installed.
    """
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    n = len(distance)
    di = _integer_matrix(distance, closed)
    perm = np.random.default_rng(seed).permutation(len(di))
    m = di[np.ix_(perm, perm)]
    manager = pywrapcp.RoutingIndexManager(len(m), 1, 0)
    routing = pywrapcp.RoutingModel(manager)
    transit = routing.RegisterTransitMatrix(m.tolist())
    routing.SetArcCostEvaluatorOfAllVehicles(transit)
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    params.time_limit.seconds = int(time_limit_s)
    t0 = time.perf_counter()
    sol = routing.SolveWithParameters(params)
    seconds = time.perf_counter() - t0
    if sol is None:
        raise RuntimeError("OR-Tools found no tour")
    idx, order = routing.Start(0), []
    while not routing.IsEnd(idx):
        order.append(int(perm[manager.IndexToNode(idx)]))
        idx = sol.Value(routing.NextVar(idx))
    return _cut(order, n, closed), seconds


def _ref(run_dir: Path, entry: dict) -> dict:
    return {"stage": entry["task"], "key": entry["key"], "path": str(Path(run_dir) / entry["path"]), "hash": entry["content_hash"]}


def compare_tours(run_dir: Path, config, *, seeds: int = 3, lkh_runs: int = 10, ortools_s: int = 30) -> dict:
    """Our tour (the tour stage's body) and the two references on the run's own distance matrix, per seed.

    Returns per method a list of ``{"seed", "length_mm", "seconds"}`` and the best of each.
    """
    from tasks import store
    from tasks.tour import order_tour_task
    from viewplan.ordering.tour import tour_length

    (dist,) = artifacts(run_dir, "distances")
    d = read_array(run_dir, dist, "matrix")
    closed = bool(config.tour.closed)
    tour_params = config.tour.model_dump(exclude={"home_mm"})
    out: dict = {"stops": int(len(d)), "closed": closed, "ours": [], "lkh": [], "ortools": [], "plain_aco": []}
    for seed in range(seeds):
        ref = order_tour_task.fn(str(run_dir), _ref(run_dir, dist), tour_params, config.tour.home_mm is not None, config.seed + seed)
        a = store.read_attrs(ref)["attrs"]
        out["ours"].append({"seed": config.seed + seed, "length_mm": float(a["length_mm"]), "seconds": float(a["seconds"])})
        if seed == 0:  # the study's ACO without our polish, same seed
            plain = order_tour_task.fn(str(run_dir), _ref(run_dir, dist), {**tour_params, "polish": False}, config.tour.home_mm is not None, config.seed)
            p = store.read_attrs(plain)["attrs"]
            out["plain_aco"].append({"seed": config.seed, "length_mm": float(p["length_mm"]), "seconds": float(p["seconds"])})
        for name, solve in (("lkh", lambda s: reference_tour_lkh(d, closed=closed, runs=lkh_runs, seed=s)),
                            ("ortools", lambda s: reference_tour_ortools(d, closed=closed, time_limit_s=ortools_s, seed=s))):
            try:
                order, seconds = solve(seed)
            except ImportError as exc:
                out[f"{name}_missing"] = str(exc)
                continue
            assert sorted(order.tolist()) == list(range(len(d))), f"{name} returned no permutation"
            out[name].append({"seed": seed, "length_mm": float(tour_length(d, order, closed=closed)), "seconds": seconds})
    for name in ("ours", "lkh", "ortools", "plain_aco"):
        if out[name]:
            out[f"{name}_best_mm"] = min(r["length_mm"] for r in out[name])
    if out["ours"] and out["lkh"]:
        out["ours_over_lkh"] = [o["length_mm"] / out["lkh_best_mm"] for o in out["ours"]]
    if out["ours"] and out["ortools"]:
        out["ours_over_ortools"] = [o["length_mm"] / out["ortools_best_mm"] for o in out["ours"]]
    return out


def _stage(summary: dict, stage: str) -> float:
    return float(summary["stage_seconds"].get(stage, float("nan")))


def run_section(part_path: str, out_dir: str | Path, *, dov_mode: str = "radial", seeds: int = 3,
                ortools_s: int = 30, lkh_runs: int = 10) -> dict:
    """Plan with the default clearance and with 0, compare the tours; print the table."""
    res: dict = {"dov_mode": dov_mode}
    for label, clearance in (("default", None), ("clearance0", 0.0)):
        config = ordering_config(dov_mode, clearance)
        run = run_pipeline("plan", part_path, config, out_dir)
        if run.error:
            res[f"error_{label}"] = run.error
            continue
        s, rd = run.summary, run.run_dir
        res["viewpoints"] = s.get("selected_count")
        res["grid_points"] = f"{config.grid.points_per_axis}^3"
        for stage in ("grid", "distance_rows", "distances", "tour", "toolpath", "mask_chunk", "masks"):
            res[f"{stage}_s_{label}"] = _stage(s, stage)
        res[f"distance_cpu_s_{label}"] = float(sum(a["seconds"] for a in stage_attrs(rd, "distance_rows")))
        res[f"distance_chunks_{label}"] = len(artifacts(rd, "distance_rows"))
        res[f"tour_mm_{label}"] = s.get("tour_length_mm")
        res[f"detour_legs_{label}"] = s.get("detour_legs")
        res[f"rerouted_legs_{label}"] = s.get("rerouted_legs")
        res[f"legs_below_{label}"] = s.get("legs_below_clearance")
        res[f"min_clearance_mm_{label}"] = s.get("min_clearance_mm")
        res[f"required_clearance_mm_{label}"] = s.get("required_clearance_mm")
        d = read_array(rd, artifacts(rd, "distances")[0], "matrix")
        iu = np.triu_indices(len(d), 1)
        res[f"tours_{label}"] = compare_tours(rd, config, seeds=seeds, lkh_runs=lkh_runs, ortools_s=ortools_s)
        res[f"matrix_mean_mm_{label}"] = float(d[iu].mean()) if iu[0].size else 0.0
        mc = config.masks
        res["mask_resolution"] = f"{mc.width_px}x{mc.height_px}"
    print(f"== Ordering and masks: Method 1 selection, {dov_mode} DoV, {res.get('viewpoints')} viewpoints "
          f"(study: Method 3's {study('tour_viewpoints')}) ==")
    print(format_table(res))
    print()
    return res


def _runs(rows: list[dict]) -> str:
    return ", ".join(f"{r['length_mm']:,.1f} mm in {r['seconds']:.1f} s" for r in rows) or "-"


def format_table(r: dict) -> str:
    """The measured values beside the study's, as a text table; then the tours per seed."""

    def s(key, fmt="{:.1f} s"):
        v = r.get(key)
        return fmt.format(v) if v is not None else "-"

    rows = [
        ("viewpoints", str(r.get("viewpoints", "-")), str(study("tour_viewpoints"))),
        ("grid", f"{r.get('grid_points')}: {s('grid_s_clearance0')} (clearance 0), {s('grid_s_default')} (default)",
         f"{study('grid_points')}, time not given"),
        ("distance matrix (wall)", f"{s('distance_rows_s_clearance0')} / {s('distance_rows_s_default')}",
         f"{study('distance_matrix_s') / 60:.0f} min"),
        ("  (sum of the chunks' compute)", f"{s('distance_cpu_s_clearance0')} / {s('distance_cpu_s_default')}", "-"),
        ("tour stage (ACO + polish)", f"{s('tour_s_clearance0')} / {s('tour_s_default')}", f"{study('aco_s') / 60:.0f} min (ACO)"),
        ("tour length, clearance 0", s("tour_mm_clearance0", "{:,.1f} mm"), f"{study('tour_length_mm'):,.1f} mm"),
        ("tour length, default clearance", s("tour_mm_default", "{:,.1f} mm"), "-"),
        ("detour legs in the tour", f"{r.get('detour_legs_clearance0', '-')} / {r.get('detour_legs_default', '-')}", "-"),
        ("legs re-routed / below the clearance",
         f"{r.get('rerouted_legs_clearance0', '-')}, {r.get('legs_below_clearance0', '-')} / "
         f"{r.get('rerouted_legs_default', '-')}, {r.get('legs_below_default', '-')}", "-"),
        ("closest leg to the part (promised)",
         f"{s('min_clearance_mm_default', '{:.2f} mm')} (>= {s('required_clearance_mm_default', '{:.2f} mm')})", "-"),
        ("tool path stage", f"{s('toolpath_s_clearance0')} / {s('toolpath_s_default')}", "-"),
        (f"masks {r.get('mask_resolution', '')}", f"{s('mask_chunk_s_default')}", "time not given"),
    ]
    w0 = max(len(a) for a, _, _ in rows)
    w1 = max(len(b) for _, b, _ in rows)
    lines = [f"{'':{w0}}  {'viewplan (clearance 0 / default)':{w1}}  study (i7-9700)", "-" * (w0 + w1 + 20)]
    lines += [f"{a:{w0}}  {b:{w1}}  {c}" for a, b, c in rows]
    for label in ("clearance0", "default"):
        t = r.get(f"tours_{label}")
        if not t:
            if f"error_{label}" in r:
                lines.append(f"{label}: the plan failed: {r[f'error_{label}']}")
            continue
        lines.append(f"tours on the {label} matrix ({t['stops']} stops, {'closed' if t['closed'] else 'open'}), per seed:")
        lines.append(f"  ours (ACO + polish)        {_runs(t['ours'])}")
        lines.append(f"  study's ACO, no polish     {_runs(t['plain_aco'])}")
        lines.append(f"  LKH-3 (elkai, 10 runs)     {_runs(t['lkh'])}" + (f"  [{t['lkh_missing']}]" if "lkh_missing" in t else ""))
        lines.append(f"  OR-Tools GLS (C++ matrix)  {_runs(t['ortools'])}" + (f"  [{t['ortools_missing']}]" if "ortools_missing" in t else ""))
        if "ours_over_lkh" in t:
            lines.append(f"  ours / best LKH-3          {', '.join(f'{x:.4f}' for x in t['ours_over_lkh'])}")
        if "ours_over_ortools" in t:
            lines.append(f"  ours / best OR-Tools       {', '.join(f'{x:.4f}' for x in t['ours_over_ortools'])}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("part", nargs="?", default=str(Path(__file__).resolve().parents[2] / "shared" / "parts" / "bunny_45k.ply"))
    ap.add_argument("--out", default=None, help="output folder of the runs (default: a temporary one)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--reference-s", type=int, default=30, help="OR-Tools' time limit per solve")
    args = ap.parse_args(argv)
    import tempfile

    out = args.out or tempfile.mkdtemp(prefix="viewplan-bench-")
    run_section(args.part, out, seeds=args.seeds, ortools_s=args.reference_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
