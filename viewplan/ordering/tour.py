"""Order viewpoints into a short tour: ant colony optimisation plus local-search polish.

The ant colony is the study's (3.2.3.2; Ant System: 40 ants, 200 iterations, alpha 1,
beta 10, rho 0.5, q 10), compiled with numba and fed random numbers drawn from
``np.random.default_rng(seed)``, so one seed gives one tour.  With ``polish`` (default)
each iteration's best ant is improved by 2-opt and Or-opt before it lays pheromone, and
the final tour goes through iterated local search (2-opt + Or-opt with don't-look bits,
a fixed number of local double-bridge kicks): without local search ant colonies end
13-27 % above the optimum on such sizes.

Open paths and fixed starts reuse the closed-tour local search on an augmented matrix
with one dummy stop: at distance 0 from every stop (open path, free ends), or 0 from the
start and a large constant from every other stop (open path from a fixed start).

Every tour method has the signature ``order_tour_xxx(distance, *, ..., closed,
start_index, seed, on_iteration) -> TourResult``.

Glossary: n tour stops, m ants.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numba as nb
import numpy as np

__all__ = ["TourResult", "order_tour_aco", "polish_tour", "tour_length"]

#: candidate-list size of the ants' transition rule
CANDIDATES = 32
#: neighbour-list size of the local search
NEIGHBOURS = 12
#: longest segment Or-opt moves
OR_OPT_MAX = 3
#: iterated-local-search kicks per stop of the final polish (deterministic budget)
KICKS_PER_STOP = 10
#: improvements smaller than this (relative to the mean edge) are ignored
GAIN_EPS = 1e-10


@dataclass
class TourResult:
    """The outcome of a tour method.

    Attributes
    ----------
    order : (n,) int64
        Stops in visiting order (a permutation of 0..n-1; ``order[0]`` is the start
        when one was fixed).
    length : float
        Tour length in the matrix's unit (mm), closing leg included when closed.
    trace : dict of str -> (t,) ndarray
        ``best_length`` and ``iteration_best`` per ACO iteration.
    info : dict
        Scalars: ``aco_length`` (before the final polish), ``closed``, ``seconds``, ...
    """

    order: np.ndarray
    length: float
    trace: dict[str, np.ndarray] = field(default_factory=dict)
    info: dict = field(default_factory=dict)


def _check_distance(distance: np.ndarray) -> np.ndarray:
    d = np.asarray(distance, dtype=np.float64)
    if d.ndim != 2 or d.shape[0] != d.shape[1]:
        raise ValueError(f"distance must be a square (n,n) matrix, got {d.shape}")
    if not np.all(np.isfinite(d)):
        raise ValueError("distance must be finite (an unreachable stop has an inf row)")
    if np.any(d < 0):
        raise ValueError("distance must be non-negative")
    return np.ascontiguousarray(d)


def tour_length(distance: np.ndarray, order: np.ndarray, *, closed: bool = True) -> float:
    """Length of visiting ``order`` (closing leg included when ``closed``).

    Parameters
    ----------
    distance : (n, n) float
    order : (k,) int

    Returns
    -------
    float
    """
    d = np.asarray(distance, dtype=np.float64)
    order = np.asarray(order, dtype=np.int64)
    if len(order) < 2:
        return 0.0
    total = float(d[order[:-1], order[1:]].sum())
    if closed:
        total += float(d[order[-1], order[0]])
    return total


# ----------------------------------------------------------------------------- ant colony


@nb.njit(nogil=True, cache=True)
def _construct(weights, dist, cand, start, rand):
    """One path per ant: next stop drawn with probability proportional to ``weights``.

    The draw is over the unvisited stops of the current stop's candidate list (its
    nearest stops, as in Dorigo and Stuetzle's ACO with candidate lists); only when all
    of those are visited is it over every unvisited stop.  The random numbers are drawn
    beforehand, one per ant and step.
    """
    m = start.shape[0]
    n = weights.shape[0]
    k_c = cand.shape[1]
    tours = np.empty((m, n), dtype=np.int64)
    for a in range(m):
        visited = np.zeros(n, dtype=np.bool_)
        cur = start[a]
        tours[a, 0] = cur
        visited[cur] = True
        for step in range(1, n):
            nxt = -1
            total = 0.0
            for kk in range(k_c):
                j = cand[cur, kk]
                if not visited[j]:
                    total += weights[cur, j]
            if total > 0.0 and np.isfinite(total):
                r = rand[a, step] * total
                acc = 0.0
                for kk in range(k_c):
                    j = cand[cur, kk]
                    if not visited[j]:
                        acc += weights[cur, j]
                        nxt = j
                        if acc >= r:
                            break
            else:
                for j in range(n):
                    if not visited[j]:
                        total += weights[cur, j]
                if total > 0.0 and np.isfinite(total):
                    r = rand[a, step] * total
                    acc = 0.0
                    for j in range(n):
                        if not visited[j]:
                            acc += weights[cur, j]
                            nxt = j
                            if acc >= r:
                                break
                else:  # every weight underflowed: nearest unvisited
                    best = np.inf
                    for j in range(n):
                        if not visited[j] and dist[cur, j] < best:
                            best = dist[cur, j]
                            nxt = j
            tours[a, step] = nxt
            visited[nxt] = True
            cur = nxt
    return tours


@nb.njit(nogil=True, cache=True)
def _lengths(dist, tours, closed):
    m, n = tours.shape
    out = np.zeros(m)
    for a in range(m):
        s = 0.0
        for i in range(n - 1):
            s += dist[tours[a, i], tours[a, i + 1]]
        if closed:
            s += dist[tours[a, n - 1], tours[a, 0]]
        out[a] = s
    return out


@nb.njit(nogil=True, cache=True)
def _deposit(tau, tours, lengths, q, closed):
    m, n = tours.shape
    for a in range(m):
        amount = q / max(lengths[a], 1e-300)
        last = n if closed else n - 1
        for i in range(last):
            u = tours[a, i]
            v = tours[a, (i + 1) % n]
            tau[u, v] += amount
            tau[v, u] += amount


# ----------------------------------------------------------------------------- local search (closed tours)


@nb.njit(nogil=True, cache=True)
def _reverse(tour, pos, i, j):
    """Reverse the cyclic segment tour[i..j] (or, equivalently, its complement)."""
    n = tour.shape[0]
    inner = (j - i) % n + 1
    if 2 * inner > n:  # reverse the shorter complement instead
        i, j = (j + 1) % n, (i - 1) % n
        inner = n - inner
    for _ in range(inner // 2):
        a = tour[i]
        b = tour[j]
        tour[i] = b
        pos[b] = i
        tour[j] = a
        pos[a] = j
        i = (i + 1) % n
        j = (j - 1) % n


@nb.njit(nogil=True, cache=True)
def _move_segment(tour, pos, i, seg_len, c, reverse):
    """Move the segment of ``seg_len`` stops starting at position i to just after stop c."""
    n = tour.shape[0]
    seg = np.empty(seg_len, dtype=np.int64)
    for k in range(seg_len):
        seg[k] = tour[(i + k) % n]
    if reverse:
        seg = seg[::-1].copy()
    rest = np.empty(n - seg_len, dtype=np.int64)
    start = (i + seg_len) % n
    for k in range(n - seg_len):
        rest[k] = tour[(start + k) % n]
    q = 0
    for k in range(n - seg_len):
        tour[q] = rest[k]
        q += 1
        if rest[k] == c:
            for s in range(seg_len):
                tour[q] = seg[s]
                q += 1
    for k in range(n):
        pos[tour[k]] = k


@nb.njit(nogil=True, cache=True)
def _improve_node(a, tour, pos, dist, neigh, eps, active):
    """Try 2-opt and Or-opt moves around stop ``a``; apply the first improving one."""
    n = tour.shape[0]
    k_nb = neigh.shape[1]
    i = pos[a]
    # 2-opt, successor edge (a, b) and predecessor edge (b, a)
    for direction in range(2):
        if direction == 0:
            b = tour[(i + 1) % n]
        else:
            b = tour[(i - 1) % n]
        d_ab = dist[a, b]
        for kk in range(k_nb):
            c = neigh[a, kk]
            g1 = d_ab - dist[a, c]
            if g1 <= eps:
                break
            j = pos[c]
            if direction == 0:
                d = tour[(j + 1) % n]
            else:
                d = tour[(j - 1) % n]
            if c == b or d == a:
                continue
            gain = g1 + dist[c, d] - dist[b, d]
            if gain > eps:
                if direction == 0:
                    _reverse(tour, pos, (i + 1) % n, j)
                else:
                    _reverse(tour, pos, i, (j - 1) % n)
                active[a] = True
                active[b] = True
                active[c] = True
                active[d] = True
                return True
    # Or-opt: a segment starting or ending at a, moved between a neighbour and its successor
    for seg_len in range(1, min(OR_OPT_MAX, n - 3) + 1):
        for anchor_end in range(2):
            si = i if anchor_end == 0 else (i - seg_len + 1) % n
            s = tour[si]
            e = tour[(si + seg_len - 1) % n]
            p = tour[(si - 1) % n]
            nx = tour[(si + seg_len) % n]
            g_rem = dist[p, s] + dist[e, nx] - dist[p, nx]
            if g_rem <= eps:
                continue
            for end in range(2):
                x = s if end == 0 else e
                for kk in range(k_nb):
                    c = neigh[x, kk]
                    if dist[x, c] >= g_rem:
                        break
                    # c must lie outside the segment
                    off = (pos[c] - si) % n
                    if off < seg_len:
                        continue
                    for side in range(2):
                        if side == 0:
                            u = c
                            v = tour[(pos[c] + 1) % n]
                        else:
                            u = tour[(pos[c] - 1) % n]
                            v = c
                        offu = (pos[u] - si) % n
                        offv = (pos[v] - si) % n
                        if offu < seg_len or offv < seg_len:
                            continue
                        if u == p and v == nx:
                            continue
                        add_fwd = dist[u, s] + dist[e, v] - dist[u, v]
                        add_rev = dist[u, e] + dist[s, v] - dist[u, v]
                        rev = add_rev < add_fwd
                        add = add_rev if rev else add_fwd
                        if g_rem - add > eps:
                            _move_segment(tour, pos, si, seg_len, u, rev)
                            active[p] = True
                            active[nx] = True
                            active[s] = True
                            active[e] = True
                            active[u] = True
                            active[v] = True
                            return True
    return False


@nb.njit(nogil=True, cache=True)
def _local_search(tour, dist, neigh, eps, active):
    """2-opt + Or-opt to a local optimum; only ``active`` stops are examined (don't-look bits)."""
    n = tour.shape[0]
    pos = np.empty(n, dtype=np.int64)
    for k in range(n):
        pos[tour[k]] = k
    if n < 5:
        return
    changed = True
    while changed:
        changed = False
        for k in range(n):
            a = tour[k]
            if not active[a]:
                continue
            if _improve_node(a, tour, pos, dist, neigh, eps, active):
                changed = True
            else:
                active[a] = False


@nb.njit(nogil=True, cache=True)
def _closed_length(dist, tour):
    n = tour.shape[0]
    s = 0.0
    for k in range(n):
        s += dist[tour[k], tour[(k + 1) % n]]
    return s


@nb.njit(nogil=True, cache=True)
def _iterated_local_search(tour, dist, neigh, eps, kick_offset, kick_lengths):
    """Local search, then one local double-bridge kick per row of the kick arrays.

    A kicked tour is kept when it is shorter, otherwise the best one is restored.
    """
    n = tour.shape[0]
    active = np.ones(n, dtype=np.bool_)
    _local_search(tour, dist, neigh, eps, active)
    best = tour.copy()
    best_len = _closed_length(dist, tour)
    if n < 8:
        return best, best_len
    for r in range(kick_offset.shape[0]):
        # rotate so the kick starts at 0: segments A=[0,p1) B=[p1,p2) C=[p2,p3) D=[p3,n)
        o = kick_offset[r] % n
        l1 = kick_lengths[r, 0]
        l2 = kick_lengths[r, 1]
        l3 = kick_lengths[r, 2]
        p1 = l1
        p2 = p1 + l2
        p3 = p2 + l3
        if p3 >= n:
            continue
        work = np.empty(n, dtype=np.int64)
        q = 0
        for k in range(p1):
            work[q] = best[(o + k) % n]
            q += 1
        for k in range(p2, p3):
            work[q] = best[(o + k) % n]
            q += 1
        for k in range(p1, p2):
            work[q] = best[(o + k) % n]
            q += 1
        for k in range(p3, n):
            work[q] = best[(o + k) % n]
            q += 1
        active[:] = False
        for k in (0, p1 - 1, p1, p2 - 1, p2, p3 - 1, p3 % n, n - 1):
            active[best[(o + k) % n]] = True
        _local_search(work, dist, neigh, eps, active)
        length = _closed_length(dist, work)
        if length < best_len - eps:
            best = work
            best_len = length
    return best, best_len


def _neighbours(dist: np.ndarray, k: int) -> np.ndarray:
    """(n, k) int64: each stop's k nearest other stops, nearest first (ties by index)."""
    n = len(dist)
    k = max(1, min(k, n - 1))
    d = dist.copy()
    np.fill_diagonal(d, np.inf)
    idx = np.argsort(d, axis=1, kind="stable")[:, :k]
    return np.ascontiguousarray(idx, dtype=np.int64)


def _augment(dist: np.ndarray, closed: bool, start_index: int | None) -> tuple[np.ndarray, int | None]:
    """Closed-tour matrix equivalent to the problem; index of the dummy stop or None."""
    if closed:
        return dist, None
    n = len(dist)
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = dist
    if start_index is not None:
        big = float(dist.max()) * (n + 1) + 1.0
        aug[n, :n] = big
        aug[:n, n] = big
        aug[n, start_index] = aug[start_index, n] = 0.0
    return aug, n


def _to_order(tour: np.ndarray, dummy: int | None, start_index: int | None) -> np.ndarray:
    """Closed tour on the (augmented) matrix -> visiting order of the original stops."""
    tour = np.asarray(tour, dtype=np.int64)
    if dummy is not None:
        k = int(np.flatnonzero(tour == dummy)[0])
        order = np.concatenate([tour[k + 1 :], tour[:k]])
        if start_index is not None and order[0] != start_index:
            order = order[::-1]
        return np.ascontiguousarray(order)
    if start_index is not None:
        k = int(np.flatnonzero(tour == start_index)[0])
        tour = np.roll(tour, -k)
    return np.ascontiguousarray(tour)


def _from_order(order: np.ndarray, dummy: int | None) -> np.ndarray:
    order = np.asarray(order, dtype=np.int64)
    if dummy is None:
        return order.copy()
    return np.concatenate([order, [dummy]])


def _kicks(rng: np.random.Generator, n: int, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (count,) and segment lengths (count, 3) of local double-bridge kicks."""
    max_seg = max(1, min(50, (n - 1) // 3))
    offsets = rng.integers(0, max(n, 1), size=count)
    lengths = rng.integers(1, max_seg + 1, size=(count, 3))
    return offsets.astype(np.int64), lengths.astype(np.int64)


def polish_tour(
    distance: np.ndarray,
    order: np.ndarray,
    *,
    closed: bool = True,
    start_index: int | None = None,
    kicks: int = 0,
    seed: int | None = None,
) -> np.ndarray:
    """Improve a tour by 2-opt + Or-opt, then ``kicks`` double-bridge kicks; never lengthens it.

    Parameters
    ----------
    distance : (n, n) float
    order : (n,) int
        A permutation; with ``start_index`` it must start there.
    closed : bool
    start_index : int, optional
    kicks : int
        Iterated-local-search kicks (0: plain local search).
    seed : int, optional

    Returns
    -------
    (n,) int64
    """
    d = _check_distance(distance)
    order = np.asarray(order, dtype=np.int64)
    n = len(d)
    if sorted(order.tolist()) != list(range(n)):
        raise ValueError("order must be a permutation of 0..n-1")
    if n < 4:
        return order.copy()
    before = tour_length(d, order, closed=closed)
    aug, dummy = _augment(d, closed, start_index)
    neigh = _neighbours(aug, NEIGHBOURS)
    eps = GAIN_EPS * max(float(np.mean(d)), 1e-300)
    rng = np.random.default_rng(seed)
    off, lens = _kicks(rng, len(aug), int(kicks))
    best, _ = _iterated_local_search(_from_order(order, dummy), aug, neigh, eps, off, lens)
    out = _to_order(best, dummy, start_index)
    if tour_length(d, out, closed=closed) > before:  # guard (cannot happen for valid moves)
        return order.copy()
    return out


def _check_aco_arguments(
    n: int, ants: int, iterations: int, alpha: float, beta: float, rho: float, q: float, start_index: int | None
) -> int | None:
    """Check `order_tour_aco`'s parameters for n stops; returns ``start_index`` as an int (or None)."""
    for name, value, lo in (("ants", ants, 1), ("iterations", iterations, 1)):
        if int(value) < lo:
            raise ValueError(f"{name} must be >= {lo}, got {value}")
    if not 0 < rho <= 1:
        raise ValueError(f"rho must be in (0, 1], got {rho}")
    if q <= 0:
        raise ValueError(f"q must be > 0, got {q}")
    if alpha < 0 or beta < 0:
        raise ValueError("alpha and beta must be >= 0")
    if start_index is not None and not 0 <= int(start_index) < max(n, 1):
        raise ValueError(f"start_index must lie in [0, {n}), got {start_index}")
    return None if start_index is None else int(start_index)


def _trivial_tour(d: np.ndarray, iterations: int, closed: bool, start_index: int | None) -> TourResult:
    """The only tour of n <= 2 stops (``d`` (n, n)), from ``start_index`` when given."""
    n = len(d)
    if n == 0:
        return TourResult(np.zeros(0, dtype=np.int64), 0.0, {}, {"closed": closed})
    order = np.arange(n, dtype=np.int64)
    if start_index is not None:
        order = np.roll(order, -start_index)
    length = tour_length(d, order, closed=closed)
    return TourResult(order, length, {"best_length": np.full(iterations, length)}, {"closed": closed, "aco_length": length})


def _heuristic(d: np.ndarray, beta: float) -> np.ndarray:
    """(n, n) eta**beta of the transition rule, eta = shortest leg / d (0 on the diagonal)."""
    n = len(d)
    off = d[~np.eye(n, dtype=bool)]
    d_floor = max(float(off[off > 0].min()) if np.any(off > 0) else 1.0, 1e-12)
    # heuristic scaled by the shortest leg so eta**beta stays representable
    eta = d_floor / np.maximum(d, d_floor)
    np.fill_diagonal(eta, 0.0)
    return eta**beta


def _final_order(
    d: np.ndarray,
    best_order: np.ndarray,
    rng: np.random.Generator,
    *,
    polish: bool,
    kicks: int | None,
    closed: bool,
    start_index: int | None,
) -> tuple[np.ndarray, int]:
    """The colony's best tour, oriented from ``start_index``, polished (iterated local search) when asked.

    Returns the (n,) int64 order and the number of kicks of the polish; the polish's
    seed is the next draw of ``rng``.
    """
    n = len(d)
    order = np.ascontiguousarray(best_order, dtype=np.int64)
    if start_index is not None and not closed and order[0] != start_index:
        order = order[::-1].copy()
    n_kicks = 0
    if polish:
        n_kicks = KICKS_PER_STOP * n if kicks is None else int(kicks)
        order = polish_tour(d, order, closed=closed, start_index=start_index, kicks=n_kicks, seed=int(rng.integers(2**32)))
    if start_index is not None and closed:
        order = np.roll(order, -int(np.flatnonzero(order == start_index)[0]))
    return order, n_kicks


def order_tour_aco(
    distance: np.ndarray,
    *,
    ants: int = 40,
    iterations: int = 200,
    alpha: float = 1.0,
    beta: float = 10.0,
    rho: float = 0.5,
    q: float = 10.0,
    polish: bool = True,
    kicks: int | None = None,
    closed: bool = True,
    start_index: int | None = None,
    seed: int | None = None,
    on_iteration: Callable[[int, dict], None] | None = None,
) -> TourResult:
    """Ant colony optimisation of the visiting order (study 3.2.3.2), then a polish.

    Parameters
    ----------
    distance : (n, n) float, mm
        Symmetric, zero diagonal, finite (``assemble_distance_matrix``).
    ants, iterations : int
        Colony size and iterations (deterministic budget).
    alpha, beta : float
        Exponents of pheromone and of the heuristic 1/d in the transition rule.
    rho : float
        Evaporation rate in (0, 1]: pheromone is multiplied by (1 - rho) each iteration.
    q : float
        Pheromone an ant deposits, spread as q / L over its tour's edges.
    polish : bool
        2-opt + Or-opt on each iteration's best ant, and iterated local search on the
        result; False gives the plain ant colony.
    kicks : int, optional
        Double-bridge kicks of the final polish (default ``KICKS_PER_STOP * n``).
    closed : bool
        Closed tour (back to the start) or open path.
    start_index : int, optional
        Fixed first stop (e.g. the robot's home); every ant starts there.
    seed : int, optional
    on_iteration : callable(iteration, values), optional
        Called after each iteration with ``{"best_length", "iteration_best"}``.

    Returns
    -------
    TourResult
    """
    t0 = time.perf_counter()
    d = _check_distance(distance)
    n = len(d)
    start_index = _check_aco_arguments(n, ants, iterations, alpha, beta, rho, q, start_index)
    if n <= 2:
        return _trivial_tour(d, iterations, closed, start_index)

    rng = np.random.default_rng(seed)
    eta_beta = _heuristic(d, beta)
    nn_order = _nearest_neighbour(d, 0 if start_index is None else start_index)
    nn_len = tour_length(d, nn_order, closed=closed)
    tau = np.full((n, n), ants * q / max(nn_len, 1e-300))

    aug, dummy = _augment(d, closed, start_index)
    neigh = _neighbours(aug, NEIGHBOURS) if polish else None
    cand = _neighbours(d, CANDIDATES)
    eps = GAIN_EPS * max(float(np.mean(d)), 1e-300)
    no_kicks = (np.zeros(0, dtype=np.int64), np.zeros((0, 3), dtype=np.int64))

    # the colony: each iteration's best ant (polished) is kept if shortest, then every ant lays pheromone
    best_order, best_len = nn_order, nn_len
    trace_best = np.empty(iterations)
    trace_iter = np.empty(iterations)
    for it in range(int(iterations)):
        weights = (tau**alpha) * eta_beta if alpha != 1.0 else tau * eta_beta
        if start_index is None:
            starts = rng.integers(0, n, size=int(ants))
        else:
            starts = np.full(int(ants), start_index, dtype=np.int64)
        rand = rng.random((int(ants), n))
        tours = _construct(weights, d, cand, starts.astype(np.int64), rand)
        lengths = _lengths(d, tours, closed)
        k = int(np.argmin(lengths))
        if polish:
            improved, _ = _iterated_local_search(_from_order(tours[k], dummy), aug, neigh, eps, *no_kicks)
            tours[k] = _to_order(improved, dummy, start_index)
            lengths[k] = tour_length(d, tours[k], closed=closed)
        if lengths[k] < best_len:
            best_len = float(lengths[k])
            best_order = tours[k].copy()
        tau *= 1.0 - rho
        _deposit(tau, tours, lengths, float(q), closed)
        trace_best[it] = best_len
        trace_iter[it] = lengths[k]
        if on_iteration is not None:
            on_iteration(it, {"best_length": best_len, "iteration_best": float(lengths[k])})

    aco_len = best_len
    order, n_kicks = _final_order(d, best_order, rng, polish=polish, kicks=kicks, closed=closed, start_index=start_index)
    length = tour_length(d, order, closed=closed)
    info = {
        "closed": bool(closed),
        "start_index": start_index,
        "aco_length": float(aco_len),
        "nearest_neighbour_length": float(nn_len),
        "kicks": int(n_kicks),
        "polish": bool(polish),
        "seconds": time.perf_counter() - t0,
    }
    return TourResult(order, float(length), {"best_length": trace_best, "iteration_best": trace_iter}, info)


def _nearest_neighbour(d: np.ndarray, start: int) -> np.ndarray:
    n = len(d)
    visited = np.zeros(n, dtype=bool)
    order = np.empty(n, dtype=np.int64)
    cur = start
    for k in range(n):
        order[k] = cur
        visited[cur] = True
        if k + 1 < n:
            row = np.where(visited, np.inf, d[cur])
            cur = int(np.argmin(row))
    return order
