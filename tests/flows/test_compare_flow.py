"""The compare flow end to end on a small sphere: compare.json, plots, recording, and what a rerun recomputes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import trimesh

from tests.flows.conftest import SMALL_PLAN
from viewplan.config import PlanConfig

SMALL = {"weighted": {"evaluations": 6, "workers": 2},
         "annealing": {"iterations": 3000, "decay": 1e-3, "temperature0": 1.0, "max_trials": 3},
         "exact": {"time_limit_s": 20.0}}


def _artifacts(run_dir: Path, stage: str) -> set[str]:
    return {p.name for p in (run_dir / "artifacts").glob(f"{stage}-*.zarr")}


@pytest.mark.slow  # end to end through Prefect (the session's server)
def test_compare_part_writes_compare_json_and_reruns_only_what_changed(tmp_path, prefect_harness):
    from flows.compare import compare_part, format_compare_table

    part = tmp_path / "sphere.stl"
    trimesh.creation.icosphere(subdivisions=3, radius=30.0).export(part)
    config = PlanConfig().updated(**SMALL_PLAN).updated(selection=SMALL)  # the methods' budgets small too
    out = tmp_path / "runs"
    compare = compare_part(part=str(part), config=config, out_dir=str(out))

    run_dir = Path(compare["run_dir"])
    on_disk = json.loads((run_dir / "compare.json").read_text())
    assert on_disk["methods"].keys() == {"greedy", "weighted", "annealing", "exact"}
    for r in on_disk["methods"].values():
        assert {"count", "lower_bound", "gap", "seconds", "valid", "reduction_vs_candidates", "vs_greedy"} <= r.keys()
        assert r["count"] > 0 and r["seconds"] >= 0
    assert on_disk["lower_bound"] <= on_disk["methods"]["exact"]["count"] <= on_disk["methods"]["greedy"]["count"]
    assert on_disk["chosen"] in {"greedy", "annealing", "exact"}  # the default best_of
    assert (run_dir / "plots" / "coverage_exact.png").is_file() and (run_dir / "plots" / "annealing_cost.png").is_file()
    assert (run_dir / "compare" / "recording.rrd").is_file()
    assert "Method 3" in format_compare_table(on_disk)

    before = {s: _artifacts(run_dir, s) for s in ("select_greedy", "select_weighted", "select_annealing", "select_exact", "lower_bound")}
    # the annealing's parameters change: it reruns (and the exact cover, which it warm-starts); the rest is cached
    changed = config.updated(selection={**SMALL, "annealing": {**SMALL["annealing"], "iterations": 2000}})
    again = compare_part(part=str(part), config=changed, out_dir=str(out))
    after = {s: _artifacts(run_dir, s) for s in before}
    for s in ("select_greedy", "select_weighted", "lower_bound"):
        assert after[s] == before[s], s
    assert len(after["select_annealing"] - before["select_annealing"]) == 1
    assert again["methods"]["greedy"] == compare["methods"]["greedy"]
