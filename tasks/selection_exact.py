"""Tasks: the cover instance's reduction, the lower bound (Lagrangian, or the LP), and the exact set cover (HiGHS)
warm-started from the heuristics.

The reduction (`viewplan.selection.exact.reduce_set_cover`) is a stage of its own, ``cover_reduction``:
the bound and the exact cover both start from it and run side by side, so it is computed once
(on the refined bunny it is 10-20 s of the two cores, which the two stages did twice at once).

In their own module so that their cache code version covers `viewplan.selection.exact` (and
`viewplan.selection.lagrangian`) only.  Both stop on deterministic limits (iterations, nodes);
a wall-clock limit is an option, recorded as ``time_limited`` when it stops a solve.
Both estimate their model's memory first and step aside, with a one-line reason,
where it would exceed ``execution.memory_gb``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.sparse as sp

from tasks import store
from tasks._io import Stopwatch, load_reduced
from tasks._prefect import current_key, stage_task
from tasks.progress import Progress
from tasks.selection import read_face_unit, _order_by_area_added, _write_selection, read_lower_bound
from viewplan.selection.greedy import SelectionResult
from viewplan.selection.localsearch import estimate_step_entries, neighbour_list_entries, projected_steps
from viewplan.selection.exact import (
    ReductionProgress,
    SetCoverReduction,
    compute_lower_bound,
    estimate_cover_bytes,
    reduce_set_cover,
    select_exact,
)

__all__ = ["reduce_cover_task", "load_cover_reduction", "lower_bound_task", "select_exact_task", "memory_budget_bytes"]


def memory_budget_bytes(memory_gb: float) -> int:
    """What a stage may still allocate: ``memory_gb`` less what this process holds now (VmRSS), bytes."""
    rss = 0
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1]) * 1024
    except OSError:
        pass
    return int(memory_gb * (1 << 30)) - rss


def _too_big(rows: int, columns: int, nnz: int, memory_gb: float, solvers: tuple[str, ...]) -> str | None:
    need = estimate_cover_bytes(rows, columns, nnz, solvers=solvers)
    budget = memory_budget_bytes(memory_gb)
    if need > budget:
        return (f"the cover model ({rows:,} elements x {columns:,} viewpoints, {nnz:,} nonzeros) needs about "
                f"{need / (1 << 30):.1f} GB, more than the {max(budget, 0) / (1 << 30):.1f} GB left of "
                f"execution.memory_gb = {memory_gb:g}")
    return None


@stage_task("cover_reduction")
def reduce_cover_task(run_dir: str, measurable: dict, memory_gb: float) -> dict:
    """The set-cover instance of the elements after its sound reductions (forced, dominated and
    duplicate rows and columns), shared by the lower bound and the exact cover.

    Parameters
    ----------
    run_dir : the run folder
    measurable : the ``visibility`` artifact (its reduced element matrix)
    memory_gb : `viewplan.config.ExecutionConfig.memory_gb`

    Returns
    -------
    dict : reference of ``cover_reduction``: arrays ``indptr`` (c+1,), ``indices`` (nnz,) int64
        (the reduced matrix, CSC: rows of each kept column), ``column_index`` (c,),
        ``fixed_index`` (q,), ``dominator`` (p,) int64; attributes ``stats`` (sizes), ``rows``,
        ``nnz``, ``skipped`` (a one-line reason when it would not fit in memory: then the arrays
        are empty and both consumers step aside)
    """
    key = current_key()
    m = load_reduced(measurable).matrix
    progress = ReductionProgress()
    bar = Progress("cover reduction", 0, unit="entries (est.)", stage="cover_reduction", run_dir=run_dir,
                   since_start=True)
    with Stopwatch() as sw, bar:
        skipped = _too_big(m.shape[0], m.shape[1], m.nnz, memory_gb, ("reduce",))
        if skipped is None:
            with bar.polling(progress.read):
                red = reduce_set_cover(m, progress=progress)
            done = progress.read()[0]
            bar.update(done, total=done)
            a = sp.csc_array(red.matrix)
            a.sort_indices()
            arrays = {"indptr": a.indptr.astype(np.int64), "indices": a.indices.astype(np.int64),
                      "column_index": red.column_index, "fixed_index": red.fixed_index, "dominator": red.dominator}
            stats, rows = dict(red.stats), int(a.shape[0])
        else:
            empty = np.zeros(0, dtype=np.int64)
            arrays = {"indptr": np.zeros(1, dtype=np.int64), "indices": empty, "column_index": empty,
                      "fixed_index": empty, "dominator": empty}
            stats, rows = {}, 0
    ref = store.write_artifact(
        run_dir, "cover_reduction", key, arrays, params={"memory_gb": memory_gb},
        inputs={"measurable": measurable["hash"]},
        attrs={"stats": stats, "rows": rows, "nnz": int(arrays["indices"].size), "skipped": skipped, **sw.attrs()},
    )
    ref["meta"] = {"rows": rows, "skipped": skipped}
    return ref


def load_cover_reduction(reduction: dict) -> SetCoverReduction | None:
    """The `SetCoverReduction` of a ``cover_reduction`` artifact (None: the stage stepped aside)."""
    return _cover_reduction(reduction, store.read_attrs(reduction)["attrs"])


def _cover_reduction(reduction: dict, attrs: dict) -> SetCoverReduction | None:
    if attrs.get("skipped"):
        return None
    a = store.read_artifact(reduction, ["indptr", "indices", "column_index", "fixed_index", "dominator"])
    c = int(a["column_index"].size)
    matrix = sp.csc_array((np.ones(a["indices"].size, dtype=bool), a["indices"], a["indptr"]),
                          shape=(int(attrs["rows"]), c))
    return SetCoverReduction(matrix=matrix, column_index=a["column_index"], fixed_index=a["fixed_index"],
                             dominator=a["dominator"], stats=dict(attrs.get("stats") or {}))


def _reduction_within(reduction: dict, memory_gb: float, solvers) -> tuple[SetCoverReduction | None, str | None]:
    """The reduced instance and, if a consumer must step aside, why: the reduction stepped aside, or
    the ``solvers(nnz)`` that would run on it need more than ``memory_gb`` allows."""
    attrs = store.read_attrs(reduction)["attrs"]
    red = _cover_reduction(reduction, attrs)
    if red is None:
        return None, attrs["skipped"]
    (r, c), nnz = red.matrix.shape, red.matrix.nnz
    return red, _too_big(r, c, nnz, memory_gb, solvers(nnz))


@stage_task("lower_bound")
def lower_bound_task(run_dir: str, measurable: dict, reduction: dict, exact: dict, memory_gb: float) -> dict:
    """A proven lower bound on the number of viewpoints covering every measurable face.

    Computed once per matrix, shown next to every method's count and handed to
    the exact cover (which then does not solve the LP again).

    Parameters
    ----------
    run_dir : the run folder
    measurable : the ``visibility`` artifact (its reduced element matrix is used)
    reduction : the ``cover_reduction`` artifact of ``measurable``
    exact : `viewplan.config.ExactConfig` as a dict (``bound``, ``lagrangian_evaluations``,
        ``lagrangian_work``; for the LP ``ipm_iteration_limit``, ``time_limit_s``, ...)
    memory_gb : `viewplan.config.ExecutionConfig.memory_gb`

    Returns
    -------
    dict : reference of ``lower_bound``: array ``lower_bound`` (1,) int64 (-1 when it
        stepped aside); attributes ``method`` ("lp", "lagrangian", or "skipped"),
        ``skipped`` (the reason, or None), ``reduction`` (sizes), ``lp_value``,
        ``lp_status`` (with row generation: rows, LP solves, converged or stopped),
        ``lp_rounds``, ``lp_rows``, ``lp_rows_total``, ``lp_converged`` (the full LP's
        optimum), ``lp_round_rows``, ``lp_round_values``, ``time_limited``, ``seconds``
    """
    key = current_key()
    red_problem = load_reduced(measurable)
    m = red_problem.matrix
    counter = np.zeros(2, dtype=np.int64)  # the Lagrangian's evaluations done and planned, as it runs
    with Stopwatch() as sw:
        lp_max = exact.get("lp_max_nnz", 5_000_000)
        method = exact.get("bound", "lagrangian")
        red, skipped = _reduction_within(
            reduction, memory_gb,
            lambda nnz: ("lp",) if method == "lp" and (lp_max is None or nnz <= lp_max) else ("local_search",))
        # the line counts the bound's own work, the reduced instance read
        bar = Progress("lower bound", 0, unit="evaluations", stage="lower_bound", run_dir=run_dir)
        with bar, bar.polling(lambda: (int(counter[0]), int(counter[1]) or None)):
            if skipped is None:
                info = compute_lower_bound(
                    m, reduction=red, ipm_iteration_limit=int(exact["ipm_iteration_limit"]),
                    lp_rows_start=float(exact.get("lp_rows_start", 0.3)), lp_max_rounds=int(exact.get("lp_max_rounds", 20)),
                    lp_rows_per_round=exact.get("lp_rows_per_round"), lp_full_fraction=float(exact.get("lp_full_fraction", 0.5)),
                    lp_row_generation_nnz=int(exact.get("lp_row_generation_nnz", 1_000_000)),
                    lp_max_nnz=lp_max, method=method,
                    lagrangian_evaluations=int(exact.get("lagrangian_evaluations", 400)),
                    lagrangian_work=int(exact.get("lagrangian_work", 2_000_000_000)), time_limit_s=exact.get("time_limit_s"),
                    progress=counter,
                )
                stats = dict(red.stats)
            else:
                info, stats = {"lower_bound": -1, "method": "skipped"}, {}
    ref = store.write_artifact(
        run_dir, "lower_bound", key, {"lower_bound": np.asarray([info["lower_bound"]], dtype=np.int64)},
        params={"exact": exact, "memory_gb": memory_gb},
        inputs={"measurable": measurable["hash"], "reduction": reduction["hash"]},
        attrs={**{k: v for k, v in info.items() if k != "lower_bound"}, "skipped": skipped, "reduction": stats,
               "candidates": int(m.shape[1]), **sw.attrs()},
    )
    ref["meta"] = {"lower_bound": int(info["lower_bound"]), "skipped": skipped}
    return ref


#: what a neighbour-list entry costs against an entry the search visits (the lists' kernel is the
#: slower per entry), measured in default plans of the bunny (1.2 and 1.9, the lower bound running
#: beside both) and CTC-01 from STEP (1.4): only for the exact cover's progress line, never for a result
LIST_ENTRY_COST = 1.5

#: what one pick of the warm start's greedy cover costs, in search entries for each entry of a mean
#: column (the lazy greedy re-reads stale columns' rows, in Python), measured in default plans of the
#: bunny (830-2,300 under load, its columns of 730 rows) and CTC-01 from STEP (1,000-1,600, of 196):
#: only for the progress line
PICK_COLUMNS = 1400


class CoverSearchWork:
    """The exact cover's work in matrix entries visited (est.), estimated from its reduced instance and
    its warm starts and counted as it runs: what its progress line shows.

    Three parts, each counted by the cover's own loops as they run: the warm start's greedy cover
    (about as many picks as the smallest warm start has columns outside the forced ones, each
    `PICK_COLUMNS` mean columns' entries: ``pick_entries``), its share done the mean of its picks'
    share and its rows covered's (the lazy greedy's first picks cover most rows and take longest:
    at half its time a fifth of its picks, three quarters of its rows), the columns' neighbour lists
    (`neighbour_list_entries`, each `LIST_ENTRY_COST`) and the search's own work count, projected
    to its likely end (`projected_steps` times the entries per step: estimated from the instance,
    `estimate_step_entries`, until the search has stepped, then as counted).  All of the line's
    work is counted from its start, so its rate is measured from the start (``since_start``: a
    longer window than the lists' first counts, whose rate beside a neighbour stage swings by 2x);
    the MIP after them, when it runs, is not in this unit (the line holds).  Nothing computed
    depends on it.

    Parameters
    ----------
    matrix : (r, c) sparse bool, the reduced instance
    searched : whether the local search is asked for (a step budget above 0)
    limits : ``steps``, ``work``, ``stall``: the search's limits (`projected_steps`)
    warm_sizes : the warm starts' sizes (columns, forced ones included)
    fixed : the reduced instance's forced columns
    """

    def __init__(self, matrix, searched: bool, limits: dict, warm_sizes: Sequence[int] = (), fixed: int = 0) -> None:
        self.rows = int(matrix.shape[0])
        self.limits = dict(limits)
        self.list_entries = neighbour_list_entries(matrix) if searched and matrix.shape[0] else 0
        self.step_entries = estimate_step_entries(matrix) if self.list_entries else 0.0
        self.picks = max(1, min(warm_sizes) - int(fixed)) if matrix.shape[0] and len(warm_sizes) else 0
        self.pick_entries = PICK_COLUMNS * matrix.nnz / max(matrix.shape[1], 1)

    @staticmethod
    def searching(counter: np.ndarray) -> bool:
        """Whether the local search has begun (its lists or its steps), from the cover's ``counter``."""
        return int(counter[3]) > 0 or int(counter[0]) > 0

    def _start(self, counter: np.ndarray) -> float:
        """Entries of the warm start done, from the greedy's picks and rows covered (``counter[4:6]``)."""
        if not self.picks:
            return 0.0
        if self.searching(counter):  # the greedy is over once the search lists
            return self.pick_entries * self.picks
        picked, covered = (int(x) for x in counter[4:6]) if counter.size >= 6 else (0, 0)
        share = 0.5 * min(picked / self.picks, 1.0) + 0.5 * min(covered / max(self.rows, 1), 1.0)
        return self.pick_entries * self.picks * share

    def read(self, counter: np.ndarray) -> tuple[int, int]:
        """(entries done, entries in all as projected now) from the cover's ``counter``
        (steps begun, best step, work, neighbour-list entries scanned, greedy picks, rows they cover)."""
        steps, best, spent, listed = (int(x) for x in counter[:4])
        per_step = spent / steps if steps > 0 and spent > 0 else self.step_entries
        search = max(spent, round(projected_steps(steps, best, spent, **self.limits) * per_step))
        start, lists = self.pick_entries * self.picks, LIST_ENTRY_COST * self.list_entries
        done = round(self._start(counter) + LIST_ENTRY_COST * min(listed, self.list_entries)) + spent
        return done, max(round(start + lists) + search, done + 1)

    def finished(self, info: dict) -> int:
        """The entries of the whole cover, from its result's ``info`` (deterministic: counts only)."""
        work = int(info.get("local_search_work", 0))
        return round(self.pick_entries * self.picks + (LIST_ENTRY_COST * self.list_entries if work else 0)) + work


@stage_task("select_exact")
def select_exact_task(run_dir: str, part: dict, measurable: dict, reduction: dict, warm: list[dict], exact: dict,
                      bound: dict | None, memory_gb: float, seed: int) -> dict:
    """Minimum set cover of the measurable faces, its proven bound and gap.

    Parameters
    ----------
    run_dir : the run folder
    part, measurable : the ``part`` and ``visibility`` artifacts
    reduction : the ``cover_reduction`` artifact of ``measurable``
    warm : ``select_<method>`` artifacts whose selections warm-start the MIP (each is
        repaired to a full cover first; the smallest is the starting incumbent)
    exact : `viewplan.config.ExactConfig` as a dict (``local_search_steps``,
        ``mip_max_nnz``, ``node_limit``, ``lp_iteration_limit``, ``time_limit_s``
        (None: no wall-clock limit), ``mip_rel_gap``)
    bound : the ``lower_bound`` artifact (its bound is used, not recomputed), or None:
        then the stage does not wait for it (the plan flow computes it beside, and the
        ``selection`` stage reports the gap against it)
    memory_gb : `viewplan.config.ExecutionConfig.memory_gb`
    seed : the plan's seed (HiGHS's ``random_seed``)

    Returns
    -------
    dict : reference of ``select_exact``; ``selected_index`` in the greedy selection's order
        among its members; traces ``area_added``, ``missing_area`` (k,),
        attributes ``lower_bound``, ``gap``, ``time_limited``, ``skipped`` (a
        one-line reason when the model would not fit in memory: then the
        selection is empty and not valid), ``info`` (``status``, ``limit``,
        ``nodes``, ``warm_start_count``, ...), ``reduction``
    """
    key = current_key()
    red_problem = load_reduced(measurable)
    m, area = red_problem.matrix, red_problem.element_area
    starts = [store.read_artifact(r, ["selected_index"])["selected_index"] for r in warm]
    lb = read_lower_bound(bound) if bound is not None else {"lower_bound": -1}
    budget = int(exact.get("local_search_steps", 200_000))
    limits = {"steps": budget, "work": int(exact.get("local_search_work", 10_000_000_000)),
              "stall": int(exact.get("local_search_stall", 50_000))}
    # the local search's steps, best step, work and neighbour-list entries, and the greedy's picks and rows, as they run
    counter = np.zeros(6, dtype=np.int64)
    with Stopwatch() as sw:
        mip_max = exact.get("mip_max_nnz", 200_000)
        red, skipped = _reduction_within(
            reduction, memory_gb,
            lambda nnz: ("local_search",) + (("mip",) if mip_max is None or nnz <= mip_max else ()))
        work = CoverSearchWork(red.matrix, budget > 0, limits, [len(s) for s in starts],
                               red.fixed_index.size) if skipped is None else None
        # the line counts the cover's own work, from the reduced instance read on: all of it, so its rate is from its start
        with Progress("exact cover", 0 if work is None else work.read(counter)[1], unit="entries (est.)",
                      stage="select_exact", run_dir=run_dir, since_start=True) as bar:
            if work is not None:
                with bar.polling(lambda: work.read(counter)):
                    result = select_exact(
                        m, area, node_limit=exact.get("node_limit"), lp_iteration_limit=exact.get("lp_iteration_limit"),
                        time_limit_s=exact.get("time_limit_s"), mip_rel_gap=float(exact.get("mip_rel_gap", 0.0)),
                        warm_start=starts or None, reduction=red,
                        bound=lb["lower_bound"] if lb["lower_bound"] >= 0 else None, compute_bound=False,
                        local_search_steps=budget, local_search_work=limits["work"], local_search_stall=limits["stall"],
                        mip_max_nnz=mip_max, seed=seed, local_search_progress=counter,
                        on_iteration=lambda i, values: bar.hold("then the MIP") if values.get("phase") == "local_search" else None,
                    )
                done = work.finished(result.info)
                bar.update(done, total=done)  # the search's true end: the line is done
                order, steps = _order_by_area_added(m, area, result.selected_index)
                result.selected_index = order
                result.trace.update(steps)
            else:
                result = SelectionResult(
                    selected_index=np.zeros(0, dtype=np.int64),
                    trace={"area_added": np.zeros(0), "missing_area": np.zeros(0)},
                    info={"count": 0, "valid": False, "status": "skipped"},
                )
    return _write_selection(
        run_dir, "select_exact", key, result, red_problem, {"exact": exact, "memory_gb": memory_gb, "seed": seed},
        {"part": part["hash"], "measurable": measurable["hash"], "reduction": reduction["hash"],
         "warm": "".join(r["hash"] for r in warm),
         **({"bound": bound["hash"]} if bound is not None else {})}, sw,
        extra={"reduction": dict(result.info.get("reduction", {})), "warm_methods": [r["stage"] for r in warm],
               "skipped": skipped, "limit": result.info.get("limit")},
        face_unit=read_face_unit(measurable),
    )
