"""Benchmark section ``workers``: two pinned Dask workers over one, as a cluster runs.

    python -m bench.workers [--part ../shared/parts/bunny_45k.ply] [--max-edge-mm 0.85] [--cores 0,1]
    python -m bench.workers --demo          # the demo part as read: a quick check of the harness
    python -m bench.run --only workers

A cluster gives each worker a core of its own.  Here every ``dask worker --nthreads 1
--no-nanny`` is pinned to one core (``taskset -c N``) with one compute thread in every library
it calls: ``NUMBA_NUM_THREADS=1``, ``OMP_NUM_THREADS=1``, ``OPENBLAS_NUM_THREADS=1``,
``MKL_NUM_THREADS=1``; Open3D's ray casting (Embree under TBB, ``nthreads=0``: TBB's default)
follows the process's CPU mask, so a worker on one core casts on one thread (checked: a
``cast_rays`` under ``taskset -c 0`` runs one thread, CPU time = wall time).  The control
plane (this process, the Prefect server it starts, ``dask scheduler`` and the plan's own
process) is pinned to the union of the workers' cores: it mostly waits while the workers
compute, and it never gets a core the workers do not have.

The same plan (the part refined to ``max_edge_mm``, ``selection.method = "greedy"`` so that
no lower bound runs beside the mapped stages) runs on a cluster of two pinned workers (cores
``N0`` and ``N1``) and on one of one pinned worker (core ``N0``), each cluster fresh and
warmed by one demo plan (not timed), each plan into a folder of its own (nothing cached).

Printed, per mapped stage (visibility chunks, distance rows, masks): its span (one per map
call, summed) and its chunks' compute (wall seconds, summed) on one worker and on two, the
speedup of two over one (span on one / span on two; target >= 1.7), the parallel efficiency
(that speedup / 2), the parallelism inside the two-worker run (compute / span) and, from
``/proc``, the share of the workers' cores their processes had during the span (below 100 %:
other processes took the rest, or a worker waited).  Then where the plan's compute ran: the
stages the plan's own process ran (generation, refinement, assembly, selection, the tour)
against those the workers ran, with their shares.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench.orchestration import (HEAVY_EDGE_MM, MAPPED, _client_environment, _free_port, _overheads, _summary,
                                 _wait_port, stop_cluster)

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PART = ROOT.parent / "shared" / "parts" / "bunny_45k.ply"
#: one compute thread per worker in numba, OpenMP, OpenBLAS and MKL (Open3D follows the CPU mask)
ONE_THREAD = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
TARGET = 1.7
_TICK = os.sysconf("SC_CLK_TCK")


def _taskset(cores: list[int]) -> list[str]:
    return ["taskset", "-c", ",".join(str(c) for c in cores)]


class CpuSampler(threading.Thread):
    """Samples, every ``interval_s``, the CPU seconds of some processes and the busy seconds of some cores.

    ``samples`` holds ``(time.time(), {pid: cpu_s}, {core: busy_s})`` rows (from ``/proc/<pid>/stat``
    and ``/proc/stat``); `between` interpolates them over a span.
    """

    def __init__(self, pids: list[int], cores: list[int], interval_s: float = 0.2) -> None:
        super().__init__(daemon=True)
        self.pids, self.cores, self.interval_s = list(pids), list(cores), interval_s
        self.samples: list[tuple[float, dict[int, float], dict[int, float]]] = []
        self._halt = threading.Event()

    def _read(self) -> tuple[float, dict[int, float], dict[int, float]]:
        procs = {}
        for pid in self.pids:
            try:
                fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                procs[pid] = (int(fields[11]) + int(fields[12])) / _TICK  # utime + stime
            except (OSError, IndexError, ValueError):
                procs[pid] = float("nan")
        cores = {}
        for line in Path("/proc/stat").read_text().splitlines():
            name, *vals = line.split()
            if name.startswith("cpu") and name[3:].isdigit() and int(name[3:]) in self.cores:
                v = [int(x) for x in vals]
                cores[int(name[3:])] = (sum(v[:8]) - v[3] - v[4]) / _TICK  # all but idle and iowait
        return time.time(), procs, cores

    def run(self) -> None:
        while not self._halt.is_set():
            self.samples.append(self._read())
            self._halt.wait(self.interval_s)

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=5)
        self.samples.append(self._read())

    def between(self, t0: float, t1: float) -> tuple[float, float]:
        """(CPU seconds of the processes, busy seconds of the cores) from ``t0`` to ``t1``, interpolated."""
        import numpy as np

        ts = np.array([s[0] for s in self.samples])
        procs = sum(np.interp([t0, t1], ts, [s[1][p] for s in self.samples]) @ [-1, 1] for p in self.pids)
        cores = sum(np.interp([t0, t1], ts, [s[2][c] for s in self.samples]) @ [-1, 1] for c in self.cores)
        return float(procs), float(cores)


def start_pinned_cluster(env: dict[str, str], logs: Path, cores: list[int]) -> tuple[str, list[subprocess.Popen]]:
    """``dask scheduler`` on ``cores`` and one single-threaded worker pinned to each core; (address, processes).

    The scheduler is the first process, then the workers in the order of ``cores``.
    """
    dask = str(Path(sys.executable).with_name("dask"))
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs.mkdir(parents=True, exist_ok=True)
    procs = [subprocess.Popen([*_taskset(cores), dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], cwd=ROOT, env=env, stdout=open(logs / "scheduler.log", "wb"),
                              stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)]
    _wait_port(port)
    for core in cores:
        procs.append(subprocess.Popen([*_taskset([core]), dask, "worker", address, "--host", "127.0.0.1",
                                       "--nthreads", "1", "--no-nanny", "--no-dashboard", "--name", f"core{core}",
                                       "--death-timeout", "60"], cwd=ROOT, env={**env, **ONE_THREAD},
                                      stdout=open(logs / f"core{core}.log", "wb"), stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL))
    from distributed import Client

    with Client(address, timeout=60) as client:
        client.wait_for_workers(len(cores), timeout=120)
    return address, procs


def _plan(args: list[str], env: dict[str, str], cores: list[int]) -> tuple[float, str]:
    """``viewplan ARGS`` in a new process pinned to ``cores``: (wall s, its output)."""
    t0 = time.perf_counter()
    proc = subprocess.run([*_taskset(cores), sys.executable, "-m", "flows.cli", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"viewplan failed:\n{proc.stderr[-3000:]}")
    return wall, proc.stderr + proc.stdout


def where_it_ran(run_dir: Path, worker_pids: set[int]) -> dict[str, dict[str, float]]:
    """Stage -> compute seconds (summed over its artifacts) by where it ran: ``flow`` or ``workers``.

    The process is the one its recording segment names (`tasks.segments`).
    """
    from tasks import store
    from tasks.segments import segment_docs

    lineage = json.loads((run_dir / "lineage.json").read_text())
    out: dict[str, dict[str, float]] = {}
    for a in lineage["artifacts"]:
        path = run_dir / a["path"]
        seconds = store.read_attrs({"path": str(path)})["attrs"].get("seconds")
        if seconds is None:
            continue
        try:
            pids = {int(d["pid"]) for d in segment_docs(path.with_suffix(".rrd"))}
        except FileNotFoundError:
            pids = set()
        side = "workers" if pids and pids <= worker_pids else "flow"
        row = out.setdefault(a["task"], {"flow": 0.0, "workers": 0.0})
        row[side] += float(seconds)
    return out


def _stage_chunks(run_dir: Path) -> dict[str, list[list[dict]]]:
    """Mapped stage -> its map calls (chunks with the same inputs) -> the chunks' timing attributes, by start."""
    from tasks import store

    lineage = json.loads((run_dir / "lineage.json").read_text())
    out: dict[str, list[list[dict]]] = {}
    for stage in MAPPED:
        groups: dict[str, list[dict]] = {}
        for a in lineage["artifacts"]:
            if a["task"] == stage:
                attrs = store.read_attrs({"path": str(run_dir / a["path"])})["attrs"]
                groups.setdefault(json.dumps(a.get("inputs", {}), sort_keys=True), []).append(attrs)
        if groups:
            out[stage] = [sorted(g, key=lambda a: a["started"]) for g in groups.values()]
    return out


