"""The compare flow: every selection method on one part, with the proven lower bound (study Table 5.1).

Wiring only: the generation stages are `flows.plan.plan_viewpoints` (cached, so a
part already planned starts at the selection), then the weighted and annealing selections, the exact
cover and the LP bound, the choice of ``selection.method``, the PNG plots, a
Rerun recording with all four methods (``<run>/compare/recording.rrd``, so the
plan's own ``recording.rrd`` is left alone) and ``compare.json``.  The caller
prints `format_compare_table` of the result (re-exported here).
"""

from __future__ import annotations

from pathlib import Path

from prefect import flow
from prefect.task_runners import ThreadPoolTaskRunner

from flows.plan import one_blas_thread, plan_viewpoints, record_stages, task_runner_for
from tasks.compare import format_compare_table, write_compare_task
from tasks.plots import plot_selection_task
from tasks.segments import record_run_task
from tasks.report import config_digest, discarded_if_refused, prepare_run
from tasks.selection import choose_selection_task
from tasks.selection_exact import lower_bound_task, reduce_cover_task, select_exact_task
from tasks.selection_weighted import select_weighted_task
from tasks.selection_annealing import select_annealing_task
from viewplan.config import PlanConfig

__all__ = ["compare_part", "compare_part_for", "format_compare_table"]


@flow(name="compare_part", task_runner=ThreadPoolTaskRunner(max_workers=2), log_prints=True, persist_result=False)
def compare_part(part: str, config: PlanConfig = PlanConfig(), out_dir: str = "runs") -> dict:
    """Run the four selection methods and the lower bound on one part; returns ``compare.json``'s content.

    Parameters
    ----------
    part : path of the mesh or STEP file
    config : the plan's configuration (``selection.weighted``, ``.annealing``, ``.exact``; ``selection.method``
        names the one ``chosen``)
    out_dir : folder holding one run folder per part
    """
    record_stages()
    one_blas_thread()
    run = prepare_run(part, out_dir, config_digest(config))
    with discarded_if_refused(run):
        return _compare_prepared(run, config)


def _compare_prepared(run: dict, config: PlanConfig) -> dict:
    """The body of `compare_part` once its run folder is prepared."""
    run_dir = run["run_dir"]
    sel = config.selection
    refs = plan_viewpoints(run, config)
    refs["diagnosis"] = refs["diagnosis"].result()
    part_ref, vis, greedy = refs["part"], refs["visibility"], refs["select_greedy"]
    # one after the other: on a small machine, methods run side by side would slow each other's timings
    memory_gb = config.execution.memory_gb
    refs["cover_reduction"] = reduce_cover_task(run_dir, vis, memory_gb)
    refs["lower_bound"] = lower_bound_task(run_dir, vis, refs["cover_reduction"], sel.exact.model_dump(), memory_gb)
    units = {"units": refs["coverage_samples"]} if refs.get("coverage_samples") is not None else {}
    refs["select_weighted"] = select_weighted_task(run_dir, part_ref, vis, sel.weighted.model_dump(), config.seed, **units)
    refs["select_annealing"] = select_annealing_task(run_dir, part_ref, vis, greedy, sel.annealing.model_dump(), config.seed)
    refs["select_exact"] = select_exact_task(
        run_dir, part_ref, vis, refs["cover_reduction"], [greedy, refs["select_annealing"], refs["select_weighted"]], sel.exact.model_dump(),
        refs["lower_bound"], memory_gb, config.seed,
    )
    selections = [refs[f"select_{m}"] for m in ("greedy", "weighted", "annealing", "exact")]
    # the choice a plan with this configuration would make
    pool = [r for r in selections if sel.method != "best" or r["stage"].removeprefix("select_") in sel.best_of]
    refs["selection"] = choose_selection_task(
        run_dir, vis, pool, sel.method, refs["lower_bound"], sel.exact.model_dump(), config.seed
    )
    plot_selection_task(run_dir, part_ref, vis, selections, config.seed)
    record_run_task(str(Path(run_dir) / "compare"), refs)
    return write_compare_task(run_dir, vis, selections, refs["lower_bound"], refs["selection"], run["part_path"])


def compare_part_for(config: PlanConfig):
    """`compare_part` bound to the configuration's task runner (as `flows.plan.plan_part_for`)."""
    return compare_part.with_options(task_runner=task_runner_for(config))
