"""The benchmark's selection section: the four methods on the bunny, beside the study (Tables 5.1, 5.2).

    python -m bench.run --only selection

One ``viewplan compare`` run of the pipeline (`bench.pipeline.run_pipeline`) with the
study's settings (the configuration's defaults, the axial depth of view): the same
generation stages as the generation section (cached when it ran first in the same
output folder), then Methods 1-3, the exact cover and the LP bound as the compare flow
runs them; the figures come from its ``compare.json`` and the artifacts, and the
targets (`TARGETS`) are checked.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from bench.pipeline import run_pipeline
from bench.selection_table import format_table, selection_rows
from viewplan.study import study

__all__ = ["TARGETS", "run_section", "check_targets", "format_targets"]

#: the selection's targets on a 2-core machine
TARGETS = {
    "weighted_seconds": 300.0,  # Method 2, 500 evaluations
    "annealing_trial_seconds": 30.0,  # Method 3, 1,000,000 iterations per trial
    "annealing_vs_greedy": 0.92,  # Method 3's count at most this times Method 1's
    "exact_gap": 0.01,  # proven gap of the exact cover ...
    "exact_seconds": 300.0,  # ... within this time
}


def check_targets(rows: list[dict], *, annealing_workers: int = 2) -> list[dict]:
    """One entry per target: ``name``, ``target``, ``value`` (what was reached), ``ok``.

    Method 3's time per trial is the wall time of a batch of ``annealing_workers``
    concurrent trials: its total over ``ceil(trials / annealing_workers)``.
    """
    by = {r["method"]: r for r in rows}
    g, weighted, annealing, ex = by["greedy"], by["weighted"], by["annealing"], by["exact"]
    trials = max(1, int(annealing["info"].get("trials", 1)))
    per_trial = annealing["seconds"] / math.ceil(trials / max(1, annealing_workers))
    gap = ex["gap"] if ex["gap"] is not None else float("inf")
    return [
        {"name": "Method 2 time (500 evaluations)", "target": f"<= {TARGETS['weighted_seconds']:.0f} s",
         "value": f"{weighted['seconds']:.1f} s", "ok": weighted["seconds"] <= TARGETS["weighted_seconds"]},
        {"name": "Method 2 count <= Method 1", "target": f"<= {g['count']}", "value": str(weighted["count"]),
         "ok": weighted["count"] <= g["count"]},
        {"name": "Method 3 time per trial (1M iterations)", "target": f"<= {TARGETS['annealing_trial_seconds']:.0f} s",
         "value": f"{per_trial:.1f} s ({trials} trials, {annealing['seconds']:.1f} s)", "ok": per_trial <= TARGETS["annealing_trial_seconds"]},
        {"name": "Method 3 count <= 0.92 x Method 1", "target": f"<= {TARGETS['annealing_vs_greedy'] * g['count']:.1f}",
         "value": str(annealing["count"]), "ok": annealing["count"] <= TARGETS["annealing_vs_greedy"] * g["count"]},
        {"name": "exact proven gap", "target": f"<= {100 * TARGETS['exact_gap']:.0f} % in {TARGETS['exact_seconds']:.0f} s",
         "value": f"{100 * gap:.2f} % in {ex['seconds']:.0f} s (count {ex['count']}, bound {ex['lower_bound']}, "
                  f"status {ex['status']}{', time-limited' if ex['time_limited'] else ''})",
         "ok": gap <= TARGETS["exact_gap"] and ex["seconds"] <= TARGETS["exact_seconds"] + 5.0},
    ]


def format_targets(checks: list[dict]) -> str:
    head = f"{'target':42s} {'wanted':>18s}  reached"
    lines = [head, "-" * len(head)]
    for c in checks:
        lines.append(f"{c['name']:42s} {c['target']:>18s}  {c['value']}  {'PASS' if c['ok'] else 'MISS'}")
    return "\n".join(lines)


def run_section(part_path: str, out_dir: str | Path, *, dov_mode: str = "axial", seed: int = 0) -> dict:
    """Compare every selection method on the part through the pipeline; print the table and the targets.

    Returns
    -------
    dict : ``instance`` (sizes), ``rows`` (`bench.selection_table.selection_rows`), ``targets``, ``seconds``
    """
    from viewplan.config import PlanConfig

    t0 = time.perf_counter()
    config = PlanConfig(seed=seed).updated(camera={"dov_mode": dov_mode})
    run = run_pipeline("compare", part_path, config, out_dir)
    if run.error:
        print(f"== Viewpoint selection: the compare run failed: {run.error} ==")
        return {"error": run.error}
    c = run.compare
    rows = selection_rows(c, run.run_dir)
    checks = check_targets(rows, annealing_workers=2)
    instance = {"part": part_path, "dov_mode": dov_mode, "faces": int(c["faces"]), "candidates": int(c["candidates"]),
                "run_wall_s": run.wall_s, "peak_mb": run.peak_mb}
    print(f"== Viewpoint selection: {c['faces']:,} faces x {c['candidates']:,} candidates "
          f"({dov_mode} DoV; study: {study('viewpoints'):,} candidates) ==")
    print(format_table(rows))
    print()
    print(format_targets(checks))
    print()
    return {"instance": instance, "rows": rows, "targets": checks, "seconds": time.perf_counter() - t0}
