"""Benchmark: every reference part and the NIST STEP files with the default settings.

    python -m bench.scale [--parts DIR] [--only NAME,NAME] [--out DIR] [--synthetic] [--no-faces-rule] [--json FILE]
    python -m bench.run --only scale

Each part is one ``viewplan plan`` in a child process (`bench.pipeline.run_pipeline`: the
CLI, flows, tasks and stage bodies a user runs; peak resident memory VmHWM is that run's
alone) with the default configuration: coverage on surface samples (``coverage.unit =
"samples"``, the mesh as read, no refinement), candidates by surface density with the
tilted top-up, ``best`` selection, the whole ordering and the masks; beside each, unless
``--no-faces-rule``, the study's per-face rule with refinement
(``coverage.unit = "faces"`` with ``mesh.max_edge_mm = "auto"``), labelled ``faces``.
Then the coverage tables of `bench.coverage` (convergence, invariance, tilt).  Units follow
``../shared/parts/README.md`` (`bench.parts.PARTS`).  A Prefect server started for the benchmark
serves every run (a cold CLI run into a new folder starts its own, 8-17 s overlapped with the
command line's checks: the ``trust`` line times one).  With ``--synthetic`` a part of about 5 M
faces (the 286k NIST frame refined to ``max_edge_mm = 0.47``), with its stage times, and the same
part on a local Dask cluster of
4 worker processes.  Times are wall-clock on this machine (2 cores).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.parts import PARTS, _input_file
from bench.pipeline import benchmark_server, run_pipeline

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PARTS = ROOT.parent / "shared" / "parts"
STEP_FILES = ("nist_ctc_01_asme1_rd.stp", "nist_ctc_03_asme1_rc.stp", "nist_ctc_05_asme1_rd.stp", "nist_ftc_06_asme1_rd.stp")
#: the targets on this machine
TARGET_S, TARGET_MB = 600.0, 6 * 1024.0
SYNTHETIC = ("nist_ftc08_frame_286k.ply", 0.47)
SYNTHETIC_TARGET_S, SYNTHETIC_TARGET_MB = 1200.0, 8 * 1024.0

HEADER = (f"{'part':28s} {'unit':7s} {'faces':>10s} {'units':>9s} {'cand.':>7s} {'valid':>7s} {'elements':>9s} "
          f"{'pairs':>12s} {'sel.':>5s} {'bound':>5s} {'gap %':>6s} {'meas. %':>8s} {'time s':>7s} {'peak MB':>8s}"
          f" {'legs<cl':>7s}  slowest stages")


def faces_rule():
    """The study's per-face rule with refinement on (``coverage.unit = "faces"``, ``mesh.max_edge_mm = "auto"``)."""
    from viewplan.config import PlanConfig

    return PlanConfig().updated(coverage={"unit": "faces"}, mesh={"max_edge_mm": "auto"})


def _row(name: str, read_as: str, run) -> str:
    if run.exit_code != 0:
        return f"{name:28s} {read_as:7s} failed: {run.error}"
    s = run.summary
    stages = sorted(s.get("stage_seconds", {}).items(), key=lambda kv: -kv[1])[:3]
    slow = ", ".join(f"{k} {v:.0f}" for k, v in stages)
    bound, count = s.get("lower_bound"), s.get("selected_count", 0)
    gap = "-" if not bound or not count else f"{100 * (count - bound) / count:.1f}"
    return (f"{name:28s} {s.get('coverage_unit', read_as):7s} {s['faces']:>10,} {s.get('coverage_units', s['faces']):>9,} "
            f"{s['candidates']:>7,} {s['valid_viewpoints']:>7,} {s.get('reduced_elements', 0):>9,} "
            f"{s.get('measurable_pairs', 0):>12,} {count:>5} {'-' if bound is None else bound:>5} {gap:>6} "
            f"{100 * s.get('measurable_area_fraction', 0.0):>8.3f} {run.wall_s:>7.1f} {run.peak_mb:>8.0f} "
            f"{_legs_below(s, run.run_dir):>7}  {slow}")


def _legs_below(summary: dict, run_dir: Path | None) -> str:
    """Tool-path legs below the promised clearance (0 on every part), '-' if not reported.

    The count of the independent check (`independent_legs_below`: every leg of ``toolpath.json``
    sampled every 0.25 mm against the run's part mesh, no code shared with the planner's own
    check), with the planner's own count after a slash where the two differ.
    """
    n = summary.get("legs_below_clearance")
    own = None if n is None else (len(n) if isinstance(n, list) else int(n))
    checked = None if run_dir is None else independent_legs_below(run_dir)
    if checked is None:
        return "-" if own is None else str(own)
    return str(checked) if own in (None, checked) else f"{checked}/{own}"