def list_schedule_bound(groups: list[list[dict]], workers: int) -> float:
    """Speedup ``workers`` would reach with no per-task cost: the chunks' seconds (as measured on one worker,
    in their order) dealt to the first free worker, summed over the map calls, over their makespan."""
    total = makespan = 0.0
    for g in groups:
        free = [0.0] * workers
        for a in g:
            i = free.index(min(free))
            free[i] += a["seconds"]
        total += sum(a["seconds"] for a in g)
        makespan += max(free)
    return total / makespan if makespan > 0 else 1.0


def measure(n: int, *, part: str, work: Path, env: dict[str, str], cores: list[int], max_edge_mm: float | None,
            config: Path) -> dict:
    """One fresh cluster of ``n`` pinned workers (cores ``cores[:n]``), warmed by a demo plan; the plan on it.

    Returns the plan's wall time, its per-stage spans and compute (`bench.orchestration._overheads`)
    with the workers' CPU and their cores' busy seconds in each span, and `where_it_ran`.
    """
    label = f"{n}w"
    out = work / f"plan-{label}"
    results = out / ".viewplan" / "results"
    cluster_env = {**env, "PYTHONPATH": str(ROOT), "PREFECT_LOCAL_STORAGE_PATH": str(results),
                   "PREFECT_HOME": str(work / f"{label}-home")}
    address, procs = start_pinned_cluster(cluster_env, work / f"cluster-logs-{label}", cores[:n])
    sampler = None
    try:
        warm = {**cluster_env, "PREFECT_LOCAL_STORAGE_PATH": str(work / f"demo-{label}" / ".viewplan" / "results")}
        _plan(["demo", "--out", str(work / f"demo-{label}"), "--dask-address", address], warm, cores)
        workers = [p.pid for p in procs[1:]]
        sampler = CpuSampler(workers, cores[:n])
        sampler.start()
        plan = ["plan", part, "--out", str(out), "--json", "--config", str(config), "--dask-address", address,
                *(["--max-edge-mm", str(max_edge_mm)] if max_edge_mm is not None else [])]
        wall, log = _plan(plan, cluster_env, cores)
    finally:
        try:
            if sampler is not None:
                sampler.stop()
        finally:
            stop_cluster(procs)
    run_dir = Path(_summary(log)["run_dir"])
    stages = _overheads(run_dir, workers=n)
    for stage, groups in _stage_chunks(run_dir).items():
        cpu = [sampler.between(g[0]["started"], max(a["finished"] for a in g)) for g in groups]
        stages[stage]["workers_cpu_s"] = sum(c[0] for c in cpu)
        stages[stage]["cores_busy_s"] = sum(c[1] for c in cpu)
        stages[stage]["bound_2"] = list_schedule_bound(groups, 2)
    return {"workers": n, "cores": cores[:n], "wall_s": wall, "run_dir": str(run_dir), "stages": stages,
            "where": where_it_ran(run_dir, set(workers))}


