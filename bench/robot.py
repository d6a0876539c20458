"""Benchmark section ``robot``: the cell's coverage with setups, and the robot in the loop.

    python -m bench.run --only robot          (or: python -m bench.robot)

The cells' table plans every case end to end through the CLI (`viewplan plan part --config
robot.toml`, the file holding only the case's ``[robot]`` section: every other setting is the
default a user gets) and prints, from ``summary.json``: the area measured without the arm, with
the arm in one setup and with setups, the tool-limited bounds (this table; any setup), setups
used, viewpoints and cycle time per setup, the total with the setup cost, the reach time.

Cells (every one the default cell of its ``[robot]`` section, `viewplan.robot.config`):

* the bunny (``bunny_45k.ply``) with the study's camera (20 mm scanning distance, 120 x 120 deg)
  for a UR5e: the arm's base on the table (z = 0), the part's bounding-box bottom centre on the
  table at (-450, 0, 0) mm in the DH base frame, camera 100 mm out along the flange's +Z, camera
  body a capsule of radius 25 mm from the flange to 25 mm behind the optical centre, no keep-out
  boxes, dwell 0.5 s per image, closed tour (from and back to the default home in the CLI cases since the programs start there;
  the in-process tour section below plans without home);
* the same with a turntable (axis z through the part's bottom centre, 45 deg steps, 60 deg/s);
* NIST CTC-03 (``nist_ctc03_bracket.stl``, 303 x 485 x 163 mm) for a UR10e (part at
  (-650, 0, 0) mm, moved out along x by the default placement rule if needed).

The stages run in-process through their task bodies (``task.fn``: no Prefect engine, no CLI),
as the flow wires them: candidates (with the top-up), visibility chunks, reach, the reduced
matrix with and without the unreachable viewpoints, Method 1, and the default "best" (Method 1
and the exact stage with its default, deterministic limits; the smallest full cover).  The
Cartesian order of the best selection comes from the tour stage's solver (ACO + local search,
`viewplan.ordering.tour.order_tour_aco`, the configuration's defaults) on the Euclidean distances
between the camera origins (the benchmark skips the occupancy grid the pipeline routes on);
then `viewplan.robot.pipeline.plan_robot_tour`: ``cartesian_nearest`` (the Cartesian order, the
nearest next configuration), ``cartesian_dp`` (the Cartesian order, configurations by dynamic
programming), ``joint_space`` (the joint-space ordering (DP + local search over order and configurations)), its legs planned and
replanned, with the real leg times of the chosen tour.  Each cycle time is given twice: the
trapezoid model's estimate the ordering optimises ("est"), and the real one after every leg of
that tour is planned collision-free (retract/RRT detours included, "planned"; the legs of the two
Cartesian-order tours are planned the same way, `viewplan.robot.motion.plan_legs`).  Times are wall-clock on this
machine (2 cores, shared).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["CASES", "run_case", "run_section", "run_cell_section", "run_tour_section", "format_table",
           "format_cell_table"]

ROOT = Path(__file__).resolve().parents[1]
PARTS = ROOT.parent / "shared" / "parts"

#: (label, part file, [robot] section)
CASES = (
    ("bunny / UR5e", "bunny_45k.ply", {"model": "ur5e"}),
    ("bunny / UR5e + turntable", "bunny_45k.ply", {"model": "ur5e", "turntable": {}}),
    ("NIST CTC-03 / UR10e", "nist_ctc03_bracket.stl", {"model": "ur10e"}),
)


class _Candidates:
    """Candidate and visibility artifacts of one part (shared by the cells on that part)."""

    def __init__(self, part_path: Path, out: Path, config) -> None:
        from tasks import store
        from tasks.part import load_part_task
        from tasks.viewpoints import check_validity_task, compute_poses_task, sample_surface_task, select_seeds_task
        from tasks.visibility import cast_visibility_chunk_task, topup_candidates_task, visibility_chunks
        from viewplan.coverage.visibility import ViewCriteria

        t0 = time.perf_counter()
        cam, s = config.camera, config.sampling
        self.run_dir = run_dir = str(out / part_path.stem)
        mesh = {**config.mesh.model_dump(), "max_edge_mm_resolved": config.resolved_max_edge_mm()}
        self.part = part = load_part_task.fn(run_dir, str(part_path), store.hash_file(part_path), mesh, cam.scan_distance_mm)
        samples = sample_surface_task.fn(run_dir, part, s.rule, s.seed_fraction, config.candidate_spacing(), config.seed)
        seeds = select_seeds_task.fn(run_dir, part, samples, s.rule)
        poses = compute_poses_task.fn(run_dir, part, seeds, cam.scan_distance_mm)
        validity = check_validity_task.fn(run_dir, part, seeds, poses, cam.sphere_radius_mm)
        criteria = ViewCriteria.from_camera(cam).__dict__
        chunk = config.visibility.chunk_viewpoints
        chunks = [cast_visibility_chunk_task.fn(run_dir, part, poses, validity, span, criteria)
                  for span in visibility_chunks(validity["meta"]["valid"], chunk)]
        if s.topup:
            topup = topup_candidates_task.fn(run_dir, part, seeds, poses, validity, chunks, config.topup_spacing_mm(),
                                             cam.scan_distance_mm, cam.sphere_radius_mm, config.seed)
            extra = visibility_chunks(topup["meta"]["valid"], chunk, start=validity["meta"]["valid"])
            chunks += [cast_visibility_chunk_task.fn(run_dir, part, topup, topup, span, criteria) for span in extra]
            poses = validity = topup
        self.poses, self.validity, self.chunks = poses, validity, chunks
        self.seconds = time.perf_counter() - t0


def _selections(c: _Candidates, reach: dict | None, config) -> tuple[dict, int, int, dict]:
    """The reduced matrix, Method 1's count, the best full cover's count and its artifact."""
    from tasks import store
    from tasks.selection import choose_selection_task
    from tasks.selection_greedy import select_greedy_task
    from tasks.selection_exact import lower_bound_task, reduce_cover_task, select_exact_task
    from tasks.visibility import assemble_visibility_task

    sel = config.selection
    vis = assemble_visibility_task.fn(c.run_dir, c.part, c.validity, c.chunks, reach)
    greedy = select_greedy_task.fn(c.run_dir, c.part, vis)
    # the default "best": Method 1 and the exact stage (local search, bound, MIP where small), its default limits
    exact_cfg = sel.exact.model_dump()
    reduction = reduce_cover_task.fn(c.run_dir, vis, config.execution.memory_gb)
    bound = lower_bound_task.fn(c.run_dir, vis, reduction, exact_cfg, config.execution.memory_gb)
    exact = select_exact_task.fn(c.run_dir, c.part, vis, reduction, [greedy], exact_cfg, None, config.execution.memory_gb,
                                 config.seed)
    best = choose_selection_task.fn(c.run_dir, vis, [greedy, exact], "best", bound, exact_cfg, config.seed)
    return vis, int(store.read_attrs(greedy)["attrs"]["count"]), int(store.read_attrs(best)["attrs"]["count"]), best


def _cartesian_order(c: _Candidates, vis: dict, selection: dict, config) -> np.ndarray:
    from tasks._stops import selected_poses
    from viewplan.ordering.tour import order_tour_aco

    origins = selected_poses(c.poses, vis, selection)[:, :3, 3]
    d = np.linalg.norm(origins[:, None] - origins[None], axis=2)
    t = config.tour
    return order_tour_aco(d, ants=t.ants, iterations=t.iterations, alpha=t.alpha, beta=t.beta, rho=t.rho, q=t.q,
                          polish=t.polish, closed=t.closed, seed=config.seed).order


def run_case(label: str, c: _Candidates, robot: dict, config, no_arm: tuple[int, int]) -> dict:
    """One cell on one part's candidates: the row of the table (a dict of figures)."""
    from tasks import store
    from tasks.robot import cell_for, reach_task
    from viewplan.robot.ordering import tour_joint_space
    from viewplan.robot.motion import axis_limits, plan_legs
    from viewplan.robot.pipeline import plan_robot_tour

    cfg = config.updated(robot=robot)
    robot_d = cfg.robot.model_dump()
    cam = cfg.camera
    t0 = time.perf_counter()
    reach = reach_task.fn(c.run_dir, c.part, c.poses, c.validity, robot_d, cam.fov_h_deg, cam.fov_v_deg)
    reach_wall = time.perf_counter() - t0
    ra = store.read_attrs(reach)["attrs"]
    vis, m1, best_n, best = _selections(c, reach, cfg)
    # the chosen stops' configurations, as robot_tour_task builds them
    cell = cell_for(c.part, robot_d)
    cand = store.read_artifact(vis, ["viewpoint_candidate"])["viewpoint_candidate"]
    ids = cand[store.read_artifact(best, ["selected_index"])["selected_index"]]
    r = store.read_artifact(reach, ["candidate", "q", "reason", "config_turn_deg"])
    row = np.searchsorted(r["candidate"], ids)
    valid = r["reason"][row] == 0
    q = r["q"][row]
    if cell.turntable is not None:
        q = np.concatenate([q, np.broadcast_to(np.radians(r["config_turn_deg"])[None, :, None], q.shape[:2] + (1,))], 2)
    configs = np.where(valid[..., None], q, 0.0)
    order = _cartesian_order(c, vis, best, cfg)
    t1 = time.perf_counter()
    _, _, v, a = axis_limits(cell, configs.shape[2])
    tour_joint_space(configs, valid, v, a, initial_order=order, dwell_s=cfg.robot.dwell_s)
    ordering_s = time.perf_counter() - t1
    t2 = time.perf_counter()
    rt = plan_robot_tour(cell, configs, valid, ids, cartesian_order=order, dwell_s=cfg.robot.dwell_s,
                         retract_mm=cfg.robot.retract_mm, seed=cfg.robot.planner_seed, iterations=cfg.robot.planner_iterations)
    plan_s = time.perf_counter() - t2
    statuses = [leg.status for leg in rt.legs]
    # the baselines' legs planned the same way, for their real cycle times
    real = {}
    for name, t in (("cartesian_nearest", rt.cartesian_nearest), ("cartesian_dp", rt.cartesian_dp)):
        legs = plan_legs(cell, configs[t.order, t.config_index], closed=True, retract_mm=cfg.robot.retract_mm,
                         seed=cfg.robot.planner_seed, iterations=cfg.robot.planner_iterations)
        real[name] = sum(leg.time_s for leg in legs) + cfg.robot.dwell_s * len(t.order)
    return {
        "case": label, "candidates": int(ra["candidates"]), "reachable": int(ra["reachable"]),
        "reachable_pct": 100.0 * ra["reachable_fraction"], "by_reason": ra["by_reason"],
        "configs_per_candidate": int(ra["configurations_per_candidate"]),
        "reach_s": float(ra["reach_seconds"]), "reach_task_s": reach_wall,
        "greedy_no_arm": no_arm[0], "best_no_arm": no_arm[1], "greedy_arm": m1, "best_arm": best_n,
        "measurable_pct_arm": 100.0 * vis["meta"]["measurable_area_fraction"],
        "cycle_nearest_s": rt.cartesian_nearest.cycle_time_s, "cycle_dp_s": rt.cartesian_dp.cycle_time_s,
        "cycle_nearest_planned_s": real["cartesian_nearest"], "cycle_dp_planned_s": real["cartesian_dp"],
        "cycle_joint_est_s": rt.joint_space.cycle_time_s, "cycle_joint_s": rt.chosen.cycle_time_s, "motion_joint_s": rt.chosen.motion_time_s, "ordering_s": ordering_s,
        "plan_s": plan_s, "legs": len(statuses), "replanned": sum(s in ("retract", "rrt") for s in statuses),
        "unplannable": statuses.count("failed"),
    }


