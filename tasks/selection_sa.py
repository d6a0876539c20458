"""Task: Method 3, simulated annealing (study 3.2.2.3), started from Method 1's result.

In its own module so that its cache code version covers `viewplan.selection.annealing` only.
"""

from __future__ import annotations

import numpy as np

from tasks._io import Stopwatch, load_reduced
from tasks._prefect import current_key, stage_task
from tasks.progress import Progress
from tasks.selection import read_face_unit, _order_by_area_added, _write_selection, read_greedy_result
from viewplan.selection.annealing import select_annealing

__all__ = ["select_sa_task"]


@stage_task("select_sa")
def select_sa_task(run_dir: str, part: dict, measurable: dict, greedy: dict, sa: dict, seed: int) -> dict:
    """Method 3: the smallest valid annealed selection, redundant viewpoints removed.

    Method 1's artifact gives the first trial size (below its count) and the
    validity limit (the area its last viewpoint added).

    Parameters
    ----------
    run_dir : the run folder
    part, measurable, greedy : the ``part``, ``visibility`` and ``select_greedy`` artifacts
    sa : `viewplan.config.AnnealingConfig` as a dict (``temperature0``, ``swaps0``,
        ``decay``, ``iterations``, ``n0_step``, ``max_trials``; optional ``workers``
        (default 2), ``trace_points`` (default 1000), ``n0``)
    seed : the plan's random seed

    Returns
    -------
    dict : reference of ``select_sa``; ``selected_index`` in Method 1's order among
        its members (see `tasks.selection._order_by_area_added`); traces
        ``area_added``, ``missing_area`` (k,), the chosen trial's ``iteration``,
        ``cost``, ``current_cost``, ``best_cost``, ``temperature``, ``n_swap`` (t,),
        and per trial ``trial_n0``, ``trial_count``, ``trial_valid``,
        ``trial_missing_area``.
    """
    key = current_key()
    red = load_reduced(measurable)
    m, area = red.matrix, red.element_area
    first = read_greedy_result(greedy)
    trials = int(sa.get("max_trials", 12))
    with Stopwatch() as sw, Progress("annealing trials", trials, unit="trials", stage="sa",
                                     series=("count", "missing_area"), timeline="sa_trial", run_dir=run_dir) as bar:
        result = select_annealing(
            m, area,
            temperature0=float(sa["temperature0"]), swaps0=float(sa["swaps0"]), decay=float(sa["decay"]),
            iterations=int(sa["iterations"]), n0=sa.get("n0"), n0_step=int(sa.get("n0_step", 0)),
            max_trials=int(sa.get("max_trials", 12)), workers=int(sa.get("workers", 2)),
            greedy=first, trace_points=int(sa.get("trace_points", 1000)), seed=seed, on_iteration=bar.on_iteration,
        )
    order, steps = _order_by_area_added(m, area, result.selected_index)
    result.selected_index = order
    result.trace.update(steps)
    return _write_selection(
        run_dir, "select_sa", key, result, red, {"sa": sa, "seed": seed},
        {"part": part["hash"], "measurable": measurable["hash"], "greedy": greedy["hash"]}, sw,
        face_unit=read_face_unit(measurable),
    )
