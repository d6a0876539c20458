"""Exact minimum set cover of the measurable faces, with a proven lower bound.

The minimum number of viewpoints that together measure every face some candidate
measures (rows with no viewpoint are ignored) is an integer program::

    min sum_j x_j   s.t.   sum_{j measures i} x_j >= 1 for every row i,   x binary.

Before solving, the instance is reduced by rules that never change the optimum
(each is *sound*: an optimal cover of the reduced instance plus the fixed
columns is an optimal cover of the original):

* identical rows (faces with the same viewpoint set) are merged;
* a row whose viewpoint set strictly contains another row's set is dropped
  (covering the smaller row covers it); found exactly, by checking every row
  against the candidates in its rarest column;
* a column whose row set is contained in another column's is dropped (swap it for
  the larger one in any cover; identical columns keep the lowest index);
* a row with a single column forces that column into the cover.

These repeat until nothing changes.  HiGHS (``highspy``) then solves the LP
relaxation (its ceiling plus the forced columns is a valid lower bound on the
integer count) and the MIP, warm-started from the best heuristic solution given
(``setSolution``), single-threaded with a fixed random seed so that, up to the
time limit, a run is reproducible.

Glossary: f faces, p candidate viewpoints, r reduced rows, c reduced columns.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numba
import numpy as np
import scipy.sparse as sp

from viewplan.selection.localsearch import improve_cover
from viewplan.selection.greedy import SelectionResult, _check, as_measurable, select_greedy

__all__ = [
    "SetCoverReduction",
    "ReductionProgress",
    "reduce_set_cover",
    "estimate_cover_bytes",
    "compute_lower_bound",
    "lower_bound",
    "select_exact",
    "complete_cover",
]

#: an LP optimum within this of an integer still rounds down to it when taking the ceiling
_LP_INTEGRAL_TOL = 1e-6
#: a row the LP solution covers by less than 1 minus this is violated (row generation adds it)
_LP_COVER_TOL = 1e-6


@numba.njit(cache=True, nogil=True)
def _stamp_rarest(s, a_ptr, a_idx, b_ptr, stamp):
    """Stamp line s's entries with s and return its rarest entry (the one of fewest lines in ``b``):
    any line containing s's set is among that entry's lines."""
    rare = -1
    rare_len = 1 << 62
    for t in range(a_ptr[s], a_ptr[s + 1]):
        e = a_idx[t]
        stamp[e] = s
        le = b_ptr[e + 1] - b_ptr[e]
        if le < rare_len:
            rare_len = le
            rare = e
    return rare


@numba.njit(cache=True, nogil=True)
def _rarest_lengths(a_ptr, a_idx, b_ptr):
    """(n,) int64: for each line of ``a``, the fewest lines in ``b`` any of its entries has (0 for an
    empty line): the candidates `_superset_rows_part` compares it with."""
    n = a_ptr.shape[0] - 1
    out = np.zeros(n, dtype=np.int64)
    for s in range(n):
        best = -1
        for t in range(a_ptr[s], a_ptr[s + 1]):
            e = a_idx[t]
            le = b_ptr[e + 1] - b_ptr[e]
            if best < 0 or le < best:
                best = le
        out[s] = max(best, 0)
    return out


@numba.njit(cache=True, nogil=True)
def _superset_rows_part(a_ptr, a_idx, b_ptr, b_idx, order, check, part, parts, superset, weight, compared):
    """Mark in ``superset`` the rows that strictly contain a row ``order[o]`` with ``o % parts == part``
    and ``check`` set (compiled, GIL released: the parts run on threads of their own).

    ``compared[part]`` gets the ``weight`` of the rows this part has passed so far (checked or
    skipped), for a progress line; nothing here reads it."""
    n = a_ptr.shape[0] - 1
    m = b_ptr.shape[0] - 1
    stamp = np.full(m, -1, dtype=np.int64)
    passed = 0
    for o in range(part, n, parts):
        s = order[o]
        ls = a_ptr[s + 1] - a_ptr[s]
        if check[s]:
            passed += weight[s]
            compared[part] = passed
        if ls == 0 or superset[s] or not check[s]:
            continue
        rare = _stamp_rarest(s, a_ptr, a_idx, b_ptr, stamp)
        for u in range(b_ptr[rare], b_ptr[rare + 1]):
            r = b_idx[u]
            lr = a_ptr[r + 1] - a_ptr[r]
            if r == s or lr <= ls or superset[r]:
                continue
            spare = lr - ls  # columns of r that may lie outside s
            hit = 0
            for t in range(a_ptr[r], a_ptr[r + 1]):
                if stamp[a_idx[t]] == s:
                    hit += 1
                else:
                    spare -= 1
                    if spare < 0:
                        break
            if hit == ls:
                superset[r] = True


def _superset_rows(a_ptr, a_idx, b_ptr, b_idx, check=None, threads: int = 2, weight=None, compared=None):
    """Rows whose column set strictly contains another row's set.

    ``a`` is the matrix as CSR (row -> columns), ``b`` its transpose (column ->
    rows); rows are distinct.  Every row s is checked against the rows of its
    rarest column (any superset of s must be there); a row r is dropped from the
    check once it misses more of s's columns than it is longer.  A row already
    found to be a superset needs no check of its own (its subsets mark whatever
    it would), so rows are checked shortest first.  Only rows with ``check`` set are
    checked as subsets (after a column removal, only the rows that lost a column can
    have become subsets of others).  The rows are dealt to ``threads`` Python threads
    (the kernel releases the GIL; numba's own threading layer must not be entered from
    two stages at once); the marks are the same in any order: a row is marked exactly
    when it strictly contains another.  Returns (r,) bool.

    ``weight`` (r,) int64 and ``compared`` (at least ``threads``,) int64, optional: each part
    writes into ``compared[part]`` the weight of the rows it has passed (a progress line's
    count, read from another thread; nothing here depends on it).
    """
    n = a_ptr.shape[0] - 1
    superset = np.zeros(n, dtype=np.bool_)
    check = np.ones(n, dtype=np.bool_) if check is None else np.ascontiguousarray(check, dtype=np.bool_)
    order = np.argsort(a_ptr[1:] - a_ptr[:-1], kind="stable")  # short rows first: they mark the most
    parts = max(1, min(int(threads), 8)) if n > 10_000 else 1
    weight = np.zeros(n, dtype=np.int64) if weight is None else np.ascontiguousarray(weight, dtype=np.int64)
    compared = np.zeros(parts, dtype=np.int64) if compared is None or compared.size < parts else compared
    if parts == 1:
        _superset_rows_part(a_ptr, a_idx, b_ptr, b_idx, order, check, 0, 1, superset, weight, compared)
        return superset
    with ThreadPoolExecutor(max_workers=parts) as pool:
        list(pool.map(lambda k: _superset_rows_part(a_ptr, a_idx, b_ptr, b_idx, order, check, k, parts, superset,
                                                    weight, compared), range(parts)))
    return superset


@numba.njit(cache=True, nogil=True)
def _dominated_columns(a_ptr, a_idx, b_ptr, b_idx):
    """For each column, a column whose row set contains its own, else -1.

    ``a`` is the transpose as CSR (column -> rows), ``b`` the matrix as CSR (row ->
    columns).  Column s is dominated by r when rows(s) <= rows(r) and either r has
    more rows or the sets are equal and r < s (identical columns keep the lowest
    index), so following dominators always ends at a kept column.  Returns (c,) int64.
    """
    n = a_ptr.shape[0] - 1
    m = b_ptr.shape[0] - 1
    dominator = np.full(n, -1, dtype=np.int64)
    stamp = np.full(m, -1, dtype=np.int64)
    for s in range(n):
        ls = a_ptr[s + 1] - a_ptr[s]
        if ls == 0:
            continue
        rare = _stamp_rarest(s, a_ptr, a_idx, b_ptr, stamp)
        for u in range(b_ptr[rare], b_ptr[rare + 1]):
            r = b_idx[u]
            lr = a_ptr[r + 1] - a_ptr[r]
            if r == s or lr < ls or (lr == ls and r > s):
                continue
            hit = 0
            for t in range(a_ptr[r], a_ptr[r + 1]):
                if stamp[a_idx[t]] == s:
                    hit += 1
            if hit == ls:
                dominator[s] = r
                break
    return dominator


@numba.njit(cache=True, nogil=True)
def _first_rows(ptr, idx):  # pragma: no cover - compiled
    """(r,) bool: True at the first row of each group of rows whose stored indices are equal, in order.

    Rows are hashed into an open-addressing table of at least 2r slots; a row whose hash meets a
    kept row's is compared with it entry by entry, so equal hashes of different rows never merge.
    """
    r = ptr.shape[0] - 1
    cap = 2
    while cap < 2 * r:
        cap *= 2
    mask = np.uint64(cap - 1)
    table = np.empty(cap, np.int64)
    for s in range(cap):
        table[s] = -1
    hashes = np.empty(r, np.uint64)
    keep = np.zeros(r, np.bool_)
    for i in range(r):
        h = np.uint64(0xCBF29CE484222325) ^ np.uint64(ptr[i + 1] - ptr[i])
        for q in range(ptr[i], ptr[i + 1]):
            h = (h ^ np.uint64(idx[q])) * np.uint64(0x100000001B3)
        h ^= h >> np.uint64(31)
        h *= np.uint64(0x9E3779B97F4A7C15)
        h ^= h >> np.uint64(29)
        hashes[i] = h
        slot = h & mask
        while True:
            j = table[slot]
            if j < 0:
                table[slot] = i
                keep[i] = True
                break
            if hashes[j] == h and ptr[j + 1] - ptr[j] == ptr[i + 1] - ptr[i]:
                same = True
                for t in range(ptr[i + 1] - ptr[i]):
                    if idx[ptr[i] + t] != idx[ptr[j] + t]:
                        same = False
                        break
                if same:
                    break
            slot = (slot + np.uint64(1)) & mask
    return keep


def _unique_rows(a: sp.csr_array) -> np.ndarray:
    """Index of the first row of each group of identical rows (ascending): rows are equal when their
    stored indices are, in order (`_first_rows`)."""
    keep = _first_rows(a.indptr.astype(np.int64), a.indices.astype(np.int64))
    return np.flatnonzero(keep).astype(np.int64)


@dataclass
class SetCoverReduction:
    """A set-cover instance after sound reductions.

    Attributes
    ----------
    matrix : (r, c) sparse bool CSC
        Reduced rows x kept columns.
    column_index : (c,) int64
        Original viewpoint index of each reduced column.
    fixed_index : (q,) int64
        Viewpoints forced into every minimum cover (rows with a single column).
    dominator : (p,) int64
        For a dropped column, a column whose row set contains its (-1 for kept,
        fixed or unused columns); follow it to map any cover into the kept columns.
    stats : dict
        Sizes before and after each step (``rows_measurable``, ``rows_unique``,
        ``rows``, ``columns``, ``fixed``, ``rounds``, ``seconds``).
    """

    matrix: sp.csc_array
    column_index: np.ndarray
    fixed_index: np.ndarray
    dominator: np.ndarray
    stats: dict = field(default_factory=dict)

    def map_cover(self, selected_index: np.ndarray) -> np.ndarray:
        """Reduced-column positions (c-space) of a selection, dropped columns replaced by dominators."""
        pos = np.full(self.dominator.size, -1, dtype=np.int64)
        pos[self.column_index] = np.arange(self.column_index.size)
        out = set()
        for j in np.asarray(selected_index, dtype=np.int64):
            while pos[j] < 0 and self.dominator[j] >= 0:
                j = self.dominator[j]
            if pos[j] >= 0:
                out.add(int(pos[j]))
        return np.asarray(sorted(out), dtype=np.int64)


#: what the reduction's steps cost, in matrix entries hashed or copied (one entry of the duplicate-row
#: pass is 1), measured on the bunny and CTC-01: per nonzero, the first copy and sort of the matrix,
#: the count of the first subset check's rows (each row's rarest column), a duplicate-row pass, the
#: drop of unused columns, a round's copies and transposes before its subset check and after it; per
#: candidate row compared in the subset check, ``pair``.  Only for `ReductionProgress`, never for a result.
_REDUCE_COST = {"copy": 0.7, "rarest": 0.4, "unique": 1.0, "columns": 0.5, "round_before": 1.1, "round_after": 1.4,
                "pair": 0.56}

#: the first subset check's candidate rows for each row, until they are counted, as a share of a mean
#: column's length (a row's rarest column is at most of about that length: 0.47 on the bunny, 0.69 on
#: CTC-01 from STEP): only for `ReductionProgress`
_RAREST_SHARE = 0.65


class ReductionProgress:
    """How far `reduce_set_cover` is, in entries (est.): its steps weighed by `_REDUCE_COST`.

    The reduction writes it as it goes (its subset checks through ``compared``, from the
    threads that run them); a progress line reads `read` from a thread of its own.  The total
    is the steps so far plus the round under way and, while rounds still change the instance,
    one more of the size of the last; at the end it is what was done.  Nothing the reduction
    computes depends on it.
    """

    def __init__(self) -> None:
        self.done = 0.0  # entries of the steps finished
        self.ahead = 0.0  # entries still expected, the running subset check's included
        self.pairs = 0.0  # pair weight of the running subset check (its rows passed: ``compared``)
        self.compared = np.zeros(8, dtype=np.int64)

    def step(self, entries: float, ahead: float) -> None:
        """A step of ``entries`` is finished; ``ahead`` entries are expected after it."""
        self.done += float(entries)
        self.ahead = max(0.0, float(ahead))

    def read(self) -> tuple[int, int]:
        """(entries done, entries in all as projected now)."""
        running = _REDUCE_COST["pair"] * min(float(self.compared.sum()), self.pairs)
        done = self.done + running
        return int(done), int(max(done + 1, self.done + self.ahead))


def _round_ahead(nnz: int, pairs: float = 0.0) -> float:
    """Entries a round costs on ``nnz`` nonzeros whose subset check compares ``pairs`` rows."""
    return (_REDUCE_COST["round_before"] + _REDUCE_COST["unique"] + _REDUCE_COST["round_after"]) * nnz \
        + _REDUCE_COST["pair"] * pairs


def _subset_pairs(a: sp.csr_array) -> float:
    """Rows the subset check compares, in all: each row's rarest column's length, summed."""
    col_ptr = np.r_[0, np.cumsum(np.bincount(a.indices, minlength=a.shape[1]))].astype(np.int64)
    return float(_rarest_lengths(a.indptr.astype(np.int64), a.indices.astype(np.int64), col_ptr).sum())


def _dominated_rows(a: sp.csr_array, changed: np.ndarray, nnz: int, progress: ReductionProgress) -> np.ndarray:
    """`_superset_rows` of a round's ``a`` (sorted CSR) for the rows ``changed``, counted into
    ``progress`` (the round began on ``nnz`` nonzeros); (r,) bool."""
    cost = _REDUCE_COST
    at = sp.csr_array(a.T)
    at.sort_indices()
    a_ptr, a_idx, b_ptr = a.indptr.astype(np.int64), a.indices.astype(np.int64), at.indptr.astype(np.int64)
    weight = _rarest_lengths(a_ptr, a_idx, b_ptr)
    weight[~changed] = 0
    progress.compared[:] = 0
    progress.pairs = float(weight.sum())
    progress.step((cost["round_before"] + cost["unique"]) * nnz,
                  cost["pair"] * progress.pairs + cost["round_after"] * nnz + _round_ahead(a.nnz))
    dom_r = _superset_rows(a_ptr, a_idx, b_ptr, at.indices.astype(np.int64), check=changed, weight=weight,
                           compared=progress.compared)
    progress.step(cost["pair"] * progress.pairs, cost["round_after"] * nnz + _round_ahead(a.nnz))
    progress.pairs = 0.0
    progress.compared[:] = 0
    return dom_r


def reduce_set_cover(measurable: sp.sparray, *, max_rounds: int = 20,
                     progress: ReductionProgress | None = None) -> SetCoverReduction:
    """Reduce the cover instance of a measurability matrix (see the module docstring).

    Parameters
    ----------
    measurable : (f, p) sparse bool
    max_rounds : int
        Upper bound on the rounds of (rows, columns, forced columns) reductions.
    progress : ReductionProgress, optional
        Kept up to date as the reduction runs (for a progress line; nothing here reads it).

    Returns
    -------
    SetCoverReduction
    """
    t0 = time.perf_counter()
    progress = ReductionProgress() if progress is None else progress
    m = as_measurable(measurable)
    f, p = m.shape
    a = sp.csr_array(m)
    a.sort_indices()
    nnz0 = int(a.nnz)
    cost = _REDUCE_COST
    progress.step(cost["copy"] * nnz0, (cost["rarest"] + cost["unique"] + cost["columns"]) * nnz0 + 2 * _round_ahead(nnz0)
                  + cost["pair"] * _RAREST_SHARE * a.shape[0] * nnz0 / max(p, 1))
    pairs0 = _subset_pairs(a)  # the first round's subset check: the bulk of the work
    progress.step(cost["rarest"] * nnz0, (cost["unique"] + cost["columns"]) * nnz0 + 2 * _round_ahead(nnz0) + cost["pair"] * pairs0)
    rows = np.flatnonzero(np.diff(a.indptr) > 0)
    stats = {"rows_measurable": int(rows.size), "columns_used": 0}
    a = a[rows]
    a = sp.csr_array(a[_unique_rows(a)])
    if a.nnz < nnz0:  # duplicates gone: the subset check's rows are fewer
        pairs0 = _subset_pairs(a)
    progress.step(cost["unique"] * nnz0, cost["columns"] * nnz0 + 2 * _round_ahead(a.nnz) + cost["pair"] * pairs0)
    stats["rows_unique"] = int(a.shape[0])
    cols = np.arange(p, dtype=np.int64)
    used = np.diff(sp.csc_array(a).indptr) > 0
    a = sp.csr_array(a[:, used])
    cols = cols[used]
    stats["columns_used"] = int(cols.size)
    progress.step(cost["columns"] * nnz0, 2 * _round_ahead(a.nnz) + cost["pair"] * pairs0)
    dominator = np.full(p, -1, dtype=np.int64)
    fixed: list[int] = []
    rounds = 0
    changed = np.ones(a.shape[0], dtype=bool)  # rows that may have become subsets of others
    for rounds in range(1, max_rounds + 1):
        before = a.shape
        # forced columns: rows with exactly one column
        single = np.diff(a.indptr) == 1
        if single.any():
            forced = np.unique(a.indices[a.indptr[:-1][single]])
            fixed.extend(int(c) for c in cols[forced])
            hit = np.asarray(a[:, forced].sum(axis=1)).ravel() > 0
            keep_c = np.ones(a.shape[1], dtype=bool)
            keep_c[forced] = False
            a = sp.csr_array(a[~hit][:, keep_c])  # the rows left never held a forced column
            changed = changed[~hit]
            cols = cols[keep_c]
        if a.shape[0] == 0:
            break
        a.sort_indices()
        nnz = int(a.nnz)
        # identical rows (column removal can create new duplicates)
        first = _unique_rows(a)
        a, changed = sp.csr_array(a[first]), changed[first]
        # dominated rows
        a = sp.csr_array(a[~_dominated_rows(a, changed, nnz, progress)])
        a.sort_indices()
        # dominated columns (identical ones: keep the lowest index)
        at = sp.csr_array(a.T)
        at.sort_indices()
        dom_by = _dominated_columns(at.indptr.astype(np.int64), at.indices.astype(np.int64), a.indptr.astype(np.int64), a.indices.astype(np.int64))
        dom_c = dom_by >= 0
        changed = np.zeros(a.shape[0], dtype=bool)
        if dom_c.any():
            dominator[cols[dom_c]] = cols[dom_by[dom_c]]
            changed = np.asarray(a[:, np.flatnonzero(dom_c)].sum(axis=1)).ravel() > 0
            a = sp.csr_array(a[:, ~dom_c])
            cols = cols[~dom_c]
            empty_c = np.diff(sp.csc_array(a).indptr) == 0
            if empty_c.any():  # columns that lost all their rows to forced columns
                a = sp.csr_array(a[:, ~empty_c])
                cols = cols[~empty_c]
        if a.shape == before:
            progress.step(cost["round_after"] * nnz, 0.0)
            break
        progress.step(cost["round_after"] * nnz, _round_ahead(a.nnz))
    progress.ahead = 0.0
    stats.update(rows=int(a.shape[0]), columns=int(cols.size), fixed=len(fixed), rounds=rounds, seconds=time.perf_counter() - t0)
    return SetCoverReduction(
        matrix=sp.csc_array(a, dtype=bool),
        column_index=cols.astype(np.int64),
        fixed_index=np.asarray(sorted(fixed), dtype=np.int64),
        dominator=dominator,
        stats=stats,
    )


def _greedy_cover(a: sp.csc_array, picks: np.ndarray | None = None) -> np.ndarray:
    """Unweighted greedy cover of the reduced rows (column positions, pick order): `select_greedy`
    with every row weighing one, so the most rows still uncovered first, ties to the lowest column.
    ``picks`` (2,) int64, optional: the picks made and the rows they cover, advanced at each pick
    (for a progress line, never read here)."""
    def count(_step: int, values: dict) -> None:
        picks[0] += 1
        picks[1] += int(round(values["area_added"]))  # every row weighs one: the rows it newly covers

    return select_greedy(a, np.ones(a.shape[0]), on_iteration=None if picks is None else count).selected_index


def _repair(a: sp.csc_array, chosen: np.ndarray) -> np.ndarray:
    """Add columns (greedily) until ``chosen`` covers every reduced row; then drop redundant ones."""
    r, c = a.shape
    chosen = list(np.unique(chosen))
    cover = np.zeros(r, dtype=np.int64)
    for j in chosen:
        cover[a.indices[a.indptr[j] : a.indptr[j + 1]]] += 1
    if (cover == 0).any():
        sub = a[cover == 0]
        extra = _greedy_cover(sp.csc_array(sub))
        for j in extra:
            chosen.append(int(j))
            cover[a.indices[a.indptr[j] : a.indptr[j + 1]]] += 1
    # drop columns all of whose rows are covered twice (last chosen first)
    for j in sorted(chosen, reverse=True):
        rows = a.indices[a.indptr[j] : a.indptr[j + 1]]
        if np.all(cover[rows] >= 2):
            cover[rows] -= 1
            chosen.remove(j)
    return np.asarray(sorted(chosen), dtype=np.int64)


def _highs(
    a: sp.csc_array,
    *,
    integer: bool,
    time_limit_s: float | None,
    node_limit: int | None,
    mip_rel_gap: float,
    seed: int,
    simplex_iteration_limit: int | None = None,
    ipm_iteration_limit: int | None = None,
):
    """A single-threaded, seeded HiGHS model of the unicost cover of ``a``; limits are deterministic
    (iterations, nodes) unless ``time_limit_s`` is given."""
    import highspy

    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    h.setOptionValue("random_seed", int(seed) % (2**31 - 1))
    if time_limit_s is not None:
        h.setOptionValue("time_limit", float(time_limit_s))
    if simplex_iteration_limit is not None:
        h.setOptionValue("simplex_iteration_limit", int(simplex_iteration_limit))
    if ipm_iteration_limit is not None:
        h.setOptionValue("ipm_iteration_limit", int(ipm_iteration_limit))
    if integer:
        h.setOptionValue("mip_rel_gap", float(mip_rel_gap))
        if node_limit is not None:
            h.setOptionValue("mip_max_nodes", int(node_limit))
    r, c = a.shape
    lp = highspy.HighsLp()
    lp.num_col_ = c
    lp.num_row_ = r
    lp.col_cost_ = np.ones(c)
    lp.col_lower_ = np.zeros(c)
    lp.col_upper_ = np.ones(c)
    lp.row_lower_ = np.ones(r)
    lp.row_upper_ = np.full(r, highspy.kHighsInf)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = a.indptr.astype(np.int32)
    lp.a_matrix_.index_ = a.indices.astype(np.int32)
    lp.a_matrix_.value_ = np.ones(a.nnz)
    if integer:
        lp.integrality_ = [highspy.HighsVarType.kInteger] * c
    h.passModel(lp)
    return h


def _lp_bound(a: sp.csc_array, *, ipm_iteration_limit: int, time_limit_s: float | None, seed: int):
    """One interior-point solve of the cover LP of ``a``: (bound, primal x (c,), optimal?, status).

    Weak duality, for any row duals y >= 0 whatever the solver's tolerances: every cover x in
    [0, 1]^c has sum(x) >= sum(y) - sum(max(0, A^T y - 1)) (the dual objective of the LP with its
    x <= 1 bounds), and sum(x) >= sum(y) / max(A^T y) (y scaled to A^T y <= 1).  The bound is
    the larger of the two.  The first is the one that holds its strength: where columns sit at
    x = 1, their reduced costs push A^T y above 1 there (on NIST CTC-05's LP max(A^T y) = 1.84 on
    24 columns), and scaling alone gave 252 where the LP's optimum is 462.4; the first gives 462.4.
    """
    import highspy

    h = _highs(a, integer=False, time_limit_s=time_limit_s, node_limit=None, mip_rel_gap=0.0, seed=seed,
               ipm_iteration_limit=ipm_iteration_limit)
    # interior point (IPX): on the bunny's reduced LP (28k x 4k) 15-20 s, where dual simplex
    # did not finish in 300 s.  No crossover (a vertex is not needed, and it cost 15 %): the
    # bound is certified from the interior point's duals instead
    h.setOptionValue("solver", "ipm")
    h.setOptionValue("run_crossover", "off")
    h.run()
    status = h.getModelStatus()
    if status != highspy.HighsModelStatus.kOptimal:
        return float("nan"), None, False, h.modelStatusToString(status)
    sol = h.getSolution()
    y = np.maximum(np.asarray(sol.row_dual, dtype=np.float64), 0.0)  # (r,)
    load = sp.csr_array(a).T @ y if y.size else np.zeros(a.shape[1])  # (c,) A^T y
    worst = float(load.max()) if load.size else 0.0
    bound = max(float(y.sum()) / max(1.0, worst), float(y.sum() - np.maximum(load - 1.0, 0.0).sum()))
    return bound, np.asarray(sol.col_value, dtype=np.float64), True, h.modelStatusToString(status)


@dataclass(frozen=True)
class LpOutcome:
    """The bound's LP as solved: its value (incl. the forced columns) and how it was reached.

    ``rounds`` LP solves on ``rows`` of the ``rows_total`` reduced rows (all of them without
    row generation); ``converged``: no row is left uncovered, so the value is the full LP's;
    ``full_bound``: the bound (the value's ceiling) is the full LP's, converged or proven by
    ``upper``, an upper bound on the full LP's value; ``round_rows`` and ``round_values``, per
    solve, the rows it had and the bound it proved.
    """

    value: float
    solved: bool
    seconds: float
    status: str
    rounds: int = 0
    rows: int = 0
    rows_total: int = 0
    converged: bool = False
    full_bound: bool = False
    upper: float = math.inf
    round_rows: tuple[int, ...] = ()
    round_values: tuple[float, ...] = ()


def _violated_rows(csr: sp.csr_array, x: np.ndarray, active: np.ndarray) -> np.ndarray:
    """Rows outside ``active`` that ``x`` (c,) leaves uncovered, the most violated first (ties by
    index): (u,) int64, (0,) when ``x`` covers every row."""
    slack = 1.0 - csr @ x  # (r,) > 0 where a row is not covered
    index = np.flatnonzero((~active) & (slack > _LP_COVER_TOL))
    return index[np.argsort(-slack[index], kind="stable")].astype(np.int64)


def _repaired_value(csr: sp.csr_array, x: np.ndarray) -> float:
    """An upper bound on the full LP's optimum: the sum of ``x`` (c,), clipped to [0, 1] and
    repaired to cover every row.  Each row it leaves short names the one of its columns in most
    short rows (ties: larger x), which is raised by the most any of its rows lacks, so that one
    raise serves every short row sharing that column; the result is scaled by its least coverage
    (1 up to rounding) and clipped to 1, which keeps every row covered."""
    xr = np.clip(x, 0.0, 1.0)
    lack = 1.0 - csr @ xr  # (r,)
    short = np.flatnonzero(lack > 0.0)
    if short.size:
        sub = csr[short]
        in_short = np.bincount(sub.indices, minlength=csr.shape[1])  # (c,) short rows per column, >= 1 here
        weight = sp.csr_array((in_short[sub.indices] + 0.5 * xr[sub.indices], sub.indices, sub.indptr), shape=sub.shape)
        raise_by = np.zeros_like(xr)
        np.maximum.at(raise_by, np.asarray(weight.argmax(axis=1)).ravel(), lack[short])
        xr = np.minimum(xr + raise_by, 1.0)
    least = min(1.0, float((csr @ xr).min()))  # 1 but for rounding: scaled by it, xr covers every row
    return float(np.minimum(xr / least, 1.0).sum()) if least > 0.0 else math.inf


def _solve_lp(
    red: SetCoverReduction, *, ipm_iteration_limit: int, time_limit_s: float | None = None, seed: int = 0,
    rows_start: float = 0.3, max_rounds: int = 20, rows_per_round: int | None = None,
    row_generation_nnz: int = 1_000_000, full_fraction: float = 0.5, until_converged: bool = False,
) -> LpOutcome:
    """LP relaxation of the reduced instance, on all its rows or by row generation.

    On instances above ``row_generation_nnz`` nonzeros the LP is solved on a subset of its rows:
    first the ``rows_start`` fraction of the rows with the fewest columns (the hardest to
    cover), then again with the rows the last solution leaves uncovered added (all of them, or
    the ``rows_per_round`` most violated), until it covers every row: its LP optimum is then the
    full LP's.  It stops before (unless ``until_converged``) once the bound's ceiling is proven
    the full LP's: its solution, repaired to cover every row (`_repaired_value`), bounds the full
    LP from above by at most that ceiling.  Where a round would have more than ``full_fraction``
    of the rows, it has them all (the full LP): an interior point's time grows faster than its
    rows, and rounds at that size each cost about as much as the full LP (NIST CTC-05: the full
    LP 21 s, converging from 80 % of the rows 64 s; the refined bunny: 47 s, and 94 s from 52 %).
    ``max_rounds`` LP solves in all is the work limit that may stop it first.  The LP of any
    subset of the rows bounds the cover from below, so every round's value is a proven bound;
    the best is kept.  Deterministic: the subsets depend on the instance only.
    """
    t0 = time.perf_counter()
    a = red.matrix
    fixed, r = float(red.fixed_index.size), int(a.shape[0])
    if r == 0:
        return LpOutcome(fixed, True, 0.0, "empty", converged=True, full_bound=True, upper=fixed)
    if a.nnz <= row_generation_nnz or rows_start >= 1.0:
        value, _, optimal, status = _lp_bound(a, ipm_iteration_limit=ipm_iteration_limit, time_limit_s=time_limit_s, seed=seed)
        return LpOutcome(value + fixed, optimal, time.perf_counter() - t0, status, rounds=1, rows=r, rows_total=r,
                         converged=optimal, full_bound=optimal, round_rows=(r,), round_values=(value + fixed,) if optimal else ())
    csr = sp.csr_array(a)
    active = np.zeros(r, dtype=bool)
    active[np.argsort(np.diff(csr.indptr), kind="stable")[: max(1, int(rows_start * r))]] = True
    value, st, left, converged, full_bound, upper = float("nan"), "not solved", -1, False, False, math.inf
    round_rows: list[int] = []
    round_values: list[float] = []
    while len(round_rows) < max(1, int(max_rounds)):
        rows = np.flatnonzero(active)
        v, x, optimal, st = _lp_bound(sp.csc_array(csr[rows]), ipm_iteration_limit=ipm_iteration_limit,
                                      time_limit_s=time_limit_s, seed=seed)
        round_rows.append(int(rows.size))
        if not optimal:
            break
        round_values.append(v + fixed)
        value = v if math.isnan(value) else max(value, v)  # each round's LP is a bound; keep the best
        violated = _violated_rows(csr, x, active)
        left, converged = int(violated.size), violated.size == 0
        upper = min(upper, _repaired_value(csr, x) + fixed)
        # the full LP's value is in [value, upper]: once upper is at most the bound's ceiling, so is
        # the full LP's ceiling, and no further round can raise the bound
        full_bound = converged or upper <= _ceil_bound(value + fixed) + _LP_INTEGRAL_TOL
        if converged or (full_bound and not until_converged):
            break
        active[violated[:rows_per_round]] = True
        if active.sum() > full_fraction * r:  # as large as the full LP, and more rounds to come
            active[:] = True
    status = _row_generation_status(st, round_rows, r, left, converged, full_bound, upper,
                                    len(round_values) == len(round_rows))
    return LpOutcome(value + fixed, not math.isnan(value), time.perf_counter() - t0, status,
                     rounds=len(round_rows), rows=round_rows[-1], rows_total=r, converged=converged,
                     full_bound=full_bound, upper=upper, round_rows=tuple(round_rows), round_values=tuple(round_values))


def _row_generation_status(st: str, round_rows: list[int], rows_total: int, left: int, converged: bool,
                           full_bound: bool, upper: float, last_solved: bool) -> str:
    """One line: how the row-generated LP ended (the solver's status of its last solve first)."""
    n = len(round_rows)
    head = f"{st} (row generation: {round_rows[-1]:,} of {rows_total:,} rows in {n} LP solve{'s' if n > 1 else ''}"
    if converged:
        return head + ", converged: the full LP's optimum)"
    if full_bound:
        return head + f", {left:,} rows left uncovered, but the full LP is at most {upper:,.3f}: the same bound)"
    if not last_solved:
        return head + ", the last one unsolved: the bound is the best earlier round's)" if n > 1 else head + ")"
    return head + f", stopped by exact.lp_max_rounds with {left:,} rows left uncovered: at most the full LP's)"


def _ceil_bound(value: float) -> int:
    return int(math.ceil(value - _LP_INTEGRAL_TOL))


#: memory per nonzero of the reduced instance, bytes: the reduction (CSR/CSC copies, the row
#: dictionary), the local search (int64 CSC + CSR), an interior-point LP, a HiGHS MIP
_BYTES_PER_NNZ = {"reduce": 60, "local_search": 32, "lp": 200, "mip": 160}
#: ... per row and per column of an LP or MIP model
_BYTES_PER_LINE = 2048


def estimate_cover_bytes(rows: int, columns: int, nnz: int, *, solvers: tuple[str, ...] = ("reduce", "mip")) -> int:
    """Memory a cover stage needs for an (rows x columns, nnz) instance, bytes (an estimate).

    ``solvers`` names what runs on it: ``reduce`` (the row/column reduction),
    ``local_search``, ``lp`` (interior point), ``mip`` (HiGHS); the per-nonzero costs
    are `_BYTES_PER_NNZ`, plus `_BYTES_PER_LINE` per row and column for a model.
    """
    per = sum(_BYTES_PER_NNZ[s] for s in solvers)
    lines = (int(rows) + int(columns)) * _BYTES_PER_LINE if {"lp", "mip"} & set(solvers) else 0
    return int(nnz) * per + lines


def compute_lower_bound(
    measurable: sp.sparray,
    *,
    reduction: SetCoverReduction | None = None,
    ipm_iteration_limit: int = 400,
    lp_rows_start: float = 0.3,
    lp_max_rounds: int = 20,
    lp_rows_per_round: int | None = None,
    lp_row_generation_nnz: int = 1_000_000,
    lp_full_fraction: float = 0.5,
    lp_until_converged: bool = False,
    lp_max_nnz: int | None = 5_000_000,
    method: str = "lagrangian",
    lagrangian_evaluations: int = 400,
    lagrangian_work: int = 2_000_000_000,
    time_limit_s: float | None = None,
    progress: np.ndarray | None = None,
) -> dict:
    """A proven lower bound on the number of viewpoints covering every measurable face.

    ``method = "lagrangian"`` (the default): ``ceil`` of the Lagrangian bound of the reduced
    instance plus the forced viewpoints (`viewplan.selection.lagrangian.lagrangian_bound`:
    smoothed dual ascent for at most ``lagrangian_evaluations`` evaluations and at most
    ``lagrangian_work`` nonzero visits in all, a work limit, not a time limit).  On the bunny
    it is 132 where the LP's is 134, in a few seconds where the LP takes tens.

    ``method = "lp"``: ``ceil`` of the LP relaxation of the reduced instance plus the forced
    viewpoints (HiGHS's interior point, stopped by an iteration limit, not by
    time; the value is that of its duals scaled to feasibility, so it is a bound
    whatever the solver's tolerances), on instances of at most ``lp_max_nnz`` nonzeros;
    above ``lp_row_generation_nnz`` by row generation (`_solve_lp`: from the ``lp_rows_start``
    fraction of the rows, adding those left uncovered, at most ``lp_rows_per_round`` (None:
    all) a round, all of them once a round would have more than ``lp_full_fraction`` of them,
    until none is left, which is the full LP's optimum, or (unless
    ``lp_until_converged``) until the bound is proven the full LP's, or ``lp_max_rounds`` LP
    solves were spent), a proven bound at every round.  Above ``lp_max_nnz``, or if the first
    LP stops unsolved, the bound is the Lagrangian one.

    ``progress`` ((2,) int64, optional) gets the Lagrangian's evaluations done and planned as
    it runs (`viewplan.selection.lagrangian.lagrangian_bound`); it changes nothing computed.

    Returns
    -------
    dict
        ``lower_bound`` (int), ``method`` ("lp" or "lagrangian"), ``seconds`` (of the bound),
        with the Lagrangian ``lagrangian_value``, ``lagrangian_evaluations``,
        ``lagrangian_stage_values``; with the LP ``lp_value``,
        ``lp_optimal``, ``lp_status``, ``lp_seconds``, ``time_limited``; how the LP was
        reached: ``lp_rounds`` (LP solves), ``lp_rows`` of ``lp_rows_total`` reduced rows in
        the last, ``lp_converged`` (True: its value is the full LP's), ``lp_full_bound`` (True:
        the bound is the full LP's, converged or proven by ``lp_upper``, an upper bound on the
        full LP's value, None if not computed), ``lp_round_rows`` and
        ``lp_round_values`` (per solve: its rows and the bound it proved).
    """
    if method not in ("lagrangian", "lp"):
        raise ValueError(f"method must be 'lagrangian' or 'lp', not {method!r}")
    red = reduction if reduction is not None else reduce_set_cover(measurable)
    nnz = int(red.matrix.nnz)
    lagrangian = {"evaluations": lagrangian_evaluations, "work": lagrangian_work, "progress": progress}
    if method == "lagrangian":
        return _lagrangian_outcome(red, **lagrangian)
    if lp_max_nnz is None or nnz <= lp_max_nnz:
        lp = _solve_lp(
            red, ipm_iteration_limit=ipm_iteration_limit, time_limit_s=time_limit_s, rows_start=lp_rows_start,
            max_rounds=lp_max_rounds, rows_per_round=lp_rows_per_round, row_generation_nnz=lp_row_generation_nnz,
            full_fraction=lp_full_fraction, until_converged=lp_until_converged)
    else:
        lp = LpOutcome(float("nan"), False, 0.0, f"not run: {nnz:,} nonzeros above lp_max_nnz",
                       rows_total=int(red.matrix.shape[0]))
    out = {"lp_value": lp.value, "lp_optimal": bool(lp.solved), "lp_status": lp.status, "lp_seconds": lp.seconds,
           "time_limited": lp.status.startswith("Time limit reached"), "lp_rounds": lp.rounds, "lp_rows": lp.rows,
           "lp_rows_total": lp.rows_total, "lp_converged": bool(lp.converged), "lp_full_bound": bool(lp.full_bound),
           "lp_upper": lp.upper if math.isfinite(lp.upper) else None,
           "lp_round_rows": list(lp.round_rows), "lp_round_values": list(lp.round_values)}
    if lp.solved:
        return {**out, "lower_bound": _ceil_bound(lp.value), "method": "lp", "seconds": lp.seconds}
    return {**out, **_lagrangian_outcome(red, **lagrangian)}


def _lagrangian_outcome(red: SetCoverReduction, *, evaluations: int, work: int, progress: np.ndarray | None = None) -> dict:
    """`compute_lower_bound`'s Lagrangian part: the bound of the reduced instance plus its forced columns."""
    from viewplan.selection.lagrangian import _SMOOTHING, lagrangian_bound

    t0 = time.perf_counter()
    nnz = max(int(red.matrix.nnz), 1)
    budget = max(len(_SMOOTHING), min(int(evaluations), int(work) // nnz))
    lag = lagrangian_bound(red.matrix, evaluations=budget, progress=progress)
    fixed = int(red.fixed_index.size)
    return {"lower_bound": fixed + lag.lower_bound, "method": "lagrangian", "lagrangian_value": fixed + lag.bound_value,
            "lagrangian_evaluations": lag.evaluations,
            "lagrangian_stage_values": [fixed + v for v in lag.stage_values], "seconds": time.perf_counter() - t0}


def lower_bound(
    measurable: sp.sparray,
    face_area: np.ndarray | None = None,
    *,
    reduction: SetCoverReduction | None = None,
    ipm_iteration_limit: int = 400,
    time_limit_s: float | None = None,
    method: str = "lagrangian",
) -> int:
    """`compute_lower_bound`'s bound alone (``face_area`` is ignored: every measurable face counts)."""
    return int(compute_lower_bound(measurable, reduction=reduction, ipm_iteration_limit=ipm_iteration_limit,
                                   time_limit_s=time_limit_s, method=method)["lower_bound"])


def _start_bound(m: sp.csc_array, red: SetCoverReduction, *, bound: int | None, compute_bound: bool,
                 time_limit_s: float | None) -> tuple[int, float]:
    """The lower bound the search starts from and the LP value behind it (NaN if none was solved):
    ``bound`` if given, else `compute_lower_bound`'s, else the forced columns (plus one if any row is left)."""
    if bound is None and compute_bound:
        lb = compute_lower_bound(m, reduction=red, time_limit_s=time_limit_s, method="lp")
        return int(lb["lower_bound"]), float(lb["lp_value"])
    if bound is None:
        return int(red.fixed_index.size) + (1 if red.matrix.shape[0] > 0 else 0), float("nan")
    return int(bound), float("nan")


def _warm_start(red: SetCoverReduction, warm_start: np.ndarray | Sequence[np.ndarray] | None,
                picks: np.ndarray | None = None) -> np.ndarray:
    """The smallest of the given selections and a greedy, each repaired to a full cover of the
    reduced rows (reduced-column positions; empty when no row is left); the greedy's picks are
    counted into ``picks`` (2,: picks, rows covered) as it runs, if given."""
    a = red.matrix
    starts = []
    if warm_start is not None:
        ws = [warm_start] if isinstance(warm_start, np.ndarray) and warm_start.ndim == 1 else list(warm_start)
        starts = [_repair(a, red.map_cover(np.asarray(s, dtype=np.int64))) for s in ws]
    if a.shape[0] > 0:
        starts.append(_repair(a, _greedy_cover(a, picks)))
    return min(starts, key=len) if starts else np.zeros(0, dtype=np.int64)


def _local_search_phase(red: SetCoverReduction, start: np.ndarray, lp_bound: int, *, steps: int, work: int,
                        stall: int | None, seed: int, progress: np.ndarray | None = None) -> tuple[np.ndarray, int, int, int]:
    """`improve_cover` from ``start`` unless it already meets ``lp_bound`` (or there is nothing to do):
    (cover, step it was found at, steps done, work spent)."""
    a = red.matrix
    if a.shape[0] > 0 and steps > 0 and len(start) + red.fixed_index.size > lp_bound:
        ls = improve_cover(a, start, steps=steps, work=work, seed=seed, stall=stall, progress=progress)
        return ls.cover, ls.best_step, ls.steps, ls.work
    return start, 0, 0, 0


@dataclass
class _MipOutcome:
    """What the MIP phase of `select_exact` ends with (``chosen``: reduced-column positions)."""

    chosen: np.ndarray
    status: str = "optimal"
    nodes: int = 0
    dual_bound: float = 0.0
    time_limited: bool = False
    limit: str | None = None


def _solve_mip(
    a: sp.csc_array,
    red: SetCoverReduction,
    start: np.ndarray,
    lp_bound: int,
    *,
    time_limit_s: float | None,
    node_limit: int | None,
    mip_rel_gap: float,
    lp_iteration_limit: int | None,
    seed: int,
) -> _MipOutcome:
    """HiGHS's MIP on the reduced instance from the incumbent ``start``; its cover replaces
    ``start`` only if it is a full cover and no larger."""
    import highspy

    c = a.shape[1]
    h = _highs(a, integer=True, time_limit_s=time_limit_s, node_limit=node_limit, mip_rel_gap=mip_rel_gap, seed=seed,
               simplex_iteration_limit=lp_iteration_limit)
    sol = highspy.HighsSolution()
    x0 = np.zeros(c)
    x0[start] = 1.0
    sol.col_value = x0
    sol.value_valid = True
    h.setSolution(sol)
    h.run()
    status = h.getModelStatus()
    out = _MipOutcome(chosen=start, status=h.modelStatusToString(status), dual_bound=float(lp_bound))
    info = h.getInfo()
    out.nodes = int(info.mip_node_count)
    if info.mip_dual_bound == info.mip_dual_bound:  # not NaN
        out.dual_bound = max(out.dual_bound, float(info.mip_dual_bound) + red.fixed_index.size)
    x = np.asarray(h.getSolution().col_value)
    if x.size == c:
        cand = np.flatnonzero(x > 0.5)
        cover = np.asarray(a[:, cand].sum(axis=1)).ravel() if cand.size else np.zeros(a.shape[0])
        if np.all(cover > 0) and cand.size <= len(start):
            out.chosen = cand
    out.time_limited = status == highspy.HighsModelStatus.kTimeLimit
    out.limit = {
        highspy.HighsModelStatus.kTimeLimit: "time",
        highspy.HighsModelStatus.kIterationLimit: "lp_iterations",
        highspy.HighsModelStatus.kSolutionLimit: "nodes",
    }.get(status)
    if out.limit is None and status != highspy.HighsModelStatus.kOptimal and out.nodes >= (node_limit or 1 << 62):
        out.limit = "nodes"
    return out


def _mip_phase(
    red: SetCoverReduction,
    start: np.ndarray,
    lp_bound: int,
    *,
    mip_max_nnz: int | None,
    time_limit_s: float | None,
    t0: float,
    node_limit: int | None,
    mip_rel_gap: float,
    lp_iteration_limit: int | None,
    seed: int,
) -> _MipOutcome:
    """`_solve_mip` where the start is above the bound and the instance within ``mip_max_nnz``;
    else the start, with a status saying why (``time_limit_s`` counts from ``t0``)."""
    a = red.matrix
    above = a.shape[0] > 0 and len(start) + red.fixed_index.size > lp_bound
    if above and not (mip_max_nnz is None or a.nnz <= mip_max_nnz):
        return _MipOutcome(chosen=start, dual_bound=float(lp_bound), limit="mip_max_nnz", status=(
            f"local search (MIP not run: {a.nnz:,} nonzeros above exact.mip_max_nnz = {mip_max_nnz:,})"))
    if above:
        remaining = None if time_limit_s is None else max(1.0, time_limit_s - (time.perf_counter() - t0))
        return _solve_mip(a, red, start, lp_bound, time_limit_s=remaining, node_limit=node_limit,
                          mip_rel_gap=mip_rel_gap, lp_iteration_limit=lp_iteration_limit, seed=seed)
    status = "optimal (warm start meets the LP bound)" if a.shape[0] > 0 else "optimal"
    return _MipOutcome(chosen=start, status=status, dual_bound=float(lp_bound))


def _cover_outcome(m: sp.csc_array, red: SetCoverReduction, chosen: np.ndarray, lp_bound: int,
                   dual_bound: float) -> tuple[np.ndarray, int, int, bool, float]:
    """The selection (viewpoints, ascending), its count, the proven bound (at most the count),
    whether it covers every measurable face, and the gap."""
    selected = np.sort(np.concatenate([red.fixed_index, red.column_index[chosen]])).astype(np.int64)
    bound = max(lp_bound, _ceil_bound(dual_bound))
    count = int(selected.size)
    bound = min(bound, count)
    counts = np.asarray(m[:, selected].sum(axis=1)).ravel() if count else np.zeros(m.shape[0])
    measurable_rows = np.diff(sp.csr_array(m).indptr) > 0
    valid = bool(np.all(counts[measurable_rows] > 0))
    gap = (count - bound) / count if count else 0.0
    return selected, count, bound, valid, gap


def select_exact(
    measurable: sp.sparray,
    face_area: np.ndarray,
    *,
    node_limit: int | None = 500,
    lp_iteration_limit: int | None = 20_000,
    time_limit_s: float | None = None,
    mip_rel_gap: float = 0.0,
    warm_start: np.ndarray | Sequence[np.ndarray] | None = None,
    reduction: SetCoverReduction | None = None,
    bound: int | None = None,
    compute_bound: bool = True,
    local_search_steps: int = 200_000,
    local_search_work: int = 10_000_000_000,
    local_search_stall: int | None = 50_000,
    mip_max_nnz: int | None = 200_000,
    seed: int | None = None,
    on_iteration: Callable[[int, dict], None] | None = None,
    local_search_progress: np.ndarray | None = None,
) -> SelectionResult:
    """Minimum set cover of the measurable faces by integer programming (HiGHS).

    Parameters
    ----------
    measurable : (f, p) sparse bool
    face_area : (f,) float, mm^2 (only checked; every measurable face counts)
    node_limit : int, optional
        Branch-and-bound node limit (deterministic).
    lp_iteration_limit : int, optional
        Simplex iterations HiGHS may spend in all, root LP included (deterministic):
        where the root LP is large, HiGHS's heuristics (feasibility jump among them)
        find the cover and this limit stops the solve before the root LP finishes.
    time_limit_s : float, optional
        Wall-clock limit (off by default); when it is hit the result may depend on
        machine speed (``info["time_limited"]``).
    mip_rel_gap : float
        Stop when the relative gap is at most this (0: prove optimality).
    warm_start : (k,) int or sequence of them, optional
        Heuristic selections (viewpoint indices); the best one, after mapping to the
        reduced columns and repairing to a full cover, is the MIP's starting incumbent.
        An unweighted greedy on the reduced instance is always among the candidates.
    reduction : SetCoverReduction, optional
        Reuse an existing reduction of the same matrix.
    bound : int, optional
        A proven lower bound computed before (`compute_lower_bound`).
    compute_bound : bool
        Without ``bound``: compute it here (True), or rely on the forced columns and
        the MIP's own dual bound (False: for a flow that computes the bound beside).
    local_search_steps, local_search_work : int
        Steps of row-weighting local search (`viewplan.selection.localsearch`) from the best
        start before the MIP, and the matrix entries it may visit in all (both
        deterministic; 0 steps: none).
    local_search_stall : int, optional
        End the local search this many steps after its last improvement (deterministic).
    mip_max_nnz : int, optional
        Run the MIP only on a reduced instance with at most this many nonzeros (its
        root LP is what takes the time; HiGHS cannot bound it by a deterministic
        limit); above it the local search's cover is the result (``status`` says so).
    seed : int, optional
        HiGHS ``random_seed`` (default 0).
    on_iteration : callable(step, values), optional
        Called once per phase (``"reduce"``, ``"lp"``, ``"local_search"``, ``"mip"``) with its numbers.
    local_search_progress : (3,), (4,) or (6,) int64, optional
        The local search writes its steps begun, best step and work into it as it runs, and the
        entries it scans to list the columns' neighbours before its first step
        (`viewplan.selection.localsearch.improve_cover`); a fifth and sixth entry count the warm
        start's greedy picks and the rows they cover, before both; it changes nothing computed.

    Returns
    -------
    SelectionResult
        ``selected_index`` ascending, a cover of every measurable face.
        ``info``: ``count``, ``valid`` (covers every measurable face), ``lower_bound``
        (max of the LP bound and the MIP's dual bound), ``lp_value``, ``gap`` =
        (count - lower_bound) / count, ``optimal``, ``status``, ``time_limited``,
        ``nodes``, ``warm_start_count``, reduction sizes, ``seconds``.
        ``trace``: empty (phase times are in ``info``: reduce_seconds, lp_seconds, mip_seconds).
    """
    t0 = time.perf_counter()
    m = as_measurable(measurable)
    _check(m, face_area)
    seed = 0 if seed is None else int(seed)
    red = reduction if reduction is not None else reduce_set_cover(m)
    t_red = time.perf_counter() - t0
    if on_iteration is not None:
        on_iteration(0, {"phase": "reduce", **red.stats})

    # lower bound
    t_lp0 = time.perf_counter()
    lp_bound, lp_value = _start_bound(m, red, bound=bound, compute_bound=compute_bound, time_limit_s=time_limit_s)
    t_lp = time.perf_counter() - t_lp0
    if on_iteration is not None:
        on_iteration(1, {"phase": "lp", "lp_value": lp_value, "lower_bound": lp_bound, "seconds": t_lp})

    # warm start: best of the given selections and a greedy, as full covers of the reduced rows
    progress = local_search_progress
    start = _warm_start(red, warm_start, progress[4:6] if progress is not None and progress.size >= 6 else None)
    warm_count = int(len(start) + red.fixed_index.size)
    # local search from it, unless it already meets the bound
    t_ls0 = time.perf_counter()
    start, ls_found, ls_steps, ls_work = _local_search_phase(red, start, lp_bound, steps=local_search_steps,
                                                             work=local_search_work, stall=local_search_stall, seed=seed,
                                                             progress=local_search_progress)
    t_ls = time.perf_counter() - t_ls0
    if on_iteration is not None:
        on_iteration(2, {"phase": "local_search", "count": int(len(start) + red.fixed_index.size), "seconds": t_ls})

    # MIP from the best cover so far
    t_mip0 = time.perf_counter()
    mip = _mip_phase(red, start, lp_bound, mip_max_nnz=mip_max_nnz, time_limit_s=time_limit_s, t0=t0,
                     node_limit=node_limit, mip_rel_gap=mip_rel_gap, lp_iteration_limit=lp_iteration_limit, seed=seed)
    t_mip = time.perf_counter() - t_mip0

    selected, count, bound, valid, gap = _cover_outcome(m, red, mip.chosen, lp_bound, mip.dual_bound)
    if on_iteration is not None:
        on_iteration(3, {"phase": "mip", "count": count, "lower_bound": bound, "gap": gap, "seconds": t_mip})
    return SelectionResult(
        selected_index=selected,
        trace={},  # phase times are in info: a trace is content, and must not depend on time
        info={
            "count": count,
            "valid": valid,
            "lower_bound": int(bound),
            "lp_value": float(lp_value),
            "gap": float(gap),
            "optimal": bool(count == bound),
            "status": mip.status,
            "time_limited": bool(mip.time_limited),
            "limit": mip.limit,
            "nodes": mip.nodes,
            "warm_start_count": warm_count,
            "local_search_steps": int(ls_steps),
            "local_search_work": int(ls_work),
            "local_search_best_step": int(ls_found),
            "local_search_seconds": float(t_ls),
            "reduction": dict(red.stats),
            "seconds": time.perf_counter() - t0,
            "reduce_seconds": float(t_red),
            "lp_seconds": float(t_lp),
            "mip_seconds": float(t_mip),
        },
    )


def complete_cover(
    measurable: sp.sparray,
    selected_index: np.ndarray,
    *,
    node_limit: int | None = 500,
    lp_iteration_limit: int | None = 20_000,
    seed: int = 0,
) -> np.ndarray:
    """The fewest viewpoints to add so that ``selected_index`` covers every measurable row.

    The rows the selection leaves uncovered form a small cover instance of their
    own, solved by `select_exact` (deterministic limits: with them the
    result is minimal where HiGHS proves it, and a greedy-repaired cover
    otherwise).

    Parameters
    ----------
    measurable : (r, p) sparse bool
    selected_index : (k,) int

    Returns
    -------
    (a,) int64, viewpoints to add, ascending (empty when the selection already covers)
    """
    m = as_measurable(measurable)
    sel = np.asarray(selected_index, dtype=np.int64)
    covered = np.zeros(m.shape[0], dtype=bool)
    for j in sel:
        covered[m.indices[m.indptr[j] : m.indptr[j + 1]]] = True
    measurable_rows = np.diff(sp.csr_array(m).indptr) > 0
    open_rows = np.flatnonzero(measurable_rows & ~covered)
    if open_rows.size == 0:
        return np.zeros(0, dtype=np.int64)
    residual = sp.csc_array(sp.csr_array(m)[open_rows])
    res = select_exact(
        residual, np.ones(open_rows.size), node_limit=node_limit, lp_iteration_limit=lp_iteration_limit, seed=seed
    )
    return np.sort(res.selected_index).astype(np.int64)
