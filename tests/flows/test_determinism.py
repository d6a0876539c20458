"""Same part and seed, same plan, byte for byte: on one loaded core as on two idle ones."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.flows.conftest import SMALL_PLAN, plan_toml, run_cli


def _hashes(out) -> dict[tuple[str, str], str]:
    (run_dir,) = [p for p in out.iterdir() if not p.name.startswith(".")]
    lineage = json.loads((run_dir / "lineage.json").read_text())
    return {(a["artifact"], a["key"]): a["content_hash"] for a in lineage["artifacts"]}


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or (os.cpu_count() or 1) < 2, reason="needs two cores and CPU affinity")
def test_plan_is_identical_on_one_busy_core_and_two_idle_cores(tmp_path, demo_part, prefect_server):
    # the default selection (best of: local search, bound, MIP), SA included for its trials; the small
    # plan's grid, tour and masks, in small chunks so that every mapped stage runs several in parallel
    cfg = tmp_path / "c.toml"
    cfg.write_text(plan_toml(SMALL_PLAN, {
        "selection": {"best_of": ["greedy", "annealing", "exact"]},
        "selection.annealing": {"iterations": 20000, "max_trials": 3},
        "visibility": {"chunk_viewpoints": 256}, "distances": {"chunk_sources": 8}, "masks": {"chunk_stops": 8}}))
    idle = run_cli(["plan", str(demo_part), "--out", str(tmp_path / "idle"), "--config", str(cfg), "--quiet"],
                   tmp_path / "p1", api_url=prefect_server)
    assert idle.returncode == 0, idle.stderr[-3000:]
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"], preexec_fn=lambda: os.sched_setaffinity(0, {0}))
    try:
        loaded = run_cli(["plan", str(demo_part), "--out", str(tmp_path / "loaded"), "--config", str(cfg), "--quiet"],
                         tmp_path / "p2", api_url=prefect_server, preexec_fn=lambda: os.sched_setaffinity(0, {0}))
    finally:
        busy.kill()
        busy.wait()
    assert loaded.returncode == 0, loaded.stderr[-3000:]
    a, b = _hashes(tmp_path / "idle"), _hashes(tmp_path / "loaded")
    assert a.keys() == b.keys() and len(a) > 20
    different = {k for k in a if a[k] != b[k]}
    assert not different, sorted(different)
