"""Row-weighting local search and the Lagrangian bound: covers stay covers, bounds stay below."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from viewplan.selection.lagrangian import solve_lagrangian
from viewplan.selection.localsearch import improve_cover
from viewplan.selection.exact import _greedy_cover, _repair, compute_lower_bound, select_exact


def _random_cover(seed: int, rows: int = 400, cols: int = 120, density: float = 0.05) -> sp.csc_array:
    rng = np.random.default_rng(seed)
    dense = rng.random((rows, cols)) < density
    dense[np.arange(rows), rng.integers(0, cols, rows)] = True
    return sp.csc_array(dense)


def _covers(a: sp.csc_array, cols: np.ndarray) -> bool:
    return bool(np.all(np.asarray(a[:, cols].sum(axis=1)).ravel() > 0))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_local_search_never_worsens_and_keeps_a_cover(seed):
    a = _random_cover(seed)
    start = _repair(a, _greedy_cover(a))
    res = improve_cover(a, start, steps=5000, seed=seed)
    assert _covers(a, res.cover) and res.cover.size <= start.size
    again = improve_cover(a, start, steps=5000, seed=seed)
    assert np.array_equal(res.cover, again.cover)  # deterministic


def test_local_search_reaches_the_proven_optimum_of_a_small_instance():
    a = _random_cover(7, rows=150, cols=40, density=0.08)
    exact = select_exact(a, np.ones(a.shape[0]), local_search_steps=0)  # the MIP alone
    assert exact.info["optimal"]
    res = improve_cover(a, _repair(a, _greedy_cover(a)), steps=20_000, seed=0)
    assert res.cover.size == exact.selected_index.size


def test_local_search_refuses_a_non_cover():
    a = _random_cover(0)
    with pytest.raises(ValueError, match="uncovered"):
        improve_cover(a, np.array([0]), steps=10)


def test_lagrangian_bound_is_below_the_lp_and_any_cover():
    a = _random_cover(3)
    lag = solve_lagrangian(a, iterations=500)
    lp = compute_lower_bound(a, method="lp")
    cover = improve_cover(a, _repair(a, _greedy_cover(a)), steps=2000).cover
    assert lag.lower_bound <= lp["lower_bound"] <= cover.size
    assert lag.bound_value <= lp["lp_value"] + 1e-6
    assert _covers(a, lag.cover)


def test_exact_stage_above_the_mip_size_limit_reports_local_search():
    a = _random_cover(4)
    res = select_exact(a, np.ones(a.shape[0]), mip_max_nnz=10, local_search_steps=2000)
    assert "local search" in res.info["status"] and res.info["limit"] == "mip_max_nnz"
    assert res.info["valid"] and res.info["lower_bound"] <= res.info["count"]


def test_the_progress_counter_changes_nothing_and_ends_at_the_searchs_figures():
    a = _random_cover(3)
    start = _repair(a, _greedy_cover(a))
    plain = improve_cover(a, start, steps=4000, seed=3, stall=500)
    counter = np.zeros(3, dtype=np.int64)
    counted = improve_cover(a, start, steps=4000, seed=3, stall=500, progress=counter)
    assert np.array_equal(plain.cover, counted.cover)
    assert (plain.steps, plain.best_step, plain.work) == (counted.steps, counted.best_step, counted.work)
    assert counter[0] == counted.steps and counter[2] == counted.work
    assert counter[1] == counted.best_step or counted.best_step == 0  # 0: the start was kept
    ex_plain = select_exact(a, np.ones(a.shape[0]), mip_max_nnz=10, local_search_steps=2000, seed=1)
    ex_counted = select_exact(a, np.ones(a.shape[0]), mip_max_nnz=10, local_search_steps=2000, seed=1,
                              local_search_progress=np.zeros(3, dtype=np.int64))
    assert np.array_equal(ex_plain.selected_index, ex_counted.selected_index)


def test_local_search_calls_its_kernels_with_the_types_the_warm_up_lists():
    """Each kernel compiles one signature, the listed one (a literal argument to a callee, or
    another array type, would compile it again in the plan)."""
    from viewplan.selection import localsearch
    from viewplan.warmup import DEFAULT_PLAN_KERNELS, kernel_signature

    listed = {name: kernel_signature(types) for module, name, types in DEFAULT_PLAN_KERNELS
              if module == "viewplan.selection.localsearch"}
    assert set(listed) == {"_neighbour_lists", "_rwls"}
    a = _random_cover(3)
    improve_cover(a, _repair(a, _greedy_cover(a)), steps=200, seed=0)
    for name, signature in listed.items():
        assert getattr(localsearch, name).signatures == [signature], name
    # the callees compiled with their caller (none where it came from numba's cache)
    for callee in (localsearch._add, localsearch._remove, localsearch._scan_neighbours, localsearch._touch_neighbours):
        assert len(callee.signatures) <= 1, (callee.py_func.__name__, callee.signatures)


def test_the_search_counts_its_neighbour_lists_and_its_steps_without_changing_its_cover():
    from viewplan.selection.localsearch import estimate_step_entries, neighbour_list_entries

    a = _random_cover(3)
    start = _repair(a, _greedy_cover(a))
    progress = np.zeros(4, dtype=np.int64)
    told = improve_cover(a, start, steps=3000, seed=0, progress=progress)
    quiet = improve_cover(a, start, steps=3000, seed=0)
    assert np.array_equal(told.cover, quiet.cover) and told.work == quiet.work
    assert progress[3] == neighbour_list_entries(a) > 0  # every entry the lists scan, known beforehand
    assert progress[0] == told.steps and progress[2] == told.work
    # the estimate of a step's entries, made before the search, is of the order the search counts
    per_step = told.work / told.steps
    assert 0.2 < estimate_step_entries(a) / per_step < 5.0


def test_the_exact_covers_progress_counter_counts_the_greedy_picks_and_changes_nothing():
    a = _random_cover(5)
    area = np.ones(a.shape[0])
    plain = select_exact(a, area, local_search_steps=3000, mip_max_nnz=0)
    counter = np.zeros(6, dtype=np.int64)
    counted = select_exact(a, area, local_search_steps=3000, mip_max_nnz=0, local_search_progress=counter)
    assert np.array_equal(plain.selected_index, counted.selected_index)
    from viewplan.selection.exact import reduce_set_cover

    picks = len(_greedy_cover(reduce_set_cover(a).matrix))
    assert counter[4] == picks > 0  # the warm start's greedy picks (on the reduced rows), counted as it made them
    assert counter[5] == reduce_set_cover(a).matrix.shape[0]  # and the rows they cover: all
    assert counter[0] == counted.info["local_search_steps"] > 0


def _plain_search(a: sp.csc_array, start: np.ndarray, steps: int, seed: int) -> tuple[list[int], int, int, int]:
    """The search as its paper states it, in plain Python: every removal's cheapest column found by
    scanning all columns, every row's remaining coverer by scanning its row (the reference the
    compiled search's bookkeeping must reproduce step for step)."""
    csr = sp.csr_array(a)
    csr.sort_indices()
    r, c = a.shape
    cols = [list(a.indices[a.indptr[j]:a.indptr[j + 1]]) for j in range(c)]
    rows = [list(csr.indices[csr.indptr[i]:csr.indptr[i + 1]]) for i in range(r)]
    nbs = [sorted({k for i in cols[j] for k in rows[i]} - {j}) for j in range(c)]
    cover, w, in_s = [0] * r, [1] * r, [False] * c
    score = [len(cols[j]) for j in range(c)]
    uncovered, pos = list(range(r)), list(range(r))
    mask = (1 << 64) - 1

    def add(j):
        in_s[j], loss, work = True, 0, len(cols[j])
        for i in cols[j]:
            cover[i] += 1
            if cover[i] == 1:
                work += len(rows[i])
                for k in rows[i]:
                    if k != j:
                        score[k] -= w[i]
                p, last = pos[i], uncovered[-1]
                uncovered[p], pos[last] = last, p
                uncovered.pop()
                pos[i] = -1
                loss += w[i]
            elif cover[i] == 2:
                work += len(rows[i])
                score[next(k for k in rows[i] if k != j and in_s[k])] += w[i]
        score[j] = -loss
        return work

    def remove(j):
        in_s[j], gain, work = False, 0, len(cols[j])
        for i in cols[j]:
            cover[i] -= 1
            if cover[i] == 0:
                work += len(rows[i])
                for k in rows[i]:
                    if k != j:
                        score[k] += w[i]
                pos[i] = len(uncovered)
                uncovered.append(i)
                gain += w[i]
            elif cover[i] == 1:
                work += len(rows[i])
                score[next(k for k in rows[i] if in_s[k])] -= w[i]
        score[j] = gain
        return work

    def cheapest(tabu):
        best = -1
        for j in range(c):
            if in_s[j] and j != tabu and (best < 0 or (score[j], -stamp[j]) > (score[best], -stamp[best])):
                best = j
        return best

    for j in start:
        add(int(j))
    stamp, can_add, work = [0] * c, [True] * c, 0
    state = (seed * 2654435761 + 0x9E3779B97F4A7C15) & mask or 1
    best, best_found, size, tabu, done = [j for j in range(c) if in_s[j]], 0, len(start), -1, 0

    def drop(pick, step):
        nonlocal work, size
        work += remove(pick) + c + len(nbs[pick])
        for k in nbs[pick]:
            can_add[k] = True
        can_add[pick], stamp[pick] = False, step
        size -= 1

    for step in range(1, steps + 1):
        if step - best_found > steps:
            break
        done = step
        while not uncovered:
            if size < len(best) or best_found == 0:
                best, best_found = [j for j in range(c) if in_s[j]], step
            drop(cheapest(-1), step)
        pick = cheapest(tabu)
        if pick >= 0:
            drop(pick, step)
        for shift, left in ((13, True), (7, False), (17, True)):
            state ^= (state << shift) & mask if left else state >> shift
        i = uncovered[state % len(uncovered)]
        allowed = [k for k in rows[i] if can_add[k]] or rows[i]
        pick = allowed[0]
        for k in allowed[1:]:
            if (score[k], -stamp[k]) > (score[pick], -stamp[pick]):
                pick = k
        work += add(pick) + len(rows[i]) + len(nbs[pick])
        for k in nbs[pick]:
            can_add[k] = True
        stamp[pick], tabu, size = step, pick, size + 1
        for e in uncovered:
            w[e] += 1
            work += len(rows[e])
            for k in rows[e]:
                score[k] += 1
    if not uncovered and size < len(best):
        best, best_found = [j for j in range(c) if in_s[j]], done
    return best, best_found, done, work


@pytest.mark.parametrize("seed", [0, 5])
def test_the_compiled_search_takes_the_plain_searchs_every_step(seed):
    a = _random_cover(seed, rows=120, cols=40, density=0.08)
    start = np.union1d(_repair(a, _greedy_cover(a)), np.arange(0, 40, 4))  # a cover with columns to spare
    best, found, done, work = _plain_search(a, start, 400, seed)
    res = improve_cover(a, start, steps=400, seed=seed)
    assert len(best) < start.size  # the instance lets the search improve, so the comparison means something
    assert (res.cover.tolist(), res.best_step, res.steps, res.work) == (sorted(best), found, done, work)