def independent_legs_below(run_dir: Path) -> int | None:
    """Legs of a run folder's tool path closer to its part than ``clearance.required_mm``, by
    `viewplan.ordering.legcheck` (0.25 mm samples, signed distance); None without a tool path."""
    import json

    import numpy as np

    from bench.pipeline import artifacts
    from tasks._io import load_mesh
    from viewplan.ordering.legcheck import leg_min_distances, toolpath_document_legs

    tp = run_dir / "toolpath.json"
    if not tp.is_file() or not (run_dir / "lineage.json").is_file():
        return None
    doc = json.loads(tp.read_text())
    part = next(iter(artifacts(run_dir, "part")), None)
    if part is None or "clearance" not in doc:
        return None
    mesh = load_mesh({"path": str(run_dir / part["path"]), "hash": part["content_hash"]})
    d = leg_min_distances(mesh, toolpath_document_legs(doc))
    return int(np.count_nonzero(d < doc["clearance"]["required_mm"]))


def _plan(path: Path, spec: dict, out: Path, config=None, extra: tuple[str, ...] = ()):
    from viewplan.config import PlanConfig

    args = list(extra)
    if spec.get("units") and spec["units"] != "mm":
        args += ["--units", spec["units"]]
    if spec.get("open"):
        args += ["--repair"]
    return run_pipeline("plan", _input_file(path, spec, out), config or PlanConfig(), out, extra_args=tuple(args))




def _cold_cli_seconds(part: Path, out: Path) -> tuple[float, int]:
    """A cold ``viewplan plan`` of the part into a new folder (the CLI starts its own server), end to end
    (<= 60 s)."""
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    folder = out / "cold"
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "flows.cli", "plan", str(part), "--out", str(folder), "--quiet"],
                          cwd=ROOT, env=env, capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - t0
    from flows.kept_server import stop_kept_server

    stop_kept_server(folder / ".viewplan" / "server")  # kept for a next plan by default: not after the benchmark
    return seconds, proc.returncode


def quality(parts_dir: Path, out: Path) -> dict:
    """The bunny's best selection with the default candidates against the study's rule."""
    from viewplan.config import PlanConfig

    bunny = parts_dir / "bunny_45k.ply"
    runs = {
        "default (surface density + top-up)": PlanConfig(),
        "study rule (10 % of the faces)": PlanConfig().updated(sampling={"rule": "faces", "topup": False}),
    }
    print("== Candidates from the surface vs the study's rule: the bunny, best selection ==")
    print(f"{'candidates':36s} {'cand.':>7s} {'valid':>7s} {'meas. %':>8s} {'best':>5s} {'method':>7s} {'bound':>5s} {'time s':>7s}")
    res = {}
    for label, cfg in runs.items():
        run = run_pipeline("plan", bunny, cfg, out / "quality")
        s = run.summary
        res[label] = s
        if run.exit_code != 0:
            print(f"{label:36s} failed: {run.error}")
            continue
        print(f"{label:36s} {s['candidates']:>7,} {s['valid_viewpoints']:>7,} {100 * s['measurable_area_fraction']:>8.3f} "
              f"{s['selected_count']:>5} {s['selection_method']:>7s} {s.get('lower_bound') or '-':>5} {run.wall_s:>7.1f}")
    a, b = (res[k] for k in runs)
    if a and b:
        print(f"default / study rule: {a['selected_count'] / b['selected_count']:.3f} (target <= 1.03); measurable area "
              f"{100 * a['measurable_area_fraction']:.3f} % vs {100 * b['measurable_area_fraction']:.3f} %")
    return res


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m bench.scale", description=__doc__.split("\n\n")[0])
    ap.add_argument("--parts", default=str(DEFAULT_PARTS))
    ap.add_argument("--only", default="", help="comma-separated file names (default: every part and STEP file)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--synthetic", action="store_true", help="also the ~5 M-face part, and on a 4-worker Dask cluster")
    ap.add_argument("--no-coverage", action="store_true", help="skip the coverage tables (convergence, invariance, tilt)")
    ap.add_argument("--no-faces-rule", action="store_true", help="skip the faces-rule runs beside the defaults")
    ap.add_argument("--quality-only", action="store_true", help="only the bunny's default-vs-study-rule table")
    ap.add_argument("--json", help="write the summaries to this file")
    return ap.parse_args(argv)