def _efficiency_rows(one: dict, two: dict) -> list[dict]:
    """Per mapped stage (and all of them together): the figures of the table."""
    rows = []
    for stage in MAPPED:
        a, b = one["stages"].get(stage), two["stages"].get(stage)
        if a is None or b is None:
            continue
        rows.append({"stage": stage, "chunks": b["chunks"], **{f"{k}_1": a[k] for k in ("span_s", "compute_s")},
                     **{f"{k}_2": b[k] for k in ("span_s", "compute_s")},
                     "cpu_share_1": a["workers_cpu_s"] / a["span_s"], "cpu_share_2": b["workers_cpu_s"] / (2 * b["span_s"]),
                     "others_2": max(0.0, b["cores_busy_s"] - b["workers_cpu_s"]) / (2 * b["span_s"]),
                     "bound": a["bound_2"]})
    if rows:
        tot = {k: sum(r[k] for r in rows) for k in ("span_s_1", "compute_s_1", "span_s_2", "compute_s_2")}
        cpu1 = sum(one["stages"][r["stage"]]["workers_cpu_s"] for r in rows)
        cpu2 = sum(two["stages"][r["stage"]]["workers_cpu_s"] for r in rows)
        busy2 = sum(two["stages"][r["stage"]]["cores_busy_s"] for r in rows)
        rows.append({"stage": "all mapped", "chunks": sum(r["chunks"] for r in rows), **tot,
                     "cpu_share_1": cpu1 / tot["span_s_1"], "cpu_share_2": cpu2 / (2 * tot["span_s_2"]),
                     "others_2": max(0.0, busy2 - cpu2) / (2 * tot["span_s_2"]),
                     "bound": tot["compute_s_1"] / sum(r["compute_s_1"] / r["bound"] for r in rows)})
    for r in rows:
        r["speedup"] = r["span_s_1"] / r["span_s_2"]
        r["efficiency"] = r["speedup"] / 2
        r["parallelism_2"] = r["compute_s_2"] / r["span_s_2"]
        # the speedup had each chunk taken as long on two workers as on one (what dedicated cores give):
        # the parallelism on two over that on one
        r["equal_compute"] = r["parallelism_2"] / (r["compute_s_1"] / r["span_s_1"])
    return rows


