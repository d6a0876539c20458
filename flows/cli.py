"""The ``viewplan`` command line: the top floor, above the flows.

    viewplan plan PART [--config F] [--out DIR] [--units mm|m|cm|in] [--repair]
    viewplan demo [--out DIR]
    viewplan compare PART [--config F] [--out DIR] [...]
    viewplan server --db DIR | serve --inbox DIR | audit RUN_DIR | replay RUN_DIR
    viewplan config --defaults | --check FILE
    viewplan bench [...]

Refusals.  A user error (`viewplan.errors.InputError`: a missing, empty, unreadable,
corrupt or open part file, implausible units, a bad configuration, an impossible
combination of parameters) prints one line naming the problem and the remedy on
stderr and exits with status 2, leaving no run folder behind.  What can be found
without planning (the file, the configuration, the mesh itself) is checked here,
before Prefect is imported or any server started.  Any other exception is an
internal error: exit status 1 and one line naming a log file that holds the
traceback.

The command line parses and dispatches.  What runs around a plan's flow (the private
Prefect server's lifecycle, Ctrl-C, the kernels' warm-up, the server watchdog) is
`flows.runtime`; the summary table it prints is `tasks.report_table`.

Nothing heavy is imported at module level: Prefect, the tasks and the flows are
imported only once the input has been accepted.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Sequence

from flows.runtime import (CONSOLE_LEVEL_ENV, EXIT_FAILED, configure_environment, console_level, environment_failure,
                           exit_without_teardown, live_options, quit_now)
from viewplan._text import one_line

__all__ = ["main", "entry", "build_parser", "configure_environment", "preflight", "DESCRIPTION"]

EXIT_INPUT = 2

#: what ``viewplan --help`` says the tool does
DESCRIPTION = (
    "Plan camera viewpoints for automated visual inspection. From a closed triangle mesh (STL, OBJ, PLY, ...) "
    "or a STEP file of a part and the camera's parameters, viewplan generates candidate 6-DoF camera poses, "
    "keeps the valid ones, selects the fewest that see the measurable surface, orders them into a "
    "collision-free tour, renders one mask per viewpoint and explains every face it cannot cover. Results go "
    "to a run folder (summary.json, toolpath.json/.csv, masks/, a Rerun recording) under --out."
)

EPILOG = (
    "Lengths are millimetres, angles degrees. Bad input exits with status 2 and one line naming the problem; "
    "an internal error exits with status 1 and names a log file holding the traceback. "
    "Documentation: README.md (sections Use, Run folder, Benchmark)."
)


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
    if getattr(args, "robot", None):
        overrides["robot"] = {"model": args.robot}
    return load_config(getattr(args, "config", None), **overrides)


def _edge_arg(text: str) -> float | str:
    if text in ("auto", "off"):
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a length in mm, 'auto' or 'off', got {text!r}") from None


def _arm_kernels(robot) -> dict[str, bool]:
    """Which of the arm's kernels the plan calls (`viewplan.warmup.plan_kernels`): none without an arm;
    an arm from its URDF adds its mesh self-collision, and the numerical IK where it has neither UR
    nor OPW geometry (the model is the one `preflight` has read, cached)."""
    if robot.model == "none":
        return {"robot": False}
    if robot.model != "urdf":
        return {"robot": True}
    from viewplan.robot.config import resolve_model

    return {"robot": True, "urdf": True, "numeric_ik": resolve_model(robot).family == "chain"}


def _warm_choice(args: argparse.Namespace) -> dict[str, bool]:
    """Whether the warm-up compiles the set cover's search (`viewplan.warmup.COVER_SEARCH_KERNELS`): for a plan
    estimated at `viewplan.warmup.COVER_SEARCH_MIN_CANDIDATES` candidates or more, or with no estimate."""
    from viewplan.warmup import COVER_SEARCH_MIN_CANDIDATES

    estimate = getattr(args, "plan_estimate", None)
    return {"cover_search": estimate is None or estimate.candidates >= COVER_SEARCH_MIN_CANDIDATES}


def preflight(part: str, args: argparse.Namespace):
    """Refuse, before any planning, what can be refused without it; returns the configuration.

    In this order: the file (exists, a regular readable non-empty file, a supported
    format), the configuration (file and command-line overrides), the mesh itself
    (parsed, cleaned and checked as the ``part`` stage will, without the refinement:
    corrupt or truncated data, NaN/inf coordinates, an open mesh without
    ``--repair``, implausible units), then the plan's size (`viewplan.estimate`: refused
    above ``execution.memory_gb`` or ``execution.max_rays``; within them, the estimate is
    one line on stderr unless ``--quiet``; it is left in ``args.plan_estimate`` for the warm-up's
    choice of kernels).  Imports neither Prefect nor the tasks.  The lines it prints (also under
    ``--quiet``, where it prints none) are left on ``args.preflight_lines``: the plan's record
    keeps them for its fully cached reruns.

    Raises
    ------
    viewplan.errors.InputError
        The one-line refusal.
    """
    from viewplan.errors import check_part_file

    check_part_file(part)
    config = _load_config(args)
    if config.robot.model == "urdf" or config.robot.objects:
        from viewplan.robot.config import check_cell_files

        check_cell_files(config.robot)  # the arm's URDF and the cell's mesh files, before Prefect starts
    from viewplan.geometry.mesh import load_part

    mesh = config.mesh
    loaded = load_part(
        part,
        units=mesh.units,
        repair=mesh.repair,
        max_edge_mm=None,  # refinement moves no vertex and refuses nothing; the part stage does it
        step_linear_tol_mm=mesh.step_linear_tol_mm,
        step_angular_tol_deg=mesh.step_angular_tol_deg,
        scan_distance_mm=config.camera.scan_distance_mm,
        implausible_size=mesh.implausible_size,
        footprint_mm=config.footprint_mm(),
        units_given="units" in mesh.model_fields_set,
    )
    quiet = getattr(args, "quiet", False)
    # the unit hint: said before the plan starts, and again in the summary
    said = [f"warning: {line}" for line in loaded.report.get("warnings", []) if "--units" in line]
    if not quiet:
        for line in said:
            print(line, file=sys.stderr, flush=True)
    from viewplan.estimate import check_plan_size

    estimate = check_plan_size(loaded.mesh, config)  # the size guard: refuses above the budget
    args.plan_estimate = estimate
    said.append(estimate.describe())
    if not quiet:
        print(said[-1], file=sys.stderr, flush=True)
    args.preflight_lines = said  # what a fully cached rerun says in its place (`tasks.plan_record`)
    return config


def _invoke(part: str, args: argparse.Namespace, flow_name: str,
            accepted: Callable[[Any], None] | None = None) -> tuple[dict, float]:
    """Check the input, then run one flow in its runtime (`flows.runtime.PlanRuntime`); (its result,
    start time of the flow).

    The file and the configuration are checked before any server starts; the private
    server (with no ``PREFECT_API_URL``) starts before the mesh is checked, so that its
    start overlaps that check and the imports; once the mesh passes, the default plan's
    numba kernels are compiled beside it.

    ``accepted`` is called with the configuration once the input has passed, before the flow.

    Raises `viewplan.errors.InputError` for bad input (caught in `main`), which
    leaves no run folder: one the flow created before failing on its input is
    removed, and a refusal before the flow removes the output folder it created.
    """
    from flows.runtime import PlanRuntime
    from viewplan.errors import check_part_file

    check_part_file(part)
    _load_config(args)  # a configuration error is answered before any server starts
    with PlanRuntime(args.out, quiet=getattr(args, "quiet", False)) as runtime:
        config = preflight(part, args)
        if accepted is not None:
            accepted(config)
        runtime.warm(**_arm_kernels(config.robot), **_warm_choice(args))
        configure_environment(args.out)
        live_options(args, runtime.environ)
        from flows.log_filter import install_log_filters

        install_log_filters(console_tracebacks=False)
        if flow_name == "compare":
            from flows.compare import compare_part_for as flow_for
        else:
            from flows.plan import plan_part_for as flow_for
        with runtime.flow_run():  # a plan its input refuses leaves no run folder (the flow removes it)
            t0 = time.perf_counter()
            return flow_for(config)(part=part, config=config, out_dir=args.out), t0


def _error_log_dir(args: argparse.Namespace) -> Path:
    """Where the traceback of an internal error goes: ``<out>/.viewplan/logs`` or a temporary folder."""
    out = getattr(args, "out", None)
    if out:
        return Path(out).expanduser().resolve() / ".viewplan" / "logs"
    import tempfile

    return Path(tempfile.gettempdir()) / "viewplan-logs"


def _write_error_log(args: argparse.Namespace, argv: Sequence[str], exc: BaseException) -> Path:
    """Write the traceback of an internal error to a new log file; its path."""
    from datetime import datetime, timezone

    import viewplan

    folder = _error_log_dir(args)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        import tempfile

        folder = Path(tempfile.gettempdir())
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    path = folder / f"error-{stamp}-{os.getpid()}.log"
    path.write_text(
        f"viewplan {viewplan.__version__} internal error\n"
        f"command: viewplan {' '.join(argv)}\n"
        f"python: {sys.version.split()[0]} on {sys.platform}\n\n"
        + "".join(traceback.format_exception(exc)),
        encoding="utf-8",
    )
    return path


#: what a plan answered from its record says in place of the progress lines (stderr, unless ``--quiet``)
CACHED_LINE = ("every stage read from the cache: this plan's artifacts and files are in its run folder as its "
               "last run left them (no flow run)")

def _may_skip_the_flow(args: argparse.Namespace) -> bool:
    """Whether a fully cached plan may be answered from its record (`tasks.plan_record`) instead of a flow run.

    Not against a Prefect server of the user's (``PREFECT_API_URL``: the run belongs in its UI), not
    with ``--viewer`` (the flow streams every cached stage), and not where Prefect's own lines are
    asked for (``--verbose``, or an environment that sets Prefect's console level below WARNING:
    scripts that read the task states from the log).
    """
    if os.environ.get("PREFECT_API_URL") or getattr(args, "viewer", None) is not None:
        return False
    level = (console_level(quiet=getattr(args, "quiet", False), verbose=getattr(args, "verbose", False))
             or os.environ.get(CONSOLE_LEVEL_ENV) or os.environ.get("PREFECT_LOGGING_LEVEL") or "WARNING")
    return logging.getLevelNamesMapping().get(str(level).strip().upper(), 0) >= logging.WARNING


def _plan_key(part: str, config: Any, out: str) -> tuple[str, str]:
    """The plan's key (`tasks.plan_record.plan_key`) and the part's sha256, from the file as it is now."""
    from tasks._files import hash_file
    from tasks.plan_record import plan_key

    path = Path(part).expanduser().resolve()
    sha256 = hash_file(path)
    return plan_key(path, sha256, config, out), sha256


def _cached_plan(part: str, args: argparse.Namespace) -> dict | None:
    """The summary of the plan's record when every stage and file of it is as its last run left them
    (`tasks.plan_record.find_cached_plan`), after the lines that run printed before planning; None:
    the flow runs.  Checks the file and the configuration first, as a plan does."""
    if not _may_skip_the_flow(args):
        return None
    from tasks.plan_record import find_cached_plan
    from viewplan.errors import check_part_file

    check_part_file(part)
    config = _load_config(args)
    from flows.kept_server import keep_seconds

    keep_seconds()  # refused as the plan's server would refuse it, though no server is needed
    try:
        key, _ = _plan_key(part, config, args.out)
    except OSError:  # the flow's own checks name what is wrong with the file
        return None
    plan = find_cached_plan(args.out, key)
    if plan is None:
        return None
    if not getattr(args, "quiet", False):
        for line in [*plan.console, CACHED_LINE]:
            print(line, file=sys.stderr, flush=True)
    plan.restore_summary()
    return plan.summary


def _record_plan(part: str, args: argparse.Namespace, before: dict, summary: dict) -> None:
    """After the flow: the plan's record, if the part, the settings' files and the code are those its key
    was made of before the flow ran (``before``: ``key``, ``sha256``, ``config``, ``lines``)."""
    from tasks.plan_record import discard_plan_record, write_plan_record

    try:
        key, sha256 = _plan_key(part, before["config"], args.out)
        if key == before["key"] and sha256 == before["sha256"] == summary.get("part_sha256"):
            write_plan_record(args.out, key, summary, before["lines"])
    except (OSError, ValueError, KeyError, TypeError):  # a record is an answer saved for later: without it,
        discard_plan_record(args.out, before["key"])  # the next run runs its flow


def _run_plan(part: str, args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    summary = _cached_plan(part, args)
    before: dict = {}
    if summary is None:
        def accepted(config: Any) -> None:
            # the flow rewrites the run folder: the plan's record goes first, and is written again after it
            from tasks.plan_record import discard_plan_record

            try:
                key, sha256 = _plan_key(part, config, args.out)
            except OSError:  # the flow's own checks name what is wrong with the file
                return
            discard_plan_record(args.out, key)
            if getattr(args, "preflight_lines", None) is not None:
                before.update(key=key, sha256=sha256, config=config, lines=args.preflight_lines)

        summary, t0 = _invoke(part, args, "plan", accepted)
    summary["wall_seconds"] = time.perf_counter() - t0
    from tasks.report_table import format_summary

    print(format_summary(summary))
    if args.json:
        print(json.dumps(summary, indent=2))
    if before:
        _record_plan(part, args, before, summary)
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
    from viewplan.config import PlanConfig, changed_settings, dump_toml, load_config

    if args.defaults:
        sys.stdout.write(dump_toml(PlanConfig()))
        return 0
    if args.check:
        config = load_config(args.check)  # a ConfigError is reported by main
        if args.resolved:
            sys.stdout.write(dump_toml(config))
        changed = changed_settings(config)
        if not args.resolved:
            for key, value in changed:
                print(f"{key} = {value}")
        differ = "1 setting differs" if len(changed) == 1 else f"{len(changed)} settings differ"
        print(f"{args.check}: a valid configuration ({differ} from the defaults)")
        return 0
    print("error: say what to do: viewplan config --defaults, or viewplan config --check FILE", file=sys.stderr)
    return EXIT_INPUT


def _cmd_bench(args: argparse.Namespace) -> int:
    """``python -m bench.run REST`` in a child process; its exit status.

    The benchmark sits above the command line (it drives ``viewplan plan`` in child
    processes of its own), so the command line starts it as a program, never imports it.
    """
    import subprocess

    rest = args.rest[1:] if args.rest[:1] == ["--"] else args.rest
    proc = subprocess.Popen([sys.executable, "-m", "bench.run", *rest])
    try:
        code = proc.wait()
    except KeyboardInterrupt:  # the benchmark got the same Ctrl-C: let it stop its servers and clusters
        proc.wait()
        raise
    return code if code >= 0 else 128 - code  # killed by signal N: 128 + N, as a shell reports it


def _cmd_compare(args: argparse.Namespace) -> int:
    """Every selection method on one part, with the lower bound (study Table 5.1 extended)."""
    compare, t0 = _invoke(args.part, args, "compare")
    from flows.compare import format_compare_table
    from tasks.report_table import fmt_seconds

    print(format_compare_table(compare))
    print(f"{'compare.json':34s} {Path(compare['run_dir']) / 'compare.json'}")
    print(f"{'wall time (incl. orchestration)':34s} {fmt_seconds(time.perf_counter() - t0)}")
    if args.json:
        print(json.dumps(compare, indent=2))
    return 0


def _cmd_server(args: argparse.Namespace) -> int:
    from flows.server import run_server

    return run_server(args.db, port=args.port, ui=args.ui)


def _cmd_serve(args: argparse.Namespace) -> int:
    if args.config:
        from viewplan.config import load_config

        load_config(args.config)  # refuse a bad default before serving anything (reported by main)
    configure_environment(args.out)
    from flows.log_filter import install_log_filters
    from flows.serve import serve_inbox

    install_log_filters()

    serve_inbox(args.inbox, args.out, interval_s=args.interval, default_config=args.config,
                min_age_s=args.min_age, max_attempts=args.max_attempts)
    return 0


def _cmd_audit(args: argparse.Namespace) -> int:
    from flows.audit import run_audit

    return run_audit(args.run_dir, as_json=args.json)


def _cmd_program(args: argparse.Namespace) -> int:
    from tasks.programs import write_run_programs

    for setup, paths in write_run_programs(args.run_dir, args.format).items():
        for fmt, files in paths.items():
            print(f"setup {setup} {fmt}: " + ", ".join(files))
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from flows.audit import replay

    return replay(args.run_dir, wait=args.wait)


def _add_plan_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML configuration file (see `viewplan config --defaults`)")
    p.add_argument("--out", default="runs", help="folder for run folders (default: ./runs)")
    p.add_argument("--units", choices=["mm", "m", "cm", "in"], help="units of the part file (default mm)")
    p.add_argument("--repair", action="store_true", help="fill the holes of an open mesh instead of refusing it")
    p.add_argument("--max-edge-mm", type=_edge_arg, dest="max_edge_mm",
                   help="refine faces to this edge length (mm) first; 'off' (default: the mesh as read) or 'auto' (from the camera)")
    p.add_argument("--dov-mode", choices=["axial", "radial"], help="depth of view along the axis or from the camera")
    p.add_argument("--seed", type=int, help="random seed (overrides the configuration)")
    p.add_argument("--dask-address", dest="dask_address", help="run mapped chunk tasks on this Dask scheduler (tcp://host:port)")
    p.add_argument("--robot", choices=["none", "ur5e", "ur10e", "irb2400_10", "kr6_r700_sixx", "m10ia"],
                   help="plan for this arm in its default cell (shortcut for [robot] model = ...)")
    p.add_argument("--json", action="store_true", help="also print summary.json")
    p.add_argument("--viewer", nargs="?", const="", default=None, metavar="URL|PORT",
                   help="stream every stage to a Rerun viewer as it finishes: a running one (gRPC URL or port on "
                        "127.0.0.1, default 9876), else a new one is spawned")
    p.add_argument("--quiet", action="store_true",
                   help="no estimate, no progress lines and no Prefect lines: refusals, errors and the summary only")
    p.add_argument("--verbose", action="store_true",
                   help="also Prefect's own log lines (flow and task states, each stage's message); "
                        "by default the console is the plan's own lines")


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors on one line (the remedy: the command's ``--help``), exit status 2."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_INPUT, f"error: {one_line(message)} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="viewplan", description=DESCRIPTION, epilog=EPILOG)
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
    p.add_argument("--defaults", action="store_true",
                   help="print the default configuration as TOML, every field with its unit and meaning")
    p.add_argument("--check", metavar="FILE",
                   help="validate a TOML file: the settings that differ from the defaults, then one line saying it "
                        "is valid (exit 2 naming every wrong field)")
    p.add_argument("--resolved", action="store_true",
                   help="with --check: print every setting resolved (the defaults filled in) before that line")
    p.set_defaults(func=_cmd_config)

    bench_doc = (
        "Plan ../shared/parts/bunny_45k.ply with the study's settings and print generation, selection and "
        "ordering tables next to the study's figures (python -m bench.run). Options after 'bench' go to it, "
        "e.g. --only generation,selection,ordering,parts. Documentation: the Benchmark section of README.md."
    )
    p = sub.add_parser(
        "bench", help="run the benchmark against the study's figures (README.md, section Benchmark)",
        description=bench_doc,
    )
    p.add_argument("rest", nargs=argparse.REMAINDER, help="options of python -m bench.run (see its --help)")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("server", help="start a Prefect server and its web UI on 127.0.0.1, database in a folder")
    p.add_argument("--db", required=True, help="folder of the server's database and home")
    p.add_argument("--port", type=int, default=4200, help="TCP port (default 4200)")
    p.add_argument("--ui", action=argparse.BooleanOptionalAction, default=True,
                   help="serve Prefect's web UI at http://127.0.0.1:PORT (default: on; --no-ui turns it off)")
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
    p.add_argument("run_dir", help="a run folder (<out>/<stem>-<sha12>-<config8>)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_cmd_audit)

    p = sub.add_parser("program", help="write a run's robot programs in another format, without planning again")
    p.add_argument("run_dir", help="a run folder of a plan with a robot")
    p.add_argument("--format", action="append", required=True,
                   choices=["urscript", "rapid", "krl", "tp", "ros2", "json", "csv"],
                   help="program format (repeat for several): urscript (UR), rapid (ABB), krl (KUKA), tp (FANUC), "
                        "ros2 (JointTrajectory YAML, any arm), json, csv")
    p.set_defaults(func=_cmd_program)

    p = sub.add_parser("replay", help="open a run's recording in the Rerun viewer")
    p.add_argument("run_dir", help="a run folder")
    p.add_argument("--wait", action="store_true", help="wait for the viewer to close")
    p.set_defaults(func=_cmd_replay)
    return parser


def _bench_passthrough(argv: list[str]) -> list[str]:
    """``bench OPTIONS`` read as ``bench -- OPTIONS``: every option goes to ``python -m bench.run``.

    argparse's ``REMAINDER`` does not take an option as its first word (``viewplan bench
    --only ordering`` would be refused); ``viewplan bench --help`` stays this command's help.
    """
    if len(argv) > 1 and argv[0] == "bench" and argv[1] not in ("-h", "--help", "--"):
        return ["bench", "--", *argv[1:]]
    return argv


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``viewplan`` console script; returns the exit status.

    0 done; 2 bad input (one line on stderr naming the problem and the remedy);
    1 failed: a full disk or a lost Prefect server (one line naming it and the remedy; a rerun
    resumes), or an internal error (one line naming the log file with the traceback).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(_bench_passthrough(argv))
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted (a plan resumes from its finished stages when run again)", file=sys.stderr)
        return 130
    except Exception as exc:
        from viewplan.errors import InputError

        if isinstance(exc, InputError):
            print(f"error: {one_line(exc)}", file=sys.stderr)
            return EXIT_INPUT
        failure = environment_failure(exc, args)
        if failure is not None:
            message, at_once = failure
            if at_once:
                quit_now(message, EXIT_FAILED)
            print(message, file=sys.stderr)
            return EXIT_FAILED
        try:
            where = f"the traceback is in {_write_error_log(args, argv, exc)}"
        except Exception:  # no log file could be written: the traceback goes to stderr after all
            traceback.print_exception(exc)
            where = "no log file could be written; traceback above"
        print(f"internal error (not your input): {type(exc).__name__}: {one_line(exc)[:300]}; {where}",
              file=sys.stderr)
        return EXIT_FAILED


def entry() -> None:
    """The ``viewplan`` console script (and ``python -m flows.cli``): `main`, then its status as the process's,
    without the interpreter's teardown (`flows.runtime.exit_without_teardown`)."""
    exit_without_teardown(main())


if __name__ == "__main__":
    entry()
