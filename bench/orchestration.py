"""Benchmark section ``orchestration``: the bunny's plan through the orchestration.

    python -m bench.orchestration [--part ../shared/parts/bunny_45k.ply] [--skip-dask] [--skip-live]
    python -m bench.run --only orchestration

Runs ``viewplan plan`` with the default settings a user gets (refinement on,
``best`` selection) as a user would, in new processes, against a local Prefect
server started here on 127.0.0.1:

1. on the thread runner: a first run that computes everything, then a fully
   cached rerun; the same cached rerun on Prefect's ephemeral server;
2. on a local Dask cluster of separate processes (``dask scheduler`` and two
   ``dask worker --nthreads 1 --no-nanny``), a first run into a fresh folder,
   after the workers planned the demo part once (a cluster that has imported
   the pipeline, as a long-lived one has; the demo's run is not timed);
   both runners also with ``selection.method = "greedy"`` (labelled): in the
   default plan the lower bound runs beside the ordering and holds one of the
   two cores while the distance rows and the masks are mapped; then the same
   runs on a cluster of one worker, for the speedup of two workers over one
   (span on one over span on two: each pays the same per-task costs);
3. the same two runners on the part refined to ``HEAVY_EDGE_MM`` (labelled; the bunny: 464k
   faces), whose chunks carry seconds of work each, where the bunny's own carry about what
   Prefect spends on a task;
4. with ``--viewer`` streaming to a headless gRPC sink (``rerun --save``): the
   time from the command's start to the first entity (``world/part``) the sink
   receives; that run is stopped there.

Printed: the wall times; per mapped stage (visibility chunks, distance rows,
masks) and runner, its wall span and the compute its chunks report, the
orchestration overhead (span minus compute over the workers, over the span),
the speedup of the stage (its chunks' compute, summed, over its span: what
the runner makes of its workers, against a runner with no per-task cost), the
speedup of two Dask processes over one (target >= 1.6) and the
speedup of the span on two Dask processes over the thread runner (threads
share the GIL, dijkstra3d holds it); the time to the first live entity
(target <= 10 s).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PART = ROOT.parent / "shared" / "parts" / "bunny_45k.ply"
MAPPED = ("visibility_chunk", "distance_rows", "mask_chunk")
WORKERS = 2
#: the same part refined (``--max-edge-mm``) for runs whose chunks carry seconds of work each: the
#: bunny's own chunks take 0.2-1 s, about what Prefect spends on a task on a 2-core machine
HEAVY_EDGE_MM = 0.85


def _run(args: list[str], env: dict[str, str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "flows.cli", *args], cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"viewplan failed:\n{proc.stderr[-3000:]}")
    return wall, proc.stderr + proc.stdout


def _summary(log: str) -> dict:
    return json.loads(log[log.index("{\n"):])


def _overheads(run_dir: Path, workers: int = WORKERS) -> dict[str, dict]:
    """Per mapped stage: wall span of its chunks, their summed compute seconds, overhead fraction.

    A stage mapped twice (the visibility chunks of the candidates, then those of the top-up,
    with the top-up stage between) has one span per map call (chunks with the same inputs),
    summed: the stage between them is not the mapped stage's orchestration.
    """
    from tasks import store

    lineage = json.loads((run_dir / "lineage.json").read_text())
    out: dict[str, dict] = {}
    for stage in MAPPED:
        rows = [a for a in lineage["artifacts"] if a["task"] == stage]
        if not rows:
            continue
        groups: dict[str, list[dict]] = {}
        for a in rows:
            attrs = store.read_attrs({"path": str(run_dir / a["path"])})["attrs"]
            groups.setdefault(json.dumps(a.get("inputs", {}), sort_keys=True), []).append(attrs)
        span = sum(max(a["finished"] for a in g) - min(a["started"] for a in g) for g in groups.values())
        compute = sum(a["seconds"] for g in groups.values() for a in g)
        # with w workers the ideal span is compute / w; what the orchestration adds is the rest
        ideal = sum(sum(a["seconds"] for a in g) / min(workers, len(g)) for g in groups.values())
        out[stage] = {"chunks": len(rows), "maps": len(groups), "span_s": span, "compute_s": compute,
                      "overhead_fraction": max(0.0, (span - ideal) / span) if span > 0 else 0.0}
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise RuntimeError(f"nothing listens on 127.0.0.1:{port} after {timeout_s:.0f} s")


def start_cluster(env: dict[str, str], logs: Path, workers: int = WORKERS) -> tuple[str, list[subprocess.Popen]]:
    """``dask scheduler`` and ``workers`` single-threaded workers on 127.0.0.1; (address, processes)."""
    dask = str(Path(sys.executable).with_name("dask"))
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs.mkdir(parents=True, exist_ok=True)
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              cwd=ROOT, env=env, stdout=open(logs / "scheduler.log", "wb"), stderr=subprocess.STDOUT)]
    _wait_port(port)
    for i in range(workers):
        procs.append(subprocess.Popen([dask, "worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny",
                                       "--no-dashboard", "--name", f"w{i + 1}"], cwd=ROOT, env=env,
                                      stdout=open(logs / f"w{i + 1}.log", "wb"), stderr=subprocess.STDOUT))
    from distributed import Client

    with Client(address, timeout=60) as client:
        client.wait_for_workers(workers, timeout=120)
    return address, procs


def stop_cluster(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()


def _first_live_entity(plan: list[str], env: dict[str, str], work: Path, timeout_s: float = 300.0) -> float | None:
    """Seconds from the start of ``viewplan plan --viewer`` to the first ``world/part`` the sink receives."""
    from rerun.chunk import RrdReader

    port = _free_port()
    live = work / "live.rrd"
    sink = subprocess.Popen([str(Path(sys.executable).with_name("rerun")), "--port", str(port), "--bind", "127.0.0.1",
                             "--save", str(live)], cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    proc = None
    try:
        _wait_port(port)
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "flows.cli", *plan, "--viewer", str(port), "--quiet"], cwd=ROOT,
                                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while time.perf_counter() - t0 < timeout_s and proc.poll() is None:
            if live.is_file() and live.stat().st_size:
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        if any(c.entity_path == "/world/part" for c in RrdReader(str(live)).stream()):
                            return time.perf_counter() - t0
                except Exception:  # noqa: BLE001 (a message being written)
                    pass
            time.sleep(0.05)
        return None
    finally:
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
        sink.terminate()
        sink.wait(timeout=30)


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m bench.orchestration", description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", default=str(DEFAULT_PART))
    ap.add_argument("--skip-dask", action="store_true", help="no run on the local Dask cluster")
    ap.add_argument("--skip-live", action="store_true", help="no time to the first live entity")
    ap.add_argument("--skip-heavy", action="store_true", help="no runs of the part refined to HEAVY_EDGE_MM")
    return ap.parse_args(argv)


def _client_environment(work: Path) -> dict[str, str]:
    """This environment without its ``PREFECT_*`` settings, with results and home in ``work``."""
    base = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    base.update(PREFECT_SERVER_ANALYTICS_ENABLED="false", PREFECT_LOCAL_STORAGE_PATH=str(work / "results"),
                PREFECT_HOME=str(work / "client-home"), PREFECT_LOGGING_LEVEL="INFO", VIEWPLAN_QUIET="1")
    return base


def _plan_args(work: Path, part: str, out: str, *, greedy: bool = False, heavy: bool = False) -> list[str]:
    """``viewplan plan`` of ``part`` into ``work / out`` (``--json``; greedy selection, the part refined)."""
    greedy_cfg = work / "greedy.toml"
    return ["plan", part, "--out", str(work / out), "--json", *(["--config", str(greedy_cfg)] if greedy else []),
            *(["--max-edge-mm", str(HEAVY_EDGE_MM)] if heavy else [])]


def _thread_runs(work: Path, args: argparse.Namespace, env: dict[str, str], walls: dict[str, float],
                 over: dict[str, dict[str, dict]]) -> tuple[dict, str]:
    """Step 1 (and 3 on threads): the demo's warm-up, a first run, its cached rerun, greedy, heavy.

    Fills ``walls`` and ``over``; returns the first run's summary and the cached rerun's log.
    """
    # numba compiles a kernel again after its module changed: the demo (not timed) does it first
    _run(["demo", "--out", str(work / "warm-up")], {**env, "PREFECT_LOCAL_STORAGE_PATH": str(work / "warm-up-results")})
    walls["threads"], log = _run(_plan_args(work, args.part, "runs"), env)
    summary = _summary(log)
    over["threads"] = _overheads(Path(summary["run_dir"]))
    walls["cached"], log2 = _run(_plan_args(work, args.part, "runs"), env)
    walls["threads greedy"], glog = _run(_plan_args(work, args.part, "runs-greedy", greedy=True), env)
    over["threads greedy"] = _overheads(Path(_summary(glog)["run_dir"]))
    if not args.skip_heavy:
        walls["threads heavy"], hlog = _run(_plan_args(work, args.part, "runs-heavy", heavy=True), env)
        over["threads heavy"] = _overheads(Path(_summary(hlog)["run_dir"]))
    return summary, log2


def _dask_runs(work: Path, args: argparse.Namespace, env: dict[str, str], walls: dict[str, float],
               over: dict[str, dict[str, dict]]) -> None:
    """Steps 2 and 3 on Dask: on clusters of ``WORKERS`` and of one worker, after the demo; fills ``walls``, ``over``."""
    # one --out folder per cluster run: the flow and the workers keep Prefect's results in it
    for n in (WORKERS, 1):
        address, procs = start_cluster({**env, "PYTHONPATH": str(ROOT)}, work / f"cluster-logs-{n}", workers=n)
        try:
            demo_env = {**env, "PYTHONPATH": str(ROOT), "PREFECT_LOCAL_STORAGE_PATH": str(work / f"demo-results-{n}")}
            subprocess.run([sys.executable, "-m", "flows.cli", "demo", "--out", str(work / f"demo-{n}"),
                            "--dask-address", address], cwd=ROOT, env=demo_env, capture_output=True, check=True)
            runs = [("dask", False, False), ("dask greedy", True, False)]
            if not args.skip_heavy:
                runs.append(("dask heavy", False, True))
            for label, greedy, heavy in runs:
                label = label if n == WORKERS else label.replace("dask", "dask1")
                folder = label.replace(" ", "-")
                run_env = {**env, "PYTHONPATH": str(ROOT), "PREFECT_HOME": str(work / f"{folder}-home"),
                           "PREFECT_LOCAL_STORAGE_PATH": str(work / folder / ".viewplan" / "results")}
                walls[label], dlog = _run([*_plan_args(work, args.part, folder, greedy=greedy, heavy=heavy),
                                           "--dask-address", address], run_env)
                over[label] = _overheads(Path(_summary(dlog)["run_dir"]), workers=n)
        finally:
            stop_cluster(procs)


def _print_walls(walls: dict[str, float], cached_ephemeral: float) -> None:
    """The wall times of the runs (the table's header first)."""
    print("== Orchestration: bunny, default settings (refinement on, best selection) unless a row "
          "says greedy ==")
    print(f"{'quantity':56s} {'measured':>12s} {'target':>10s}")
    print("-" * 80)
    print(f"{'first run, thread runner, local server s':56s} {walls['threads']:12.1f}")
    print(f"{'fully cached rerun against a local server s':56s} {walls['cached']:12.1f} {'<= 10':>10s}")
    print(f"{'fully cached rerun, its own server (no PREFECT_API_URL) s':56s} {cached_ephemeral:12.1f}")
    if "dask" in walls:
        print(f"{'first run, 2 Dask worker processes s':56s} {walls['dask']:12.1f}")
    print(f"{'first run, thread runner, selection.method = greedy s':56s} {walls['threads greedy']:12.1f}")
    if "dask greedy" in walls:
        print(f"{'first run, 2 Dask worker processes, greedy s':56s} {walls['dask greedy']:12.1f}")
    if "threads heavy" in walls:
        print(f"{f'first run, thread runner, max_edge_mm = {HEAVY_EDGE_MM} s':56s} {walls['threads heavy']:12.1f}")
    if "dask heavy" in walls:
        print(f"{f'first run, 2 Dask worker processes, max_edge_mm = {HEAVY_EDGE_MM} s':56s} {walls['dask heavy']:12.1f}")


def _print_overheads(over: dict[str, dict[str, dict]]) -> None:
    """Per run kind and mapped stage: span / compute, overhead and speedups on threads and Dask."""
    for suffix, note in (("", "default: the lower bound runs beside the ordering"),
                         (" greedy", "selection.method = greedy: nothing runs beside the mapped stages"),
                         (" heavy", f"the part refined to max_edge_mm = {HEAVY_EDGE_MM} (label), otherwise default: "
                                    "chunks of seconds of work")):
        print(f"-- {note}")
        for stage, o in over.get("threads" + suffix, {}).items():
            label = f"{stage}: {o['chunks']} chunks, threads span / compute s"
            print(f"{label:56s} {o['span_s']:6.1f}/{o['compute_s']:5.1f}")
            print(f"{'  stage speedup on threads (compute / span)':56s} {o['compute_s'] / o['span_s']:12.2f}")
            d = over.get("dask" + suffix, {}).get(stage)
            if d is not None:
                print(f"{'  on 2 Dask processes: span / compute s':56s} {d['span_s']:6.1f}/{d['compute_s']:5.1f}")
                print(f"{'  orchestration overhead on Dask %':56s} {100 * d['overhead_fraction']:12.1f}")
                print(f"{'  stage speedup on 2 Dask processes (compute / span)':56s} "
                      f"{d['compute_s'] / d['span_s']:12.2f} {'>= 1.6':>10s}")
                print(f"{'  speedup of the span, Dask over threads':56s} {o['span_s'] / d['span_s']:12.2f}")
            d1 = over.get("dask1" + suffix, {}).get(stage)
            if d is not None and d1 is not None:
                print(f"{'  on 1 Dask process: span / compute s':56s} {d1['span_s']:6.1f}/{d1['compute_s']:5.1f}")
                print(f"{'  speedup on 2 Dask processes over 1 (span 1 / span 2)':56s} "
                      f"{d1['span_s'] / d['span_s']:12.2f} {'>= 1.6':>10s}")


def main(argv: list[str] | None = None) -> int:
    args = _parse_args(argv)
    if not Path(args.part).is_file():
        print(f"benchmark part not found: {args.part}", file=sys.stderr)
        return 2
    from flows.server import start_server

    work = Path(tempfile.mkdtemp(prefix="viewplan-orch-"))
    base = _client_environment(work)
    (work / "greedy.toml").write_text('[selection]\nmethod = "greedy"\n')

    server = start_server(work / "server")
    over: dict[str, dict[str, dict]] = {}
    walls: dict[str, float] = {}
    live_s = None
    try:
        with_server = {**base, "PREFECT_API_URL": server.api_url}
        summary, log2 = _thread_runs(work, args, with_server, walls, over)
        if not args.skip_dask:
            _dask_runs(work, args, with_server, walls, over)
        if not args.skip_live:
            live_s = _first_live_entity(_plan_args(work, args.part, "live")[:-1],
                                        {**with_server, "PREFECT_LOCAL_STORAGE_PATH": str(work / "live-results")}, work)
    finally:
        server.stop()
    cached_ephemeral, _ = _run(_plan_args(work, args.part, "runs"), base)
    _print_walls(walls, cached_ephemeral)
    print(f"{'stages of the first run (compute, summed) s':56s} {sum(summary['stage_seconds'].values()):12.1f}")
    _print_overheads(over)
    if not args.skip_live:
        shown = f"{live_s:12.1f}" if live_s is not None else f"{'none':>12s}"
        print(f"{'first entity in a live viewer after the command starts s':56s} {shown} {'<= 10':>10s}")
    cached = log2.count("Cached(")
    print(f"{'tasks Cached in the rerun (log lines)':56s} {cached:12d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
