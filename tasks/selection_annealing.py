"""Task: the annealing selection (the study's Method 3, 3.2.2.3), started from the greedy selection's result.

In its own module so that its cache code version covers `viewplan.selection.annealing` only.
"""

from __future__ import annotations

import numpy as np

from tasks._io import Stopwatch, load_reduced
from tasks._prefect import current_key, stage_task
from tasks.progress import Progress
from tasks.selection import read_face_unit, _order_by_area_added, _write_selection
from tasks.selection_greedy import read_greedy_result
from viewplan.selection.annealing import select_annealing

__all__ = ["select_annealing_task"]


@stage_task("select_annealing")
def select_annealing_task(run_dir: str, part: dict, measurable: dict, greedy: dict, annealing: dict, seed: int) -> dict:
    """The smallest valid annealed selection, redundant viewpoints removed.

    The greedy selection's artifact gives the first trial size (below its count) and the
    validity limit (the area its last viewpoint added).

    Parameters
    ----------
    run_dir : the run folder
    part, measurable, greedy : the ``part``, ``visibility`` and ``select_greedy`` artifacts
    annealing : `viewplan.config.AnnealingConfig` as a dict (``temperature0``, ``swaps0``,
        ``decay``, ``iterations``, ``n0_step``, ``max_trials``; optional ``workers``
        (default 2), ``trace_points`` (default 1000), ``n0``)
    seed : the plan's random seed

    Returns
    -------
    dict : reference of ``select_annealing``; ``selected_index`` in the greedy selection's order among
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
    trials = int(annealing.get("max_trials", 12))
    with Stopwatch() as sw, Progress("annealing trials", trials, unit="trials", stage="annealing",
                                     series=("count", "missing_area"), timeline="annealing_trial", run_dir=run_dir) as bar:
        result = select_annealing(
            m, area,
            temperature0=float(annealing["temperature0"]), swaps0=float(annealing["swaps0"]), decay=float(annealing["decay"]),
            iterations=int(annealing["iterations"]), n0=annealing.get("n0"), n0_step=int(annealing.get("n0_step", 0)),
            max_trials=int(annealing.get("max_trials", 12)), workers=int(annealing.get("workers", 2)),
            greedy=first, trace_points=int(annealing.get("trace_points", 1000)), seed=seed, on_iteration=bar.on_iteration,
        )
    order, steps = _order_by_area_added(m, area, result.selected_index)
    result.selected_index = order
    result.trace.update(steps)
    return _write_selection(
        run_dir, "select_annealing", key, result, red, {"annealing": annealing, "seed": seed},
        {"part": part["hash"], "measurable": measurable["hash"], "greedy": greedy["hash"]}, sw,
        face_unit=read_face_unit(measurable),
    )