def every_part(parts_dir: Path, out: Path, names: list[str], results: dict, with_faces_rule: bool = True) -> None:
    """Every reference part and STEP file (only ``names`` when given) with the defaults, against the targets,
    and beside each the faces rule (labelled ``faces``; not counted against the targets).

    Adds one entry per planned part to ``results`` (the faces rule's under ``<name> faces``).
    """
    beside = "; beside each the faces rule (unit faces, refinement auto)" if with_faces_rule else ""
    print(f"== Every reference part and the NIST STEP files, default settings (samples, no refinement, best "
          f"selection){beside} ==")
    print(HEADER)
    print("-" * len(HEADER), flush=True)
    todo = [(n, PARTS[n]) for n in PARTS] + [(f"step/{n}", {"units": "mm"}) for n in STEP_FILES]
    for name, spec in todo:
        if names and Path(name).name not in names:
            continue
        path = parts_dir / name
        if not path.is_file():
            print(f"{name:28s} missing")
            continue
        run = _plan(path, spec, out / "parts")
        results[name] = {"exit": run.exit_code, "wall_s": run.wall_s, "peak_mb": run.peak_mb, "summary": run.summary,
                         "error": run.error}
        print(_row(name, spec.get("units", "x" + str(spec.get("scale", ""))), run), flush=True)
        if with_faces_rule:
            old = _plan(path, spec, out / "parts-faces", faces_rule())
            results[f"{name} faces"] = {"exit": old.exit_code, "wall_s": old.wall_s, "peak_mb": old.peak_mb,
                                        "summary": old.summary, "error": old.error, "faces_rule": True}
            print(_row(name, "faces", old), flush=True)
    planned = {k: r for k, r in results.items() if k != "quality" and not r.get("faces_rule")}
    ok = [r for r in planned.values() if r["exit"] == 0]
    worst_s = max((r["wall_s"] for r in ok), default=0.0)
    worst_mb = max((r["peak_mb"] for r in ok), default=0.0)
    print(f"targets: every part <= {TARGET_S:.0f} s and <= {TARGET_MB:.0f} MB: slowest {worst_s:.0f} s, "
          f"largest {worst_mb:.0f} MB, failures {len(planned) - len(ok)}", flush=True)


def synthetic(parts_dir: Path, out: Path, results: dict) -> None:
    """The ~5 M-face part (`SYNTHETIC`) on threads, then on a 4-worker Dask cluster; adds both to ``results``."""
    from viewplan.config import PlanConfig

    name, edge = SYNTHETIC
    print()
    print(f"== Synthetic large part: {name} refined to max_edge_mm = {edge} (execution.memory_gb = 12) ==")
    # labelled: the size guard's budget raised to 12 GiB (its estimate, 9.8 GiB, is above the default 6), so the
    # run measures the peak against the 8 GB target instead of stepping aside
    cfg = PlanConfig().updated(mesh={"max_edge_mm": edge}, execution={"memory_gb": 12.0})
    run = _plan(parts_dir / name, {"units": "mm"}, out / "synthetic", cfg)
    print(HEADER)
    print(_row(f"{name} @{edge}", "mm", run), flush=True)
    if run.exit_code == 0:
        print("stage times s: " + ", ".join(f"{k} {v:.1f}" for k, v in run.summary["stage_seconds"].items()))
        print(f"targets: <= {SYNTHETIC_TARGET_S:.0f} s and <= {SYNTHETIC_TARGET_MB:.0f} MB")
    results["synthetic"] = {"wall_s": run.wall_s, "peak_mb": run.peak_mb, "summary": run.summary, "error": run.error}
    dask = _dask_run(parts_dir / name, cfg, out / "synthetic-dask")
    if dask is not None:
        print(_row(f"{name} @{edge} dask x4", "mm", dask), flush=True)
        results["synthetic_dask"] = {"wall_s": dask.wall_s, "summary": dask.summary, "error": dask.error}


def main(argv: list[str] | None = None) -> int:
    args = _parse_args(argv)
    parts_dir = Path(args.parts)
    if not parts_dir.is_dir():
        print(f"parts folder not found: {parts_dir} (the benchmark needs ../shared/parts)", file=sys.stderr)
        return 2
    out = Path(args.out or tempfile.mkdtemp(prefix="viewplan-bench-scale-")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    print(f"benchmark runs in {out}", flush=True)

    names = [n for n in args.only.split(",") if n]
    results: dict = {}
    cold_s, cold_rc = _cold_cli_seconds(parts_dir / "bunny_45k.ply", out)
    print(f"trust: cold `viewplan plan bunny_45k.ply` (new folder, the CLI's own server, defaults): {cold_s:.1f} s, exit {cold_rc} "
          f"(target <= 60 s)", flush=True)
    server = benchmark_server(out)
    try:
        results["quality"] = quality(parts_dir, out)
        print()
        if args.quality_only:
            return 0
        every_part(parts_dir, out, names, results, with_faces_rule=not args.no_faces_rule)
        if not args.no_coverage:
            from bench import coverage

            for section, fn in coverage.SECTIONS.items():
                results[section] = fn(parts_dir, out / "coverage")
        if args.synthetic:
            synthetic(parts_dir, out, results)
    finally:
        server.stop()
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=str))
    return 0


def _dask_run(path: Path, cfg, out: Path):
    """The same plan on a local Dask cluster of 4 single-threaded worker processes on 127.0.0.1."""
    from bench.orchestration import start_cluster, stop_cluster

    procs: list = []
    try:
        address, procs = start_cluster(dict(os.environ), out / "cluster-logs", workers=4)
        return run_pipeline("plan", path, cfg, out, extra_args=("--dask-address", address))
    except Exception as exc:  # the cluster is an extra figure: say why it is missing
        print(f"dask cluster run not measured: {exc}")
        return None
    finally:
        stop_cluster(procs)


if __name__ == "__main__":
    raise SystemExit(main())