def _side_by_side(rows: list[dict], label_w: int, col_w: int):
    """A table with one column per case: its lines (the header row) and ``add(label, fmt)``,
    which appends the row ``fmt(case row)`` per case ('-' for a case that failed)."""
    lines = [f"{'':{label_w}s}" + "".join(f"{r['case']:>{col_w}s}" for r in rows)]

    def add(label, fmt):
        lines.append(f"{label:{label_w}s}" + "".join(f"{(fmt(r) if 'error' not in r else '-'):>{col_w}s}" for r in rows))

    return lines, add


def format_table(rows: list[dict], extra: dict[str, dict]) -> str:
    """The side-by-side table (one column per case)."""
    if not rows:
        return "(no rows)"
    lines, add = _side_by_side(rows, 52, max(26, max(len(r["case"]) for r in rows) + 2))

    add("part: candidates generated (s)", lambda r: f"{extra[r['case']]['candidates_s']:.1f}")
    add("valid candidates checked", lambda r: f"{r['candidates']:,}")
    add("configurations per candidate", lambda r: f"{r['configs_per_candidate']}")
    add("reachable candidates", lambda r: f"{r['reachable']:,} ({r['reachable_pct']:.1f} %)")
    for reason in ("tool_collides", "unreachable", "joint_limits", "singular", "arm_collides"):
        add(f"  rejected: {reason}", lambda r, k=reason: f"{r['by_reason'].get(k, 0):,}")
    add("reach stage (s; target <= 5 for the bunny)", lambda r: f"{r['reach_s']:.2f}")
    add("measurable area with the arm (%)", lambda r: f"{r['measurable_pct_arm']:.1f}")
    add("greedy (Method 1) without / with the arm", lambda r: f"{r['greedy_no_arm']} / {r['greedy_arm']}")
    add("best selection without / with the arm", lambda r: f"{r['best_no_arm']} / {r['best_arm']}")
    add("cycle cartesian_nearest: est / planned (s)",
        lambda r: f"{r['cycle_nearest_s']:.1f} / {r['cycle_nearest_planned_s']:.1f}")
    add("cycle cartesian_dp: est / planned (s)", lambda r: f"{r['cycle_dp_s']:.1f} / {r['cycle_dp_planned_s']:.1f}")
    add("cycle joint_space: est / planned (s)", lambda r: f"{r['cycle_joint_est_s']:.1f} / {r['cycle_joint_s']:.1f}")
    add("  joint_space / cartesian_nearest, est / planned (target <= 0.85)",
        lambda r: f"{r['cycle_joint_est_s'] / r['cycle_nearest_s']:.3f} / {r['cycle_joint_s'] / r['cycle_nearest_planned_s']:.3f}")
    add("  joint_space <= cartesian_dp, est / planned",
        lambda r: ("yes" if r["cycle_joint_est_s"] <= r["cycle_dp_s"] + 1e-9 else "NO") + " / "
        + ("yes" if r["cycle_joint_s"] <= r["cycle_dp_planned_s"] + 1e-9 else "NO"))
    add("joint-space ordering (s)", lambda r: f"{r['ordering_s']:.2f}")
    add("ordering + leg planning (s)", lambda r: f"{r['plan_s']:.2f}")
    add("legs replanned / unplannable / all", lambda r: f"{r['replanned']} / {r['unplannable']} / {r['legs']}")
    return "\n".join(lines)


