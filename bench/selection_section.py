"""The benchmark's selection section: the four methods on the bunny, beside the study (Tables 5.1, 5.2).

    python -m bench.run --only selection

The measurability matrix is built exactly as the generation section builds it
(`bench.run.measure_generation`, the default axial depth of view), then
`bench.selection.run_selection_bench` runs Methods 1-3, the exact cover and the
LP bound with the study's settings, and the issue's targets are checked.
"""

from __future__ import annotations

import math
import time

import numpy as np

from bench.run import measure_generation
from bench.selection import STUDY, format_table, run_selection_bench

__all__ = ["TARGETS", "run_section", "check_targets", "format_targets"]

#: issue 4's targets on a 2-core machine
TARGETS = {
    "pso_seconds": 300.0,  # Method 2, 500 evaluations
    "sa_trial_seconds": 30.0,  # Method 3, 1,000,000 iterations per trial
    "sa_vs_greedy": 0.92,  # Method 3's count at most this times Method 1's
    "exact_gap": 0.01,  # proven gap of the exact cover ...
    "exact_seconds": 300.0,  # ... within this time
}


def check_targets(rows: list[dict], *, sa_workers: int = 2) -> list[dict]:
    """One entry per target: ``name``, ``target``, ``value`` (what was reached), ``ok``.

    Method 3's time per trial is the wall time of a batch of ``sa_workers``
    concurrent trials: its total over ``ceil(trials / sa_workers)``.
    """
    by = {r["method"]: r for r in rows}
    g, pso, sa, ex = by["greedy"], by["pso"], by["sa"], by["exact"]
    trials = max(1, int(sa["info"].get("trials", 1)))
    per_trial = sa["seconds"] / math.ceil(trials / max(1, sa_workers))
    out = [
        {"name": "Method 2 time (500 evaluations)", "target": f"<= {TARGETS['pso_seconds']:.0f} s",
         "value": f"{pso['seconds']:.1f} s", "ok": pso["seconds"] <= TARGETS["pso_seconds"]},
        {"name": "Method 2 count <= Method 1", "target": f"<= {g['count']}", "value": str(pso["count"]),
         "ok": pso["count"] <= g["count"]},
        {"name": "Method 3 time per trial (1M iterations)", "target": f"<= {TARGETS['sa_trial_seconds']:.0f} s",
         "value": f"{per_trial:.1f} s ({trials} trials, {sa['seconds']:.1f} s)", "ok": per_trial <= TARGETS["sa_trial_seconds"]},
        {"name": "Method 3 count <= 0.92 x Method 1", "target": f"<= {TARGETS['sa_vs_greedy'] * g['count']:.1f}",
         "value": str(sa["count"]), "ok": sa["count"] <= TARGETS["sa_vs_greedy"] * g["count"]},
        {"name": "exact proven gap", "target": f"<= {100 * TARGETS['exact_gap']:.0f} % in {TARGETS['exact_seconds']:.0f} s",
         "value": f"{100 * ex['gap']:.2f} % in {ex['seconds']:.0f} s (count {ex['count']}, bound {ex['lower_bound']})",
         "ok": ex["gap"] <= TARGETS["exact_gap"] and ex["seconds"] <= TARGETS["exact_seconds"] + 5.0},
    ]
    return out


def format_targets(checks: list[dict]) -> str:
    head = f"{'target':42s} {'wanted':>18s}  reached"
    lines = [head, "-" * len(head)]
    for c in checks:
        lines.append(f"{c['name']:42s} {c['target']:>18s}  {c['value']}  {'PASS' if c['ok'] else 'MISS'}")
    return "\n".join(lines)


def run_section(part_path: str, *, dov_mode: str = "axial", seed: int = 0) -> dict:
    """Build the bunny's matrix, run every selection method, print the table and the targets.

    Parameters
    ----------
    part_path : the benchmark part (``../shared/parts/bunny_45k.ply``)
    dov_mode : depth-of-view reading of the matrix (the configuration's default)
    seed : random seed of generation and of the stochastic methods

    Returns
    -------
    dict : ``instance`` (sizes), ``rows`` (`run_selection_bench`), ``targets`` (`check_targets`), ``seconds``
    """
    from viewplan.config import PlanConfig

    t0 = time.perf_counter()
    figures, m, mesh = measure_generation(part_path, dov_mode, seed=seed, return_matrix=True)
    # the study's settings (the configuration's defaults), the exact cover given the target's 300 s
    config = PlanConfig(seed=seed).updated(camera={"dov_mode": dov_mode}, selection={"exact": {"time_limit_s": TARGETS["exact_seconds"]}})
    area = np.asarray(mesh.area_faces)
    rows = run_selection_bench(m, area, np.asarray(mesh.triangles), config)
    checks = check_targets(rows, sa_workers=2)
    instance = {"part": part_path, "dov_mode": dov_mode, "faces": int(m.shape[0]), "candidates": int(m.shape[1]),
                "nnz": int(m.nnz), "generation_s": figures["generation_s"]}
    print(f"== Viewpoint selection (issue 4): {m.shape[0]:,} faces x {m.shape[1]:,} candidates "
          f"({dov_mode} DoV; study: {STUDY['candidates']:,} candidates) ==")
    print(format_table(rows))
    print()
    print(format_targets(checks))
    print()
    return {"instance": instance, "rows": rows, "targets": checks, "seconds": time.perf_counter() - t0}
