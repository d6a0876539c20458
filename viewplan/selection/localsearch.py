"""Row-weighting local search for the unicost set cover (RWLS), in a fixed number of steps.

Gao, Weise and Li (2015), "An efficient local search heuristic with row
weighting for the unicost set covering problem" (European Journal of
Operational Research 246(3)).  From a cover, the search repeatedly drops the
column whose removal loses the least row weight (saving the cover each time it
is complete), then repairs: a random uncovered row gets the column of largest
weighted gain among those allowed by configuration checking (a column dropped
may come back only after one of its neighbours changed), and every still
uncovered row gains weight, so rows that are hard to cover pull the search
towards them.  Ties go to the column unchanged for longest.

Deterministic: the only randomness is a xorshift generator seeded from
``seed``; the budget is a number of steps, never a time.

Glossary: r rows, c columns, k columns in the cover.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp

__all__ = ["LocalSearchResult", "estimate_step_entries", "improve_cover", "neighbour_list_entries", "projected_steps"]


@numba.njit(cache=True)
def _xorshift(state):
    x = state[0]
    x ^= (x << np.uint64(13)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    x ^= x >> np.uint64(7)
    x ^= (x << np.uint64(17)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    state[0] = x
    return x


@numba.njit(cache=True, nogil=True)
def _add(j, col_ptr, col_idx, row_ptr, row_idx, cover, held, in_s, score, w, uncovered_pos, uncovered, n_unc):
    """Column ``j`` into the cover: (n_unc, work).  ``held`` (r,) is the sum of the indices of the cover's
    columns on each row (a row held once names its one column); the work counts every entry of a row whose
    state changes (the rows' scan the search's work limit is defined by), whether or not it is read."""
    in_s[j] = True
    loss = 0
    work = col_ptr[j + 1] - col_ptr[j]
    for t in range(col_ptr[j], col_ptr[j + 1]):
        i = col_idx[t]
        cover[i] += 1
        held[i] += j
        if cover[i] == 1:
            # row newly covered: it no longer adds gain to anyone
            work += row_ptr[i + 1] - row_ptr[i]
            for q in range(row_ptr[i], row_ptr[i + 1]):
                k = row_idx[q]
                if k != j:
                    score[k] -= w[i]
            p = uncovered_pos[i]
            last = uncovered[n_unc - 1]
            uncovered[p] = last
            uncovered_pos[last] = p
            uncovered_pos[i] = -1
            n_unc -= 1
            loss += w[i]
        elif cover[i] == 2:
            # its former single coverer no longer loses it when removed
            work += row_ptr[i + 1] - row_ptr[i]
            score[held[i] - j] += w[i]
    score[j] = -loss
    return n_unc, work


@numba.njit(cache=True, nogil=True)
def _remove(j, col_ptr, col_idx, row_ptr, row_idx, cover, held, in_s, score, w, uncovered_pos, uncovered, n_unc):
    """Column ``j`` out of the cover: (n_unc, work), as `_add`."""
    in_s[j] = False
    gain = 0
    work = col_ptr[j + 1] - col_ptr[j]
    for t in range(col_ptr[j], col_ptr[j + 1]):
        i = col_idx[t]
        cover[i] -= 1
        held[i] -= j
        if cover[i] == 0:
            work += row_ptr[i + 1] - row_ptr[i]
            for q in range(row_ptr[i], row_ptr[i + 1]):
                k = row_idx[q]
                if k != j:
                    score[k] += w[i]
            uncovered[n_unc] = i
            uncovered_pos[i] = n_unc
            n_unc += 1
            gain += w[i]
        elif cover[i] == 1:
            # its one remaining coverer now loses it when removed
            work += row_ptr[i + 1] - row_ptr[i]
            score[held[i]] -= w[i]
    score[j] = gain
    return n_unc, work


@numba.njit(cache=True, nogil=True)
def _scan_neighbours(j, col_ptr, col_idx, row_ptr, row_idx, seen, idx, at, write):
    """The columns other than j that share a row with j, each once: their count; with ``write``
    they are also stored in ``idx`` from position ``at``.  ``seen`` (c,) must not hold j yet."""
    n = 0
    for t in range(col_ptr[j], col_ptr[j + 1]):
        i = col_idx[t]
        for q in range(row_ptr[i], row_ptr[i + 1]):
            k = row_idx[q]
            if k != j and seen[k] != j:
                seen[k] = j
                if write:
                    idx[at + n] = k
                n += 1
    return n


@numba.njit(cache=True, nogil=True)
def _neighbour_lists(col_ptr, col_idx, row_ptr, row_idx, scanned):
    """For every column, the other columns that share a row with it (each once): CSR (ptr, idx).

    ``scanned`` (1,) int64 gets the row entries scanned so far (`neighbour_list_entries` in
    all), after each column of each of the two passes (read by a progress line, never here)."""
    c = col_ptr.shape[0] - 1
    seen = np.full(c, -1, dtype=np.int64)
    ptr = np.zeros(c + 1, dtype=np.int64)
    idx = np.empty(0, dtype=np.int32)
    # typed arguments, not literals: each literal would compile `_scan_neighbours` once more
    at0, count_only, fill = np.int64(0), np.bool_(False), np.bool_(True)
    done = 0
    for j in range(c):  # count, then fill
        ptr[j + 1] = ptr[j] + _scan_neighbours(j, col_ptr, col_idx, row_ptr, row_idx, seen, idx, at0, count_only)
        for t in range(col_ptr[j], col_ptr[j + 1]):
            done += row_ptr[col_idx[t] + 1] - row_ptr[col_idx[t]]
        scanned[0] = done
    idx = np.empty(ptr[c], dtype=np.int32)
    seen[:] = -1
    for j in range(c):
        _scan_neighbours(j, col_ptr, col_idx, row_ptr, row_idx, seen, idx, ptr[j], fill)
        for t in range(col_ptr[j], col_ptr[j + 1]):
            done += row_ptr[col_idx[t] + 1] - row_ptr[col_idx[t]]
        scanned[0] = done
    return ptr, idx


def neighbour_list_entries(matrix: sp.sparray) -> int:
    """Row entries `improve_cover` scans to list the columns' neighbours: twice the sum over
    rows of their length squared (each column walks its rows' entries, in two passes).

    Parameters
    ----------
    matrix : (r, c) sparse bool

    Returns
    -------
    int
    """
    a = sp.csc_array(matrix)
    length = np.bincount(a.indices, minlength=a.shape[0]).astype(np.int64)  # (r,) columns per row
    return int(2 * np.dot(length, length))


def estimate_step_entries(matrix: sp.sparray) -> float:
    """Matrix entries a search step of `improve_cover` visits, estimated before it runs: the
    entries of a mean column's rows (a step removes one column and adds one; each updates the
    gains of its rows' columns).  The search's own count replaces it once it has stepped.

    Parameters
    ----------
    matrix : (r, c) sparse bool

    Returns
    -------
    float
        Entries per step (0 for a matrix without columns).
    """
    c = matrix.shape[1]
    return neighbour_list_entries(matrix) / (2.0 * c) if c else 0.0


@numba.njit(cache=True, nogil=True)
def _touch_neighbours(j, nb_ptr, nb_idx, can_add):
    for t in range(nb_ptr[j], nb_ptr[j + 1]):
        can_add[nb_idx[t]] = True
    return nb_ptr[j + 1] - nb_ptr[j]


@numba.njit(cache=True, nogil=True)
def _start_state(col_ptr, col_idx, row_ptr, row_idx, start):
    """Search state with the columns of ``start`` in the cover: (cover (r,), held (r,), in_s (c,),
    score (c,), w (r,), uncovered_pos (r,), uncovered (r,), n_unc); adding the start counts no work."""
    r = row_ptr.shape[0] - 1
    c = col_ptr.shape[0] - 1
    cover = np.zeros(r, dtype=np.int64)
    held = np.zeros(r, dtype=np.int64)
    in_s = np.zeros(c, dtype=np.bool_)
    score = np.zeros(c, dtype=np.int64)
    w = np.ones(r, dtype=np.int64)
    uncovered = np.arange(r)
    uncovered_pos = np.arange(r)
    n_unc = r
    # every column starts with the gain of all its rows
    for j in range(c):
        score[j] = col_ptr[j + 1] - col_ptr[j]
    for a in range(start.shape[0]):
        n_unc, dw = _add(start[a], col_ptr, col_idx, row_ptr, row_idx, cover, held, in_s, score, w, uncovered_pos, uncovered, n_unc)
    return cover, held, in_s, score, w, uncovered_pos, uncovered, n_unc


@numba.njit(cache=True, nogil=True)
def _seed_state(seed):
    """The xorshift state (1,) uint64 of ``seed`` (never zero)."""
    state = np.empty(1, dtype=np.uint64)
    state[0] = np.uint64(seed) * np.uint64(2654435761) + np.uint64(0x9E3779B97F4A7C15)
    if state[0] == 0:
        state[0] = np.uint64(1)
    return state


@numba.njit(cache=True, nogil=True, inline="always")
def _cheapest(members, n_members, score, stamp, tabu):
    """The cover's column (other than ``tabu``) whose removal loses the least weight, ties to the
    one unchanged for longest, then the lowest index; -1 if there is none.  ``members[:n_members]``
    are the cover's columns, in any order (the order is total: any order picks the same)."""
    pick = np.int64(-1)  # not the literal -1: the callees it reaches would compile for it too
    for a in range(n_members):
        j = members[a]
        if j != tabu and (pick < 0 or score[j] > score[pick] or (score[j] == score[pick] and (
                stamp[j] < stamp[pick] or (stamp[j] == stamp[pick] and j < pick)))):
            pick = j
    return pick


@numba.njit(cache=True, nogil=True, inline="always")
def _leave(j, members, member_pos, n_members):
    """``j`` out of the cover's column list (the last one takes its place): the list's new length."""
    p = member_pos[j]
    last = members[n_members - 1]
    members[p] = last
    member_pos[last] = p
    return n_members - 1


@numba.njit(cache=True, nogil=True, inline="always")
def _repair_column(i, row_ptr, row_idx, can_add, score, stamp):
    """Row ``i``'s column of largest gain among those allowed to come back (ties: unchanged for
    longest); if none is allowed, the best of all its columns."""
    add = np.int64(-1)  # not the literal -1 (see `_cheapest`)
    for q in range(row_ptr[i], row_ptr[i + 1]):
        k = row_idx[q]
        if not can_add[k]:
            continue
        if add < 0 or score[k] > score[add] or (score[k] == score[add] and stamp[k] < stamp[add]):
            add = k
    if add < 0:  # every column of the row was just dropped: take the best regardless
        for q in range(row_ptr[i], row_ptr[i + 1]):
            k = row_idx[q]
            if add < 0 or score[k] > score[add] or (score[k] == score[add] and stamp[k] < stamp[add]):
                add = k
    return add


@numba.njit(cache=True, nogil=True, inline="always")
def _weigh_uncovered(uncovered, n_unc, w, row_ptr, row_idx, score):
    """Add one to the weight of every uncovered row (and to its columns' gains); returns the work."""
    work = 0
    for a in range(n_unc):
        e = uncovered[a]
        w[e] += 1
        work += row_ptr[e + 1] - row_ptr[e]
        for q in range(row_ptr[e], row_ptr[e + 1]):
            score[row_idx[q]] += 1
    return work


@numba.njit(cache=True, nogil=True)
def _rwls(col_ptr, col_idx, row_ptr, row_idx, nb_ptr, nb_idx, start, steps, work_limit, stall, seed, progress):
    """The search (see `improve_cover`); ``progress`` (3,) int64 gets, at every step, the steps begun,
    the step of the best cover so far and the work spent (read by a progress line, never here)."""
    c = col_ptr.shape[0] - 1
    cover, held, in_s, score, w, uncovered_pos, uncovered, n_unc = _start_state(col_ptr, col_idx, row_ptr, row_idx, start)
    stamp = np.zeros(c, dtype=np.int64)
    can_add = np.ones(c, dtype=np.bool_)
    members = np.zeros(c, dtype=np.int64)  # the cover's columns first (`_cheapest` walks them, not all c)
    member_pos = np.zeros(c, dtype=np.int64)
    n_members = 0
    for j in range(c):
        if in_s[j]:
            members[n_members] = j
            member_pos[j] = n_members
            n_members += 1
    work = 0
    state = _seed_state(seed)
    best = np.flatnonzero(in_s)
    best_found = 0
    size = best.shape[0]
    tabu = -1
    done = 0
    for step in range(1, steps + 1):
        if work >= work_limit or step - best_found > stall:
            break
        done = step
        progress[0], progress[1], progress[2] = step, best_found, work
        # a full cover: keep it and try one column fewer
        while n_unc == 0:
            if size < best.shape[0] or best_found == 0:
                best = np.flatnonzero(in_s)
                best_found = step
            pick = _cheapest(members, n_members, score, stamp, -1)
            if pick < 0:
                break
            n_members = _leave(pick, members, member_pos, n_members)
            n_unc, dw = _remove(pick, col_ptr, col_idx, row_ptr, row_idx, cover, held, in_s, score, w, uncovered_pos, uncovered, n_unc)
            work += dw + c + _touch_neighbours(pick, nb_ptr, nb_idx, can_add)
            can_add[pick] = False
            stamp[pick] = step
            size -= 1
        if n_unc == 0:
            break
        # drop the cheapest column (not the one just added)
        pick = _cheapest(members, n_members, score, stamp, tabu)
        if pick >= 0:
            n_members = _leave(pick, members, member_pos, n_members)
            n_unc, dw = _remove(pick, col_ptr, col_idx, row_ptr, row_idx, cover, held, in_s, score, w, uncovered_pos, uncovered, n_unc)
            work += dw + c + _touch_neighbours(pick, nb_ptr, nb_idx, can_add)
            can_add[pick] = False
            stamp[pick] = step
            size -= 1
        # repair one random uncovered row with its best allowed column
        i = uncovered[int(_xorshift(state) % np.uint64(n_unc))]
        add = _repair_column(i, row_ptr, row_idx, can_add, score, stamp)
        n_unc, dw = _add(add, col_ptr, col_idx, row_ptr, row_idx, cover, held, in_s, score, w, uncovered_pos, uncovered, n_unc)
        work += dw + (row_ptr[i + 1] - row_ptr[i]) + _touch_neighbours(add, nb_ptr, nb_idx, can_add)
        members[n_members] = add
        member_pos[add] = n_members
        n_members += 1
        stamp[add] = step
        tabu = add
        size += 1
        # rows still uncovered weigh more
        work += _weigh_uncovered(uncovered, n_unc, w, row_ptr, row_idx, score)
    if n_unc == 0 and size < best.shape[0]:
        best = np.flatnonzero(in_s)
        best_found = done
    progress[0], progress[1], progress[2] = done, best_found, work
    return best, best_found, done, work


@dataclass
class LocalSearchResult:
    """Outcome of `improve_cover`.

    Attributes
    ----------
    cover : (k,) int64, column positions, ascending
    start_count : int, columns of the starting cover
    steps : int, steps done (the step limit, or fewer where the work limit came first)
    best_step : int, the step at which the returned cover was found (0: the start)
    work : int, work units spent (entries of the matrix visited)
    """

    cover: np.ndarray
    start_count: int
    steps: int
    best_step: int
    work: int = 0


def improve_cover(
    matrix: sp.sparray, start: np.ndarray, *, steps: int = 100_000, work: int = 6_000_000_000, seed: int = 0,
    stall: int | None = None, progress: np.ndarray | None = None,
) -> LocalSearchResult:
    """Smallest cover RWLS finds from ``start`` (never larger than ``start``).

    It stops after ``steps`` steps, ``stall`` steps after its last improvement, or once it has visited ``work`` entries of the
    matrix and of the columns' neighbour lists, whichever comes first: both are
    counts, so the result does not depend on the machine.  Configuration checking
    (which columns may come back) walks a column's neighbours, the columns that
    share a row with it, listed once each beforehand, not its rows' entries: on a
    finer mesh a column has more rows but not more neighbours.  On the bunny
    100,000 steps are about 2.1e9 entries; on a part whose viewpoints each see
    thousands of elements the work limit ends the search first.

    Parameters
    ----------
    matrix : (r, c) sparse bool; every row has a column
    start : (k,) int, column positions of a full cover
    steps : int, >= 0
    work : int, >= 0
    stall : int, optional
        Stop once this many steps have passed without a smaller cover (default: never before ``steps``).
    seed : int
    progress : (3,) or (4,) int64, optional
        Written while the search runs: steps begun, the step of the best cover so far, work spent
        (for a progress line that reads it from another thread: `projected_steps`), and in a fourth
        slot the row entries scanned while the columns' neighbours are listed, before the first
        step (`neighbour_list_entries` in all); the search never reads it, so the result is the
        same with or without.

    Returns
    -------
    LocalSearchResult

    Raises
    ------
    ValueError
        ``start`` does not cover every row, or a row has no column.
    """
    a = sp.csc_array(matrix)
    a.sort_indices()
    r, c = a.shape
    start = np.unique(np.asarray(start, dtype=np.int64))
    if start.size and (start.min() < 0 or start.max() >= c):
        raise ValueError(f"start columns must be in [0, {c})")
    csr = sp.csr_array(a)
    csr.sort_indices()
    if np.any(np.diff(csr.indptr) == 0):
        raise ValueError("every row must have at least one column")
    covered = np.zeros(r, dtype=bool)
    for j in start:
        covered[a.indices[a.indptr[j] : a.indptr[j + 1]]] = True
    if not covered.all():
        raise ValueError(f"start leaves {int((~covered).sum())} rows uncovered")
    if r == 0 or steps <= 0:
        return LocalSearchResult(start, int(start.size), int(steps), 0)
    # the entries' indices in 32 bits (half the memory the steps stream through; indices < 2^31 in any
    # instance that fits in memory), the pointers in 64
    col_ptr, col_idx = a.indptr.astype(np.int64), a.indices.astype(np.int32)
    row_ptr, row_idx = csr.indptr.astype(np.int64), csr.indices.astype(np.int32)
    progress = np.zeros(4, dtype=np.int64) if progress is None else progress
    scanned = progress[3:4] if progress.size >= 4 else np.zeros(1, dtype=np.int64)
    nb_ptr, nb_idx = _neighbour_lists(col_ptr, col_idx, row_ptr, row_idx, scanned)
    stall = int(steps) if stall is None else int(stall)
    best, found, done, spent = _rwls(col_ptr, col_idx, row_ptr, row_idx, nb_ptr, nb_idx, start, int(steps),
                                     np.int64(work), stall, int(seed), progress)
    best = np.sort(best).astype(np.int64)
    if best.size >= start.size:
        return LocalSearchResult(start, int(start.size), int(done), 0, int(spent))
    return LocalSearchResult(best, int(start.size), int(done), int(found), int(spent))



def projected_steps(done: int, best_step: int, work_spent: int, *, steps: int, stall: int | None, work: int) -> int:
    """Where a running `improve_cover` will likely end, in steps: between its earliest end and its budget.

    The search ends ``stall`` steps after its last improvement, at ``steps``, or once ``work`` is
    spent.  Its earliest end is ``best_step + stall`` (no further improvement); its latest the
    step budget, or the step the work budget runs out at the work rate so far.  The projection
    is their geometric mean, within a factor ``sqrt(latest / earliest)`` of the true end: at
    most 2 while the budget is at most four stalls (the defaults: 200,000 and 50,000).

    Parameters
    ----------
    done : steps begun so far
    best_step : the step of the best cover so far (0: the start)
    work_spent : work units spent so far
    steps, stall, work : the search's limits (``stall`` None: none)

    Returns
    -------
    int
        Projected steps in all, in [done, steps].
    """
    latest = float(steps)
    if done > 0 and work_spent > 0:
        latest = min(latest, done * float(work) / work_spent)
    earliest = min(float(best_step + stall), latest) if stall is not None else latest
    earliest = max(earliest, float(done), 1.0)
    latest = max(latest, earliest)
    return int(min(steps, max(done, round(math.sqrt(earliest * latest)))))