def _robot_toml(robot: dict) -> str:
    """A configuration file holding only a ``[robot]`` section (every other setting the default)."""
    lines = ["[robot]"]
    tables = []
    for k, v in robot.items():
        if isinstance(v, dict):
            tables.append(f"[robot.{k}]\n" + "".join(f"{a} = {json.dumps(b)}\n" for a, b in v.items()))
        else:
            lines.append(f"{k} = {json.dumps(v)}")
    return "\n".join(lines) + "\n" + "".join(tables)


def _objects_toml(objects) -> str:
    return "".join("[[robot.objects]]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in o.items()) for o in objects)


def run_cell_case(label: str, part: Path, robot: dict, out: Path, *, objects=()) -> dict:
    """One cell planned through the CLI with the defaults (`viewplan plan`), its summary's robot figures.

    ``objects`` are ``[[robot.objects]]`` tables (dicts of their keys), written after the section.
    """
    out.mkdir(parents=True, exist_ok=True)
    cfg = out / "robot.toml"
    cfg.write_text(_robot_toml(robot) + _objects_toml(objects))
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "flows.cli", "plan", str(part), "--config", str(cfg), "--out",
                           str(out / "runs"), "--quiet"], cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return {"case": label, "error": (proc.stderr.strip().splitlines() or ["?"])[-1], "wall_s": wall}
    (summary_path,) = list((out / "runs").glob("*/summary.json"))
    s = json.loads(summary_path.read_text())
    r = s["robot"]
    setups = r.get("setups") or {"per_setup": [], "measured_area_fraction": r["measurable_area_fraction"],
                                 "total_time_s": r.get("cycle_time_s", 0.0), "setup_cost_s": 0.0}
    return {"case": label, "wall_s": wall, "run_dir": str(summary_path.parent), "no_arm_pct": 100 * r["no_arm_measurable_area_fraction"],
            "one_setup_pct": 100 * r["measurable_area_fraction"], "setups_pct": 100 * setups["measured_area_fraction"],
            "tool_table_pct": 100 * r["tool_limited_area_fraction"],
            "tool_any_pct": 100 * r["tool_limited_any_setup_area_fraction"],
            "setups": setups["per_setup"], "total_s": setups["total_time_s"], "setup_cost_s": setups["setup_cost_s"],
            "reach_first_s": r.get("reach_first_seconds", r["reach_seconds"]), "reach_s": r["reach_seconds"],
            "alternatives": r.get("alternatives", {}), "selected": s["selected_count"], "bound": s.get("lower_bound"),
            "unplannable": sum(x["unplannable_legs"] for x in setups["per_setup"]) if setups["per_setup"] else
            r.get("unplannable_legs", 0)}


