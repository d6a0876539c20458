"""The ``viewplan`` command line: the top floor, above the flows.

    viewplan plan PART [--config F] [--out DIR] [--units mm|m|cm|in] [--repair]
    viewplan demo [--out DIR]
    viewplan compare PART [--config F] [--out DIR] [...]
    viewplan server --db DIR | serve --inbox DIR | audit RUN_DIR | replay RUN_DIR
    viewplan config --defaults
    viewplan bench [...]

Errors in the input (a missing, empty, corrupt or open mesh, impossible
parameters) print one line naming the problem and exit with status 2, leaving
no run folder behind.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Sequence

__all__ = ["main", "configure_environment", "format_summary"]

EXIT_INPUT = 2
EXIT_FAILED = 1


def configure_environment(out_dir: str | Path) -> None:
    """Point Prefect's state and results into the output folder and keep it offline.

    Must run before Prefect is imported.  Values the user set are kept.
    """
    out = Path(out_dir).expanduser().resolve()
    cache = out / ".viewplan"
    cache.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("PREFECT_HOME", str(cache / "prefect-home"))
    os.environ.setdefault("PREFECT_LOCAL_STORAGE_PATH", str(cache / "results"))
    os.environ.setdefault("PREFECT_RESULTS_PERSIST_BY_DEFAULT", "true")
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "180")
    os.environ.setdefault("PREFECT_LOGGING_LEVEL", "INFO")  # task states are the progress display
    os.environ.setdefault("PREFECT_UI_ENABLED", "false")
    os.environ.setdefault("DO_NOT_TRACK", "1")
    # Prefect creates its home without parents, and its SQLite database fails without a folder
    for var in ("PREFECT_HOME", "PREFECT_LOCAL_STORAGE_PATH"):
        Path(os.environ[var]).expanduser().mkdir(parents=True, exist_ok=True)


def _load_config(args: argparse.Namespace):
    from viewplan.config import load_config

    overrides: dict[str, Any] = {}
    mesh: dict[str, Any] = {}
    if getattr(args, "units", None):
        mesh["units"] = args.units
    if getattr(args, "repair", False):
        mesh["repair"] = True
    if getattr(args, "max_edge_mm", None) is not None:
        mesh["max_edge_mm"] = args.max_edge_mm
    if mesh:
        overrides["mesh"] = mesh
    if getattr(args, "dov_mode", None):
        overrides["camera"] = {"dov_mode": args.dov_mode}
    if getattr(args, "seed", None) is not None:
        overrides["seed"] = args.seed
    if getattr(args, "dask_address", None):
        overrides["execution"] = {"dask_address": args.dask_address}
    return load_config(getattr(args, "config", None), **overrides)


def _edge_arg(text: str) -> float | str:
    if text in ("auto", "off"):
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a length in mm, 'auto' or 'off', got {text!r}") from None


def _fmt_s(x: float) -> str:
    return f"{x:8.2f} s"


def format_summary(summary: dict) -> str:
    """The human table printed at the end of ``viewplan plan``."""
    lines = []
    add = lines.append
    add("")
    add("viewplan summary")
    add("-" * 60)
    add(f"{'part':34s} {Path(summary['part']).name}")
    add(f"{'faces':34s} {summary['faces']:,}")
    add(f"{'surface area':34s} {summary['area_mm2']:,.1f} mm^2")
    add(f"{'seed faces (candidate poses)':34s} {summary['seed_faces']:,}")
    add(f"{'valid viewpoints':34s} {summary['valid_viewpoints']:,}")
    for reason, n in summary.get("dropped", {}).items():
        add(f"{'  dropped: ' + reason:34s} {n:,}")
    add(f"{'measurable area':34s} {100 * summary['measurable_area_fraction']:.2f} %")
    add(f"{'Method 1 (greedy area)':34s} {summary['method1_count']:,} viewpoints "
        f"({100 * summary['method1_reduction']:.2f} % reduction)")
    for item in summary.get("uncovered", []):
        add(f"{'  not covered':34s} {item['sentence']}")
    for h in summary.get("what_would_help", [])[:3]:
        add(f"{'  would help':34s} {h['sentence']}")
    for key, label in (("selection_method", "selection used"), ("selected_count", "selected viewpoints"),
                       ("tour_length_mm", "tour length"), ("detour_legs", "legs with a detour"),
                       ("masks", "masks")):
        if key in summary and summary[key] is not None:
            v = summary[key]
            v = f"{v:,.1f} mm" if key == "tour_length_mm" else f"{v:,}" if isinstance(v, int) else str(v)
            add(f"{label:34s} {v}")
    report = summary.get("load_report", {})
    for w in report.get("warnings", []):
        add(f"{'warning':34s} {w}")
    add("time per stage")
    for stage, sec in summary.get("stage_seconds", {}).items():
        add(f"  {stage:32s} {_fmt_s(sec)}")
    if "wall_seconds" in summary:
        add(f"{'wall time (incl. orchestration)':34s} {_fmt_s(summary['wall_seconds'])}")
    add(f"{'run folder':34s} {summary['run_dir']}")
    add(f"{'recording':34s} {summary.get('recording')}")
    return "\n".join(lines)


def _invoke(part: str, args: argparse.Namespace, flow_name: str) -> tuple[int, dict | None, float]:
    """Validate the configuration, set up Prefect, run one flow; (exit code, result, start time).

    Input errors (configuration, part file) print one line and give EXIT_INPUT.
    """
    from viewplan.config import ConfigError

    try:
        config = _load_config(args)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INPUT, None, 0.0
    configure_environment(args.out)
    t0 = time.perf_counter()
    if flow_name == "compare":
        from flows.compare import compare_part_for as flow_for
    else:
        from flows.plan import plan_part_for as flow_for
    from viewplan.mesh import PartError

    try:
        return 0, flow_for(config)(part=part, config=config, out_dir=args.out), t0
    except (PartError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INPUT, None, t0


def _run_plan(part: str, args: argparse.Namespace) -> int:
    code, summary, t0 = _invoke(part, args, "plan")
    if summary is None:
        return code
    summary["wall_seconds"] = time.perf_counter() - t0
    print(format_summary(summary))
    if args.json:
        print(json.dumps(summary, indent=2))
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    return _run_plan(args.part, args)


def _cmd_demo(args: argparse.Namespace) -> int:
    from viewplan.demo import write_demo_part

    out = Path(args.out).expanduser().resolve()
    out.mkdir(parents=True, exist_ok=True)
    part = out / "demo_part.stl"
    write_demo_part(part)
    print(f"demo part written to {part}")
    return _run_plan(str(part), args)


def _cmd_config(args: argparse.Namespace) -> int:
    from viewplan.config import ConfigError, PlanConfig, dump_toml, load_config

    if args.defaults:
        sys.stdout.write(dump_toml(PlanConfig()))
        return 0
    if args.check:
        try:
            cfg = load_config(args.check)
        except ConfigError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_INPUT
        sys.stdout.write(dump_toml(cfg))
        return 0
    print("use --defaults or --check FILE", file=sys.stderr)
    return EXIT_INPUT


def _cmd_bench(args: argparse.Namespace) -> int:
    from bench.run import main as bench_main

    return bench_main(args.rest)


def _cmd_compare(args: argparse.Namespace) -> int:
    """Every selection method on one part, with the lower bound (study Table 5.1 extended)."""
    code, compare, t0 = _invoke(args.part, args, "compare")
    if compare is None:
        return code
    from flows.compare import format_compare_table

    print(format_compare_table(compare))
    print(f"{'compare.json':34s} {Path(compare['run_dir']) / 'compare.json'}")
    print(f"{'wall time (incl. orchestration)':34s} {_fmt_s(time.perf_counter() - t0)}")
    if args.json:
        print(json.dumps(compare, indent=2))
    return 0


def _cmd_server(args: argparse.Namespace) -> int:
    from flows.serve import run_server

    return run_server(args.db, port=args.port, ui=args.ui)


def _cmd_serve(args: argparse.Namespace) -> int:
    if args.config:
        from viewplan.config import ConfigError, load_config

        try:
            load_config(args.config)  # refuse a bad default before serving anything
        except ConfigError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_INPUT
    configure_environment(args.out)
    from flows.serve import serve_inbox

    serve_inbox(args.inbox, args.out, interval_s=args.interval, default_config=args.config,
                min_age_s=args.min_age, max_attempts=args.max_attempts)
    return 0


def _cmd_audit(args: argparse.Namespace) -> int:
    from flows.audit import run_audit

    return run_audit(args.run_dir, as_json=args.json)


def _cmd_replay(args: argparse.Namespace) -> int:
    from flows.audit import replay

    return replay(args.run_dir, wait=args.wait)


def _add_plan_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML configuration file (see `viewplan config --defaults`)")
    p.add_argument("--out", default="runs", help="folder for run folders (default: ./runs)")
    p.add_argument("--units", choices=["mm", "m", "cm", "in"], help="units of the part file (default mm)")
    p.add_argument("--repair", action="store_true", help="fill the holes of an open mesh instead of refusing it")
    p.add_argument("--max-edge-mm", type=_edge_arg, dest="max_edge_mm",
                   help="refine faces to this edge length (mm) first; 'auto' (default: from the camera) or 'off'")
    p.add_argument("--dov-mode", choices=["axial", "radial"], help="depth of view along the axis or from the camera")
    p.add_argument("--seed", type=int, help="random seed (overrides the configuration)")
    p.add_argument("--dask-address", dest="dask_address", help="run mapped chunk tasks on this Dask scheduler (tcp://host:port)")
    p.add_argument("--json", action="store_true", help="also print summary.json")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="viewplan", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("plan", help="plan the inspection of a part file")
    p.add_argument("part", help="mesh (STL, OBJ, PLY, ...) or STEP file")
    _add_plan_options(p)
    p.set_defaults(func=_cmd_plan)

    p = sub.add_parser("compare", help="run every selection method on a part and compare them (study Table 5.1)")
    p.add_argument("part", help="mesh (STL, OBJ, PLY, ...) or STEP file")
    _add_plan_options(p)
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("demo", help="generate the embedded demo part and plan it")
    _add_plan_options(p)
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("config", help="print or check a configuration")
    p.add_argument("--defaults", action="store_true", help="print the default configuration as TOML")
    p.add_argument("--check", metavar="FILE", help="validate a TOML file and print it resolved")
    p.set_defaults(func=_cmd_config)

    p = sub.add_parser("bench", help="run the benchmark (see bench/README)")
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("server", help="start a Prefect server on 127.0.0.1 with its database in a folder")
    p.add_argument("--db", required=True, help="folder of the server's database and home")
    p.add_argument("--port", type=int, default=4200, help="TCP port (default 4200)")
    p.add_argument("--ui", action="store_true", help="also serve Prefect's web UI")
    p.set_defaults(func=_cmd_server)

    p = sub.add_parser("serve", help="plan every new part dropped into an inbox folder, on a schedule")
    p.add_argument("--inbox", required=True, help="folder parts are dropped into (with <stem>.toml or part.toml beside them)")
    p.add_argument("--out", default="runs", help="folder for run folders (default: ./runs)")
    p.add_argument("--interval", type=float, default=60.0, help="seconds between scans (default 60)")
    p.add_argument("--config", help="TOML for parts with no configuration beside them (default: the defaults)")
    p.add_argument("--min-age", type=float, default=2.0, dest="min_age",
                   help="seconds a file must be unchanged before it is taken (default 2)")
    p.add_argument("--max-attempts", type=int, default=3, dest="max_attempts",
                   help="crashes tolerated per part before it goes to failed/ (default 3)")
    p.set_defaults(func=_cmd_serve)

    p = sub.add_parser("audit", help="re-hash a run folder's artifacts and check its recording")
    p.add_argument("run_dir", help="a run folder (<out>/<stem>-<sha12>)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_cmd_audit)

    p = sub.add_parser("replay", help="open a run's recording in the Rerun viewer")
    p.add_argument("run_dir", help="a run folder")
    p.add_argument("--wait", action="store_true", help="wait for the viewer to close")
    p.set_defaults(func=_cmd_replay)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``viewplan`` console script."""
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
