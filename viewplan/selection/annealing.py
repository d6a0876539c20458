"""Viewpoint selection by simulated annealing (the study's Method 3, 3.2.2.3).

A trial keeps ``n0`` viewpoints.  Each iteration swaps ``n_swap`` of them with
unused ones; the cost of a solution is its missing area as a fraction of the area
measurable by all candidates (study eq. 3.3); the new solution replaces the
current one by the Metropolis criterion and the best one is tracked.  Both
``n_swap = max(1, round(swaps0 * exp(-decay * i)))`` and
``T = temperature0 * exp(-decay * i)`` follow the study's eq. 3.6.

Coverage is incremental: per-face counts of the selected viewpoints, so an
iteration touches only the faces of the swapped viewpoints.  Areas are summed in
64-bit fixed point, so the running missing area is exact (no drift over 10^6
iterations) and equals a full recount.

A solution is *valid* when its missing area is at most the area the greedy selection's last
viewpoint added (the study's relaxed criterion).  `select_annealing` lowers
``n0`` from below the greedy selection's count until a trial fails (what the study did by
hand), keeps the smallest valid solution and removes viewpoints that became
redundant.

Glossary: f faces, p candidate viewpoints, n selected viewpoints in a trial.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable

import numba
import numpy as np
import scipy.sparse as sp

from viewplan.selection.greedy import SelectionResult, _check, as_measurable, select_greedy

__all__ = [
    "AnnealingTrial",
    "CoverageProblem",
    "anneal_trial",
    "remove_redundant",
    "select_annealing",
]

#: fixed-point headroom of the area sums: the total area maps to about 2**_AREA_BITS units
_AREA_BITS = 60


@numba.njit(cache=True, nogil=True)
def _add_faces(j, col_ptr, col_idx, counts, area_q, missing):
    for t in range(col_ptr[j], col_ptr[j + 1]):
        face = col_idx[t]
        if counts[face] == 0:
            missing -= area_q[face]
        counts[face] += 1
    return missing


@numba.njit(cache=True, nogil=True)
def _remove_faces(j, col_ptr, col_idx, counts, area_q, missing):
    for t in range(col_ptr[j], col_ptr[j + 1]):
        face = col_idx[t]
        counts[face] -= 1
        if counts[face] == 0:
            missing += area_q[face]
    return missing


@numba.njit(cache=True, nogil=True)
def _counts_of(sel, col_ptr, col_idx, f):
    counts = np.zeros(f, dtype=np.int32)
    for j in sel:
        for t in range(col_ptr[j], col_ptr[j + 1]):
            counts[col_idx[t]] += 1
    return counts


@numba.njit(cache=True, nogil=True)
def _initial_missing(counts, area_q, total_q):
    """Missing area (fixed point) of the selection whose per-face counts are ``counts``."""
    missing = total_q
    for face in range(area_q.shape[0]):
        if counts[face] > 0:
            missing -= area_q[face]
    return missing


@numba.njit(cache=True, nogil=True)
def _schedule(it, temperature0, swaps0, decay, max_swap):
    """Temperature and swap count of iteration ``it`` (study eq. 3.6); n_swap in [1, max_swap]."""
    g = math.exp(-decay * it)
    temperature = temperature0 * g
    n_swap = int(round(swaps0 * g))
    if n_swap < 1:
        n_swap = 1
    if n_swap > max_swap:
        n_swap = max_swap
    return temperature, n_swap


@numba.njit(cache=True, nogil=True)
def _metropolis(diff, temperature, rng):
    """Accept a cost change ``diff``: always if it is no worse, else with probability exp(-diff / T)."""
    accept = diff <= 0.0
    if not accept:
        accept = rng.random() < math.exp(-diff / temperature) if temperature > 0.0 else False
    return accept


@numba.njit(cache=True, nogil=True)
def _trace_arrays(n_trace):
    """Empty trace arrays: iteration, new cost, current cost, best cost, temperature, n_swap."""
    return (np.empty(n_trace, dtype=np.int64), np.empty(n_trace), np.empty(n_trace), np.empty(n_trace),
            np.empty(n_trace), np.empty(n_trace, dtype=np.int64))


@numba.njit(cache=True, nogil=True)
def _record_trace(trace, k, it, new_cost, current_cost, best_cost, temperature, n_swap):
    """Write trace sample ``k``."""
    tr_it, tr_new, tr_cur, tr_best, tr_temp, tr_swap = trace
    tr_it[k] = it
    tr_new[k] = new_cost
    tr_cur[k] = current_cost
    tr_best[k] = best_cost
    tr_temp[k] = temperature
    tr_swap[k] = n_swap


@numba.njit(cache=True, nogil=True)
def _anneal_kernel(
    col_ptr,
    col_idx,
    area_q,
    total_q,
    sel,
    unused,
    rng,
    iterations,
    temperature0,
    swaps0,
    decay,
    trace_every,
    stop_at_zero,
):
    """Simulated annealing on a fixed-size selection; ``sel`` and ``unused`` are permuted in place.

    Returns (best selection, best missing, current missing, iterations run,
    trace arrays: iteration, new cost, current cost, best cost, temperature, n_swap).
    """
    counts = _counts_of(sel, col_ptr, col_idx, area_q.shape[0])
    current = _initial_missing(counts, area_q, total_q)
    best = current
    best_sel = sel.copy()
    inv_total = 1.0 / total_q
    n_trace = iterations // trace_every + 1
    trace = _trace_arrays(n_trace)
    k = 0
    n = sel.shape[0]
    u = unused.shape[0]
    max_swap = min(n, u)
    it = 0
    while it < iterations:
        if stop_at_zero and best == 0:
            break
        temperature, n_swap = _schedule(it, temperature0, swaps0, decay, max_swap)
        # partial Fisher-Yates: the first n_swap entries of sel / unused are the swapped ones
        for t in range(n_swap):
            r = t + rng.integers(0, n - t)
            sel[t], sel[r] = sel[r], sel[t]
            r = t + rng.integers(0, u - t)
            unused[t], unused[r] = unused[r], unused[t]
        new = current
        for t in range(n_swap):
            new = _add_faces(unused[t], col_ptr, col_idx, counts, area_q, new)
        for t in range(n_swap):
            new = _remove_faces(sel[t], col_ptr, col_idx, counts, area_q, new)
        diff = (new - current) * inv_total
        if _metropolis(diff, temperature, rng):
            for t in range(n_swap):
                sel[t], unused[t] = unused[t], sel[t]
            current = new
            if new < best:
                best = new
                best_sel[:] = sel
        else:
            for t in range(n_swap):
                _add_faces(sel[t], col_ptr, col_idx, counts, area_q, new)
            for t in range(n_swap):
                _remove_faces(unused[t], col_ptr, col_idx, counts, area_q, new)
        if it % trace_every == 0 and k < n_trace:
            _record_trace(trace, k, it, new * inv_total, current * inv_total, best * inv_total, temperature, n_swap)
            k += 1
        it += 1
    tr_it, tr_new, tr_cur, tr_best, tr_temp, tr_swap = trace
    return best_sel, best, current, it, tr_it[:k], tr_new[:k], tr_cur[:k], tr_best[:k], tr_temp[:k], tr_swap[:k]


class CoverageProblem:
    """A set-cover instance prepared for annealing: CSC arrays and fixed-point areas.

    Parameters
    ----------
    measurable : (f, p) sparse bool
    face_area : (f,) float, mm^2

    Attributes
    ----------
    total_area : float, mm^2
        Area measurable by all candidates (the cost's denominator, study eq. 3.3).
    area_q : (f,) int64
        Face areas in fixed-point units of ``unit_area`` mm^2 (zero for faces no
        candidate measures).
    """

    def __init__(self, measurable: sp.sparray, face_area: np.ndarray) -> None:
        m = as_measurable(measurable)
        face_area = _check(m, face_area)
        self.shape = m.shape
        self.col_ptr = m.indptr.astype(np.int64)
        self.col_idx = m.indices.astype(np.int64)
        seen = np.zeros(m.shape[0], dtype=bool)
        seen[self.col_idx] = True
        self.total_area = float(face_area[seen].sum())
        scale = math.ldexp(1.0, _AREA_BITS - math.ceil(math.log2(self.total_area))) if self.total_area > 0 else 1.0
        self.unit_area = 1.0 / scale
        self.area_q = np.where(seen, np.rint(face_area * scale), 0).astype(np.int64)
        self.total_q = int(self.area_q.sum())
        self.face_area = face_area

    def missing_q(self, selected_index: np.ndarray) -> int:
        """Missing area of a selection in fixed-point units (full recount)."""
        counts = _counts_of(np.asarray(selected_index, dtype=np.int64), self.col_ptr, self.col_idx, self.shape[0])
        return int(self.total_q - self.area_q[counts > 0].sum())

    def to_q(self, area_mm2: float) -> int:
        """An area in mm^2 in fixed-point units (rounded down, so a limit stays conservative)."""
        return int(math.floor(area_mm2 / self.unit_area))


@dataclass
class AnnealingTrial:
    """One annealing run at a fixed number of viewpoints.

    Attributes
    ----------
    n0 : int
    selected_index : (n0,) int64
        Best solution found (ascending indices).
    missing_area : float, mm^2
    valid : bool
        ``missing_area <= limit``.
    iterations : int
        Iterations run (fewer than asked when the missing area reached zero).
    trace : dict of str -> (t,) ndarray
        ``iteration``, ``cost`` (new solution), ``current_cost``, ``best_cost``,
        ``temperature``, ``n_swap``, subsampled.
    """

    n0: int
    selected_index: np.ndarray
    missing_area: float
    valid: bool
    iterations: int
    seconds: float
    trace: dict = field(default_factory=dict)


def anneal_trial(
    problem: CoverageProblem,
    n0: int,
    *,
    limit_area: float,
    temperature0: float = 10.0,
    swaps0: float = 4.0,
    decay: float = 5e-5,
    iterations: int = 1_000_000,
    trace_points: int = 1000,
    stop_at_zero: bool = True,
    seed: int | np.random.SeedSequence | None = None,
) -> AnnealingTrial:
    """Run simulated annealing with ``n0`` viewpoints.

    Metropolis acceptance: a new solution with cost difference ``diff = cost_new -
    cost_current`` is accepted if ``diff <= 0`` and otherwise with probability
    ``exp(-diff / T)``.  The study's eq. 3.4 prints ``exp(diff / T)``, which would
    accept every worse solution with probability > 1; the minus sign is the usual
    (physically correct) criterion and the one its description ("if the random
    number is lower than MAC ...", high T accepts almost everything) implies.

    Parameters
    ----------
    problem : CoverageProblem
    n0 : int
        Number of viewpoints kept, 1 <= n0 < p.
    limit_area : float, mm^2
        Largest missing area of a valid solution.
    temperature0, swaps0, decay, iterations
        Schedules ``T = temperature0 exp(-decay i)``,
        ``n_swap = max(1, round(swaps0 exp(-decay i)))``, for ``iterations`` iterations.
    trace_points : int
        About this many trace samples (every ``iterations // trace_points``-th iteration).
    stop_at_zero : bool
        Stop once the best solution misses nothing (it cannot improve further).
    seed : int or SeedSequence, optional
        Initial solution and every random draw (one ``np.random.default_rng``).

    Returns
    -------
    AnnealingTrial
    """
    p = problem.shape[1]
    if not 1 <= n0 < p:
        raise ValueError(f"n0 must be in [1, {p - 1}] (p = {p} candidates), got {n0}")
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    rng = np.random.default_rng(seed)
    perm = rng.permutation(p).astype(np.int64)
    sel, unused = perm[:n0].copy(), perm[n0:].copy()
    every = max(1, iterations // max(1, trace_points))
    t0 = time.perf_counter()
    best_sel, best_q, _cur, its, tr_it, tr_new, tr_cur, tr_best, tr_temp, tr_swap = _anneal_kernel(
        problem.col_ptr,
        problem.col_idx,
        problem.area_q,
        np.int64(problem.total_q),
        sel,
        unused,
        rng,
        int(iterations),
        float(temperature0),
        float(swaps0),
        float(decay),
        int(every),
        bool(stop_at_zero),
    )
    seconds = time.perf_counter() - t0
    limit_q = problem.to_q(limit_area)
    return AnnealingTrial(
        n0=int(n0),
        selected_index=np.sort(best_sel),
        missing_area=float(best_q) * problem.unit_area,
        valid=bool(best_q <= limit_q),
        iterations=int(its),
        seconds=seconds,
        trace={
            "iteration": tr_it,
            "cost": tr_new,
            "current_cost": tr_cur,
            "best_cost": tr_best,
            "temperature": tr_temp,
            "n_swap": tr_swap,
        },
    )


def remove_redundant(problem: CoverageProblem, selected_index: np.ndarray, *, limit_area: float = 0.0) -> np.ndarray:
    """Drop viewpoints whose removal keeps the missing area within ``limit_area``.

    Repeatedly removes the selected viewpoint with the smallest area measured by it
    alone (ties: lowest index) while the missing area stays <= ``limit_area``; with
    ``limit_area = 0`` only viewpoints all of whose faces are seen by others go.

    Parameters
    ----------
    problem : CoverageProblem
    selected_index : (n,) int
    limit_area : float, mm^2

    Returns
    -------
    (k,) int64
        The kept viewpoints, ascending; k <= n.
    """
    sel = np.unique(np.asarray(selected_index, dtype=np.int64))
    f = problem.shape[0]
    counts = _counts_of(sel, problem.col_ptr, problem.col_idx, f)
    missing = problem.total_q - int(problem.area_q[counts > 0].sum())
    slack = max(problem.to_q(limit_area), 0) - missing
    keep = np.ones(sel.size, dtype=bool)
    while True:
        alive = np.flatnonzero(keep)
        if alive.size == 0:
            break
        unique_q = np.empty(alive.size, dtype=np.int64)
        for i, a in enumerate(alive):
            faces = problem.col_idx[problem.col_ptr[sel[a]] : problem.col_ptr[sel[a] + 1]]
            unique_q[i] = problem.area_q[faces[counts[faces] == 1]].sum()
        i = int(np.argmin(unique_q))  # first minimum = lowest index among ties
        if unique_q[i] > slack:
            break
        a = alive[i]
        faces = problem.col_idx[problem.col_ptr[sel[a]] : problem.col_ptr[sel[a] + 1]]
        counts[faces] -= 1
        slack -= int(unique_q[i])
        keep[a] = False
    return sel[keep]


def _trial_seed(base: int, n0: int) -> np.random.SeedSequence:
    """The same (seed, n0) always gives the same trial, whatever order trials run in."""
    return np.random.SeedSequence([base, n0])


def _next_sizes(
    tried: dict[int, tuple[AnnealingTrial, int]],
    failed_below: int,
    best_count: int,
    *,
    first: int | None,
    step: int,
    workers: int,
    p: int,
    max_trials: int,
) -> list[int]:
    """The next round's trial sizes, untried and strictly between ``failed_below`` and ``best_count``.

    The first round starts at ``first`` (if given) and goes down by ``step``; until a trial below
    the best count fails, sizes go down from the best count by ``step``; after that, the gap is
    split into ``workers + 1`` equal parts.  At most ``max_trials`` trials in all.
    """
    lo, hi = failed_below, best_count  # try sizes strictly between
    if hi - lo <= 1:
        return []
    if first is not None and not tried:
        start = min(first, hi - 1)
        sizes = [start - i * step for i in range(workers)]
    elif not any(not t.valid and t.n0 < best_count for t, _ in tried.values()):
        sizes = [hi - (i + 1) * step for i in range(workers)]
    else:
        sizes = [lo + round((hi - lo) * (i + 1) / (workers + 1)) for i in range(workers)]
    out = []
    for s in sizes:
        s = int(min(max(s, lo + 1), hi - 1))
        if 1 <= s < p and s not in tried and s not in out:
            out.append(s)
    return out[: max(0, max_trials - len(tried))]


def _run_trials(
    problem: CoverageProblem,
    run: Callable[[int], AnnealingTrial],
    best_sel: np.ndarray,
    *,
    limit: float,
    first: int | None,
    step: int,
    workers: int,
    max_trials: int,
    on_iteration: Callable[[int, dict], None] | None,
) -> tuple[np.ndarray, AnnealingTrial | None, dict[int, tuple[AnnealingTrial, int]], list[int]]:
    """Rounds of up to ``workers`` concurrent trials (``run(n0)``) from the sizes `_next_sizes` picks.

    Each valid trial is pruned by `remove_redundant`; ``best_sel`` (the greedy selection) is
    replaced by any smaller pruned one.  Returns (best selection, its trial or None, tried:
    n0 -> (trial, pruned count or -1), n0 in trial order).
    """
    best_trial: AnnealingTrial | None = None
    best_count = best_sel.size
    failed_below = 0  # largest n0 < best_count known to fail
    tried: dict[int, tuple[AnnealingTrial, int]] = {}
    order: list[int] = []
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        while len(tried) < max_trials:
            sizes = _next_sizes(tried, failed_below, best_count, first=first, step=step, workers=workers,
                                p=problem.shape[1], max_trials=max_trials)
            if not sizes:
                break
            for trial in pool.map(run, sizes):
                count = -1
                if trial.valid:
                    pruned = remove_redundant(problem, trial.selected_index, limit_area=limit)
                    count = int(pruned.size)
                    if count < best_count:
                        best_count, best_sel, best_trial = count, pruned, trial
                tried[trial.n0] = (trial, count)
                order.append(trial.n0)
                if on_iteration is not None:
                    on_iteration(
                        len(order) - 1,
                        {
                            "n0": trial.n0,
                            "valid": trial.valid,
                            "missing_area": trial.missing_area,
                            "count": count,
                            "iterations": trial.iterations,
                            "seconds": trial.seconds,
                        },
                    )
            fails = [t.n0 for t, _ in tried.values() if not t.valid and t.n0 < best_count]
            failed_below = max(fails, default=0)
    return best_sel, best_trial, tried, order


def _annealing_result(
    problem: CoverageProblem,
    best_sel: np.ndarray,
    best_trial: AnnealingTrial | None,
    tried: dict[int, tuple[AnnealingTrial, int]],
    order: list[int],
    *,
    limit: float,
    count1: int,
    iterations: int,
    t0: float,
    seed: int | None,
) -> SelectionResult:
    """`select_annealing`'s result: the chosen trial's trace, the per-trial arrays and the info."""
    missing = problem.missing_q(best_sel) * problem.unit_area
    trace = dict(best_trial.trace) if best_trial is not None else {}
    trace.update(
        trial_n0=np.asarray(order, dtype=np.int64),
        trial_missing_area=np.asarray([tried[s][0].missing_area for s in order], dtype=np.float64),
        trial_valid=np.asarray([tried[s][0].valid for s in order], dtype=bool),
        trial_count=np.asarray([tried[s][1] for s in order], dtype=np.int64),
    )
    return SelectionResult(
        selected_index=best_sel.astype(np.int64),
        trace=trace,
        info={
            "count": int(best_sel.size),
            "valid": bool(missing <= limit + problem.unit_area),
            "missing_area": float(missing),
            "limit_area": limit,
            "n0": best_trial.n0 if best_trial is not None else None,
            "greedy_count": count1,
            "trials": len(order),
            "fallback": best_trial is None,
            "iterations": int(iterations),
            "seconds": time.perf_counter() - t0,
            "seed": seed,
        },
    )


def select_annealing(
    measurable: sp.sparray,
    face_area: np.ndarray,
    *,
    temperature0: float = 10.0,
    swaps0: float = 4.0,
    decay: float = 5e-5,
    iterations: int = 1_000_000,
    n0: int | None = None,
    n0_step: int = 0,
    max_trials: int = 12,
    workers: int = 2,
    greedy: SelectionResult | None = None,
    trace_points: int = 1000,
    seed: int | None = None,
    on_iteration: Callable[[int, dict], None] | None = None,
) -> SelectionResult:
    """Simulated annealing, with the study's manual search over ``n0`` automated.

    The greedy selection gives the validity limit (the area its last viewpoint added) and the
    starting size.  Trials run at ``n0 = best - step, best - 2 step, ...`` (best =
    smallest valid count so far, starting at the greedy selection's) until one fails, then the
    gap between the largest failed ``n0`` and the best count is bisected, until
    ``max_trials`` trials ran or no size is left to try.  Each valid trial's
    solution is pruned by `remove_redundant` (within the same limit).  Up to
    ``workers`` trials run at once in threads (the kernel releases the GIL); each
    trial's randomness depends only on ``(seed, n0)``, so the result does not
    depend on scheduling.  If no trial is valid the result is the greedy selection
    (``info["fallback"] = True``).

    Parameters
    ----------
    measurable : (f, p) sparse bool
    face_area : (f,) float, mm^2
    temperature0, swaps0, decay, iterations
        Annealing schedules of every trial (study: 10, 4, 5e-5, 1,000,000); see `anneal_trial`.
    n0 : int, optional
        First trial size (default: the greedy selection's count minus the step).
    n0_step : int
        Decrement between trials; 0 picks ``max(1, round(0.025 * count1))``.
    max_trials : int
    workers : int
        Trials run concurrently.
    greedy : SelectionResult, optional
        the greedy selection's result, if already computed.
    trace_points : int
        Trace samples per trial (keeps the trace small).
    seed : int, optional
    on_iteration : callable(trial, values), optional
        Called after each trial, in trial order, with ``{"n0", "valid",
        "missing_area", "count", "iterations", "seconds"}``.

    Returns
    -------
    SelectionResult
        ``selected_index`` ascending.  ``trace``: the chosen trial's subsampled
        ``iteration``, ``cost``, ``current_cost``, ``best_cost``, ``temperature``,
        ``n_swap``; and per trial ``trial_n0``, ``trial_missing_area``,
        ``trial_valid``, ``trial_count`` (after pruning; -1 when invalid).
        ``info``: ``count``, ``valid``, ``missing_area`` mm^2, ``limit_area`` mm^2,
        ``n0`` (of the chosen trial), ``greedy_count``, ``trials``, ``fallback``,
        ``seconds``.
    """
    t0 = time.perf_counter()
    problem = CoverageProblem(measurable, face_area)
    if greedy is None:
        greedy = select_greedy(measurable, face_area)
    count1 = int(greedy.info["count"])
    limit = float(greedy.trace["area_added"][-1]) if count1 > 0 else 0.0
    step = n0_step if n0_step > 0 else max(1, round(0.025 * count1))
    base = int(np.random.SeedSequence(seed).entropy) if seed is None else int(seed)
    run = lambda s: anneal_trial(  # noqa: E731
        problem,
        s,
        limit_area=limit,
        temperature0=temperature0,
        swaps0=swaps0,
        decay=decay,
        iterations=iterations,
        trace_points=trace_points,
        seed=_trial_seed(base, s),
    )
    best_sel, best_trial, tried, order = _run_trials(
        problem, run, np.sort(np.asarray(greedy.selected_index, dtype=np.int64)), limit=limit, first=n0, step=step,
        workers=workers, max_trials=max_trials, on_iteration=on_iteration)
    return _annealing_result(problem, best_sel, best_trial, tried, order, limit=limit, count1=count1,
                             iterations=iterations, t0=t0, seed=seed)