def format_cell_table(rows: list[dict]) -> str:
    """The cells' table: the area the cell measures in one setup and with setups, beside its limits."""
    rows_ok = [r for r in rows if "error" not in r]
    lines, add = _side_by_side(rows, 52, 30)

    add("measured area without the arm (%)", lambda r: f"{r['no_arm_pct']:.1f}")
    add("measured area with the arm, one setup (%)", lambda r: f"{r['one_setup_pct']:.1f}")
    add("  tool-limited bound, this table (%)", lambda r: f"{r['tool_table_pct']:.1f}")
    add("measured area with setups (%)", lambda r: f"{r['setups_pct']:.1f}")
    add("  tool-limited bound, any setup (%)", lambda r: f"{r['tool_any_pct']:.1f}")
    add("setups used", lambda r: f"{max(1, len(r['setups']))}")
    add("viewpoints per setup", lambda r: " + ".join(str(x["viewpoints"]) for x in r["setups"]) or "-")
    add("cycle time per setup (s)", lambda r: " + ".join(f"{x['cycle_time_s']:.0f}" for x in r["setups"]) or "-")
    add("total with the setup cost (s)", lambda r: f"{r['total_s']:.0f} ({r['setup_cost_s']:g} s/setup)")
    add("arm alternatives: lost points served / offered",
        lambda r: f"{r['alternatives'].get('reached', 0)} / {r['alternatives'].get('points', 0)}")
    add("reach of the candidates, first setup (s)", lambda r: f"{r['reach_first_s']:.2f}")
    add("legs that could not be planned", lambda r: f"{r['unplannable']}")
    add("whole plan, wall (s)", lambda r: f"{r['wall_s']:.0f}")
    for r in rows:
        if "error" in r:
            lines.append(f"{r['case']}: failed: {r['error']}")
    targets = {"bunny / UR5e": 95.0, "NIST CTC-03 / UR10e": 90.0}
    for r in rows_ok:
        if r["case"] in targets:
            t = targets[r["case"]]
            met = r["setups_pct"] >= t or r["tool_any_pct"] < t
            lines.append(f"target {r['case']}: >= {t:g} % measured, or the tool-limited bound below it: "
                         f"{r['setups_pct']:.1f} % (bound {r['tool_any_pct']:.1f} %) -> {'met' if met else 'MISSED'}")
    return "\n".join(lines)