def format_table(one: dict, two: dict) -> str:
    """The per-stage table: spans, compute, speedup of two workers over one, efficiency, CPU shares."""
    head = (f"{'mapped stage':18s} {'chunks':>6s} {'1w span/compute s':>18s} {'2w span/compute s':>18s} "
            f"{'2w/1w':>6s} {'eff.':>5s} {'bound':>5s} {'2w par.':>7s} {'eq.':>5s} {'cpu 1w':>6s} {'cpu 2w':>6s} {'others':>6s} {'target':>6s}")
    lines = [head, "-" * len(head)]
    for r in _efficiency_rows(one, two):
        lines.append(f"{r['stage']:18s} {r['chunks']:6d} {r['span_s_1']:9.1f}/{r['compute_s_1']:8.1f} "
                     f"{r['span_s_2']:9.1f}/{r['compute_s_2']:8.1f} {r['speedup']:6.2f} {100 * r['efficiency']:4.0f}% "
                     f"{r['bound']:5.2f} {r['parallelism_2']:7.2f} {r['equal_compute']:5.2f} {100 * r['cpu_share_1']:5.0f}% {100 * r['cpu_share_2']:5.0f}% "
                     f"{100 * r['others_2']:5.0f}% {'>= ' + str(TARGET):>6s}")
    return "\n".join(lines)


def format_where(run: dict, top: int = 6) -> str:
    """Where the plan's compute ran: the plan's own process against the workers, the largest stages first."""
    where = run["where"]
    flow = sum(r["flow"] for r in where.values())
    workers = sum(r["workers"] for r in where.values())
    total = flow + workers
    lines = [f"compute of the plan on {run['workers']} worker(s), stage seconds summed: {total:.1f} s; "
             f"the workers {workers:.1f} s ({100 * workers / total:.0f} %), the plan's own process {flow:.1f} s "
             f"({100 * flow / total:.0f} %); wall {run['wall_s']:.1f} s"]
    for side in ("flow", "workers"):
        ranked = sorted(((r[side], s) for s, r in where.items() if r[side] > 0), reverse=True)[:top]
        name = "plan's own process" if side == "flow" else "workers"
        lines.append(f"  largest on the {name}: " + ", ".join(f"{s} {sec:.1f} s" for sec, s in ranked))
    return "\n".join(lines)


