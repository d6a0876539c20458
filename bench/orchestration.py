"""Benchmark section of issue 5: orchestration overheads on the bunny.

    python -m bench.orchestration [--part ../shared/parts/bunny_45k.ply]

Runs ``viewplan plan`` (Method 1 feeding the tour, so the run is about the
pipeline, not the solvers' budgets) as a user would, in new processes:

1. against a running local ``prefect server`` (started here on 127.0.0.1): a first
   run that computes everything, then a fully cached rerun;
2. the same cached rerun on Prefect's ephemeral server (no server running);

and prints the wall times, and for the first run the orchestration overhead of the
mapped stages: the stage's wall span minus the compute its chunks report, over the
span.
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

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PART = ROOT.parent / "shared" / "parts" / "bunny_45k.ply"
MAPPED = ("visibility_chunk", "distance_rows", "mask_chunk")


def _run(args: list[str], env: dict[str, str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "flows.cli", *args], cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"viewplan failed:\n{proc.stderr[-3000:]}")
    return wall, proc.stderr + proc.stdout


def _overheads(run_dir: Path) -> dict[str, dict]:
    """Per mapped stage: wall span of its chunks, their summed compute seconds, overhead fraction."""
    from tasks import store

    lineage = json.loads((run_dir / "lineage.json").read_text())
    out: dict[str, dict] = {}
    for stage in MAPPED:
        rows = [a for a in lineage["artifacts"] if a["task"] == stage]
        if not rows:
            continue
        attrs = [store.read_attrs({"path": str(run_dir / a["path"])})["attrs"] for a in rows]
        span = max(a["finished"] for a in attrs) - min(a["started"] for a in attrs)
        compute = sum(a["seconds"] for a in attrs)
        # with w workers the ideal span is compute / w; what the orchestration adds is the rest
        workers = min(2, len(attrs))
        ideal = compute / workers
        out[stage] = {"chunks": len(attrs), "span_s": span, "compute_s": compute,
                      "overhead_fraction": max(0.0, (span - ideal) / span) if span > 0 else 0.0}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.orchestration", description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", default=str(DEFAULT_PART))
    args = ap.parse_args(argv)
    if not Path(args.part).is_file():
        print(f"benchmark part not found: {args.part}", file=sys.stderr)
        return 2
    from flows.serve import start_server

    work = Path(tempfile.mkdtemp(prefix="viewplan-orch-"))
    cfg = work / "greedy.toml"
    cfg.write_text('[selection]\nmethod = "greedy"\n')
    base = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    base.update(PREFECT_SERVER_ANALYTICS_ENABLED="false", PREFECT_LOCAL_STORAGE_PATH=str(work / "results"),
                PREFECT_HOME=str(work / "client-home"), PREFECT_LOGGING_LEVEL="INFO")
    plan = ["plan", args.part, "--out", str(work / "runs"), "--config", str(cfg), "--json"]
    server = start_server(work / "server")
    try:
        with_server = {**base, "PREFECT_API_URL": server.api_url}
        first, log = _run(plan, with_server)
        summary = json.loads(log[log.index("{\n"):])
        cached_server, log2 = _run(plan, with_server)
    finally:
        server.stop()
    cached_ephemeral, _ = _run(plan, base)
    over = _overheads(Path(summary["run_dir"]))
    print("== Orchestration (issue 5): bunny, Method 1 feeding the tour ==")
    print(f"{'quantity':52s} {'measured':>12s} {'target':>10s}")
    print("-" * 76)
    print(f"{'first run against a local server (computes) s':52s} {first:12.1f}")
    print(f"{'fully cached rerun against a local server s':52s} {cached_server:12.1f} {'<= 10':>10s}")
    print(f"{'fully cached rerun, ephemeral server s':52s} {cached_ephemeral:12.1f}")
    print(f"{'stages of the first run (compute, summed) s':52s} {sum(summary['stage_seconds'].values()):12.1f}")
    for stage, o in over.items():
        label = f"{stage}: {o['chunks']} chunks, span / compute s"
        print(f"{label:52s} {o['span_s']:6.1f}/{o['compute_s']:5.1f}")
        print(f"{'  orchestration overhead of ' + stage + ' %':52s} {100 * o['overhead_fraction']:12.1f} {'< 10':>10s}")
    cached = log2.count("Cached(")
    print(f"{'tasks Cached in the rerun (log lines)':52s} {cached:12d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