def run_cell_section(out: str | Path, parts_dir: str | Path = PARTS, cases=CASES) -> list[dict]:
    """The cells' table: every case planned end to end with the defaults; prints the table."""
    rows = []
    for label, name, robot in cases:
        path = Path(parts_dir) / name
        if not path.is_file():
            print(f"skipping {label}: {path} not found", file=sys.stderr)
            continue
        print(f"  {label} (viewplan plan, defaults) ...", flush=True)
        rows.append(run_cell_case(label, path, robot, Path(out) / "cells" / label.replace(" ", "_").replace("/", "")))
    print("== The cell inspects the whole part: default settings, `viewplan plan` with a [robot] section ==")
    print(format_cell_table(rows))
    print(flush=True)
    return rows


def run_section(out: str | Path, parts_dir: str | Path = PARTS, cases=CASES) -> list[dict]:
    """The cells' table (end-to-end plans), then the robot-in-the-loop table (each part's candidates once, in-process)."""
    run_cell_section(out, parts_dir, cases)
    return run_tour_section(out, parts_dir, cases)


def run_tour_section(out: str | Path, parts_dir: str | Path = PARTS, cases=CASES) -> list[dict]:
    """Run every case (each part's candidates once), print the table, return the rows."""
    from viewplan.config import PlanConfig

    out = Path(out)
    config = PlanConfig()  # the defaults a user gets
    rows: list[dict] = []
    extra: dict[str, dict] = {}
    done: dict[str, tuple[_Candidates, tuple[int, int]]] = {}
    for label, name, robot in cases:
        path = Path(parts_dir) / name
        if not path.is_file():
            print(f"skipping {label}: {path} not found", file=sys.stderr)
            continue
        if name not in done:
            c = _Candidates(path, out, config)
            _, m1, best_n, _ = _selections(c, None, config)
            done[name] = (c, (m1, best_n))
        c, no_arm = done[name]
        print(f"  {label} ...", flush=True)
        rows.append(run_case(label, c, robot, config, no_arm))
        extra[label] = {"candidates_s": c.seconds}
    print("== Robot in the loop ==")
    print(format_table(rows, extra))
    print(flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.robot", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=None, help="output folder (default: a temporary folder)")
    ap.add_argument("--cells-only", action="store_true", help="only the cells' table (end-to-end plans)")
    args = ap.parse_args(argv)
    out = args.out or tempfile.mkdtemp(prefix="viewplan-bench-robot-")
    (run_cell_section if args.cells_only else run_section)(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