def run_section(part: str, work: Path, *, cores: list[int], max_edge_mm: float | None) -> dict:
    """Both clusters (two workers first, then one) against one Prefect server; prints and returns the figures."""
    from flows.server import start_server

    work.mkdir(parents=True, exist_ok=True)
    config = work / "greedy.toml"
    config.write_text('[selection]\nmethod = "greedy"\n')
    load_before = Path("/proc/loadavg").read_text().split()[:3]
    mask = os.sched_getaffinity(0)
    os.sched_setaffinity(0, set(cores))  # the server and everything started from here: the workers' cores
    try:
        server = start_server(work / "server")
        try:
            env = {**_client_environment(work), "PREFECT_API_URL": server.api_url}
            two = measure(2, part=part, work=work, env=env, cores=cores, max_edge_mm=max_edge_mm, config=config)
            one = measure(1, part=part, work=work, env=env, cores=cores, max_edge_mm=max_edge_mm, config=config)
        finally:
            server.stop()
    finally:
        os.sched_setaffinity(0, mask)
    load_after = Path("/proc/loadavg").read_text().split()[:3]
    figures = {"part": str(part), "max_edge_mm": max_edge_mm, "cores": list(cores), "one": one, "two": two,
               "rows": _efficiency_rows(one, two), "load_before": load_before, "load_after": load_after}
    print_figures(figures)
    return figures


def print_figures(figures: dict) -> None:
    """Print what `run_section` returns (also from its JSON: ``--from-json``)."""
    one, two, cores = figures["one"], figures["two"], figures["cores"]
    edge = figures["max_edge_mm"]
    refined = f"refined to max_edge_mm = {edge}" if edge is not None else "as read"
    print(f"== Two Dask workers over one: {Path(figures['part']).name} {refined}, selection.method = greedy; Dask workers "
          f"pinned one a core (cores {cores[0]} and {cores[1]} against core {cores[0]}), one compute thread each ==")
    print(format_table(one, two))
    print("(2w/1w: span on one worker over span on two; eff.: that / 2; bound: what two workers with no per-task "
          "cost make of the one-worker run's chunks, dealt in order; 2w par.: compute / span on two; eq.: 2w par. over "
          "compute / span on one, the speedup had each chunk taken as long on two as on one; cpu: the workers' "
          "CPU over their cores' time in the span; others: the rest of those cores' busy time, on two)")
    print(f"plan wall s: one worker {one['wall_s']:.1f}, two workers {two['wall_s']:.1f} "
          f"(speedup {one['wall_s'] / two['wall_s']:.2f})")
    print(format_where(two))
    print(format_where(one))
    print(f"load average (1, 5, 15 min) before {' '.join(figures['load_before'])}, after "
          f"{' '.join(figures['load_after'])} on {os.cpu_count()} cores")


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m bench.workers", description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", default=str(DEFAULT_PART))
    ap.add_argument("--max-edge-mm", type=float, default=HEAVY_EDGE_MM, help="refine the part (mm; default %(default)s)")
    ap.add_argument("--demo", action="store_true", help="the demo part as read (a quick check of the harness)")
    ap.add_argument("--cores", default="0,1", help="the two cores of the workers (the first also the one worker's)")
    ap.add_argument("--out", default=None, help="working folder (default: a temporary folder)")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    ap.add_argument("--from-json", help="print the figures a --json run wrote, without running anything")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = _parse_args(argv)
    if args.from_json:
        print_figures(json.loads(Path(args.from_json).read_text()))
        return 0
    cores = [int(c) for c in args.cores.split(",")]
    if len(cores) != 2 or not set(cores) <= os.sched_getaffinity(0):
        print(f"--cores must name two cores this process may use ({sorted(os.sched_getaffinity(0))})", file=sys.stderr)
        return 2
    work = Path(args.out or tempfile.mkdtemp(prefix="viewplan-scaling-"))
    work.mkdir(parents=True, exist_ok=True)
    part, max_edge = args.part, args.max_edge_mm
    if args.demo:
        from viewplan.demo import write_demo_part

        part, max_edge = str(write_demo_part(work / "demo_part.stl")), None
    elif not Path(part).is_file():
        print(f"benchmark part not found: {part}", file=sys.stderr)
        return 2
    figures = run_section(part, work, cores=cores, max_edge_mm=max_edge)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
