"""Joint-space tour: an order of the stops and one configuration per stop (a generalised TSP).

Inputs shared by every method: ``configs`` (n, c, d) joint vectors per stop (d = the arm's joints, one more
with a turntable axis; rad), ``valid`` (n, c) which of them may be used, the per-axis
speed and acceleration limits, and optionally a fixed ``home`` (d,) configuration that the
tour starts from (and returns to when ``closed``).  A leg costs the trapezoidal motion time
of :mod:`viewplan.robot.timing` unless ``overrides`` gives the real time of a replanned leg
for a ``(stop_a, config_a, stop_b, config_b)`` pair (both directions).  The cycle time is
the motion time plus ``dwell_s`` per stop.

Methods (RoboTSP's decomposition, Suarez-Ruiz et al.):

* :func:`tour_cartesian_nearest`: a given (Cartesian) order, each next configuration the nearest
  in time to the current one;
* :func:`tour_cartesian_dp`: a given order, the configurations by dynamic programming (optimal
  for that order: min-plus products over the c x c leg-time matrices);
* :func:`tour_joint_space`: an order from the joint-space costs between stops (the
  least leg time over their configuration pairs: nearest neighbour, then 2-opt), the DP,
  then local search that alternates 2-opt and Or-opt moves (with the moved stop's
  configuration re-chosen) and the DP, accepting only strict improvements, for at most
  ``max_rounds`` rounds: it never worsens the cycle time and is deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from viewplan.robot.timing import leg_time, pairwise_leg_times

__all__ = ["TourResult", "tour_cartesian_nearest", "tour_cartesian_dp", "tour_joint_space", "tour_cost", "stop_cost_matrix"]

_INF = np.inf


@dataclass(frozen=True)
class TourResult:
    """A tour.

    Attributes
    ----------
    order : (n,) int, stops in visiting order
    config_index : (n,) int, configuration chosen at each visited stop (same order)
    leg_time_s : (l,) float, leg times in order: home -> first (if home), between stops,
        last -> first/home (if closed)
    motion_time_s, dwell_time_s, cycle_time_s : float
    method : str
    trace_cycle_time_s : (r,) float, cycle time after each improving round (joint-space search)
    """

    order: np.ndarray
    config_index: np.ndarray
    leg_time_s: np.ndarray
    motion_time_s: float
    dwell_time_s: float
    cycle_time_s: float
    method: str
    trace_cycle_time_s: np.ndarray


#: memory the leg-time matrices cached between the search's DPs may take, bytes
_MATRIX_CACHE_BYTES = 256 * 2**20


class _Costs:
    """Leg times between configurations of stops, with overrides."""

    def __init__(self, configs, valid, v_max, a_max, overrides):
        self.configs = np.asarray(configs, dtype=np.float64)
        self.valid = np.asarray(valid, dtype=bool)
        if self.configs.ndim != 3 or self.valid.shape != self.configs.shape[:2]:
            raise ValueError(f"configs must be (n,c,d) and valid (n,c); got {self.configs.shape} and {self.valid.shape}")
        empty = np.flatnonzero(~self.valid.any(axis=1))
        if empty.size:
            raise ValueError(f"stops {empty[:10].tolist()} have no valid configuration")
        self.v = np.asarray(v_max, dtype=np.float64)
        self.a = np.asarray(a_max, dtype=np.float64)
        self.overrides = dict(overrides or {})
        # (i, j) -> (c, c) leg times without overrides: the search's DPs revisit the same pairs
        self._cache: dict[tuple[int, int], np.ndarray] = {}
        c = self.configs.shape[1]
        self._cache_max = max(64, int(_MATRIX_CACHE_BYTES // max(1, 8 * c * c)))

    def _base(self, i: int, j: int) -> np.ndarray:
        M = self._cache.get((i, j))
        if M is None:
            M = pairwise_leg_times(self.configs[i], self.configs[j], self.v, self.a)
            M[~self.valid[i], :] = _INF
            M[:, ~self.valid[j]] = _INF
            if len(self._cache) >= self._cache_max:
                self._cache.pop(next(iter(self._cache)))  # oldest first
            self._cache[(i, j)] = M
        return M

    def matrix(self, i: int, j: int) -> np.ndarray:
        """(c, c) times from stop i's configurations to stop j's (inf where invalid)."""
        M = self._base(i, j).copy()
        if self.overrides:
            for (si, ci, sj, cj), t in self.overrides.items():
                if si == i and sj == j:
                    M[ci, cj] = t
                elif si == j and sj == i:
                    M[cj, ci] = t
        return M

    def from_home(self, home, j: int) -> np.ndarray:
        t = leg_time(home[None, :], self.configs[j], self.v, self.a)
        t[~self.valid[j]] = _INF
        for (si, ci, sj, cj), tt in self.overrides.items():
            if si == -1 and sj == j:
                t[cj] = tt
            elif sj == -1 and si == j:
                t[ci] = tt
        return t

    def single(self, i, ci, j, cj) -> float:
        key = (i, ci, j, cj)
        if key in self.overrides:
            return float(self.overrides[key])
        if (j, cj, i, ci) in self.overrides:
            return float(self.overrides[(j, cj, i, ci)])
        return float(leg_time(self.configs[i, ci], self.configs[j, cj], self.v, self.a))


def _legs(costs: _Costs, order, conf, home, closed) -> np.ndarray:
    """Leg times of a tour in order (home legs and closing leg included), overrides applied."""
    order = np.asarray(order, np.int64)
    conf = np.asarray(conf, np.int64)
    Q = costs.configs[order, conf]  # (n, d)
    seq_s = list(order)
    seq_c = list(conf)
    pts = [Q]
    if home is not None:
        pts = [home[None, :], Q]
        seq_s, seq_c = [-1] + seq_s, [-1] + seq_c
        if closed:
            pts.append(home[None, :])
            seq_s, seq_c = seq_s + [-1], seq_c + [-1]
    elif closed and len(order) > 1:
        pts.append(Q[:1])
        seq_s, seq_c = seq_s + seq_s[:1], seq_c + seq_c[:1]
    P = np.concatenate(pts)
    legs = leg_time(P[:-1], P[1:], costs.v, costs.a) if P.shape[0] > 1 else np.zeros(0)
    if costs.overrides:
        for k in range(len(legs)):
            key = (int(seq_s[k]), int(seq_c[k]), int(seq_s[k + 1]), int(seq_c[k + 1]))
            t = costs.overrides.get(key)
            if t is None:
                t = costs.overrides.get((key[2], key[3], key[0], key[1]))
            if t is not None:
                legs[k] = t
    return np.asarray(legs, dtype=np.float64)


def _result(costs, order, conf, home, closed, dwell_s, method, trace=()) -> TourResult:
    legs = _legs(costs, order, conf, home, closed)
    motion = float(legs.sum())
    dwell = float(dwell_s) * len(order)
    return TourResult(
        order=np.asarray(order, np.int64),
        config_index=np.asarray(conf, np.int64),
        leg_time_s=legs,
        motion_time_s=motion,
        dwell_time_s=dwell,
        cycle_time_s=motion + dwell,
        method=method,
        trace_cycle_time_s=np.asarray(trace, np.float64),
    )


def tour_cost(configs, valid, order, config_index, v_max, a_max, *, home=None, closed=True, dwell_s=0.0, overrides=None) -> TourResult:
    """Evaluate a given order and configuration choice (the same accounting as every method)."""
    costs = _Costs(configs, valid, v_max, a_max, overrides)
    home = None if home is None else np.asarray(home, float)
    return _result(costs, np.asarray(order), np.asarray(config_index), home, closed, dwell_s, "given")


def _check_order(order, n):
    order = np.asarray(order, dtype=np.int64)
    if order.shape != (n,) or not np.array_equal(np.sort(order), np.arange(n)):
        raise ValueError(f"order must be a permutation of the {n} stops")
    return order


def tour_cartesian_nearest(configs, valid, order, v_max, a_max, *, home=None, closed=True, dwell_s=0.0, overrides=None) -> TourResult:
    """Fixed order, nearest next configuration.

    The first stop's configuration is the one nearest to ``home``, or without a home the one
    nearest (in time) to any configuration of the second stop.
    """
    costs = _Costs(configs, valid, v_max, a_max, overrides)
    n = costs.configs.shape[0]
    order = _check_order(order, n)
    home = None if home is None else np.asarray(home, float)
    conf = np.zeros(n, np.int64)
    if home is not None:
        conf[0] = int(np.argmin(costs.from_home(home, order[0])))
    elif n > 1:
        conf[0] = int(np.argmin(costs.matrix(order[0], order[1]).min(axis=1)))
    else:
        conf[0] = int(np.flatnonzero(costs.valid[order[0]])[0])
    for k in range(1, n):
        conf[k] = int(np.argmin(costs.matrix(order[k - 1], order[k])[conf[k - 1]]))
    return _result(costs, order, conf, home, closed, dwell_s, "cartesian_nearest")


def _dp(costs: _Costs, order, home, closed) -> np.ndarray:
    """Optimal configurations for a fixed order (min-plus DP); returns (n,) config indices.

    Only each stop's valid configurations enter the tables, and a closed tour without home
    (whose first configuration is part of the state) is rotated to start at the stop with the
    fewest: O(n * c0 * c^2) instead of O(n * c^3) with a turntable's hundreds of configurations.
    """
    n = len(order)
    order = np.asarray(order, np.int64)
    if n == 1:
        if home is not None:
            t = costs.from_home(home, order[0]) * (2 if closed else 1)
            return np.array([int(np.argmin(t))])
        return np.array([int(np.flatnonzero(costs.valid[order[0]])[0])])
    if closed and home is None:
        r = int(np.argmin(costs.valid[order].sum(axis=1)))
        if r:  # a closed tour's cost does not depend on where the cycle is cut
            return np.roll(_dp(costs, np.roll(order, -r), home, closed), r)
    idx = [np.flatnonzero(costs.valid[o]) for o in order]  # valid configurations per stop
    mats = [costs.matrix(order[k], order[k + 1])[np.ix_(idx[k], idx[k + 1])] for k in range(n - 1)]
    conf = np.zeros(n, np.int64)
    if home is not None or not closed:
        start = costs.from_home(home, order[0])[idx[0]] if home is not None else np.zeros(idx[0].size)
        val = start.copy()
        back: list[np.ndarray] = [np.zeros(0, np.int64)]
        for k in range(n - 1):
            tot = val[:, None] + mats[k]  # (c_k, c_k+1)
            b = np.argmin(tot, axis=0)
            back.append(b)
            val = tot[b, np.arange(tot.shape[1])]
        if closed:
            val = val + costs.from_home(home, order[-1])[idx[-1]]
        local = int(np.argmin(val))
        for k in range(n - 1, -1, -1):
            conf[k] = idx[k][local]
            if k:
                local = int(back[k][local])
        return conf
    # closed without home: the first configuration is part of the state
    val = mats[0].copy()  # (c0, c1)
    backs: list[np.ndarray] = [np.zeros(0, np.int64), np.zeros(0, np.int64)]
    for k in range(1, n - 1):
        tot = val[:, :, None] + mats[k][None, :, :]  # (c0, ck, ck+1)
        b = np.argmin(tot, axis=1)  # (c0, ck+1)
        backs.append(b)
        val = np.take_along_axis(tot, b[:, None, :], axis=1)[:, 0, :]
    close = costs.matrix(order[-1], order[0])[np.ix_(idx[-1], idx[0])]  # (c_last, c0)
    total = val + close.T  # (c0, c_last)
    c0, cl = np.unravel_index(int(np.argmin(total)), total.shape)
    conf[0], conf[-1] = idx[0][c0], idx[-1][cl]
    local = int(cl)
    for k in range(n - 1, 1, -1):
        local = int(backs[k][c0, local])
        conf[k - 1] = idx[k - 1][local]
    return conf


def tour_cartesian_dp(configs, valid, order, v_max, a_max, *, home=None, closed=True, dwell_s=0.0, overrides=None) -> TourResult:
    """Fixed order, configurations by dynamic programming (optimal for the order)."""
    costs = _Costs(configs, valid, v_max, a_max, overrides)
    order = _check_order(order, costs.configs.shape[0])
    home = None if home is None else np.asarray(home, float)
    conf = _dp(costs, order, home, closed)
    return _result(costs, order, conf, home, closed, dwell_s, "cartesian_dp")


@numba.njit(cache=True, nogil=True)
def _min_pair_times(configs, valid, v, a, out):  # pragma: no cover - compiled
    n, c, d = configs.shape
    for i in range(n):
        for j in range(i + 1, n):
            best = np.inf
            for ci in range(c):
                if not valid[i, ci]:
                    continue
                for cj in range(c):
                    if not valid[j, cj]:
                        continue
                    t = 0.0
                    for k in range(d):
                        dist = abs(configs[j, cj, k] - configs[i, ci, k])
                        if dist >= v[k] * v[k] / a[k]:
                            tk = dist / v[k] + v[k] / a[k]
                        else:
                            tk = 2.0 * math.sqrt(dist / a[k])
                        if tk > t:
                            t = tk
                    if t < best:
                        best = t
            out[i, j] = best
            out[j, i] = best


def stop_cost_matrix(configs, valid, v_max, a_max) -> np.ndarray:
    """(n, n) least leg time between any valid configurations of two stops, s (symmetric, zero diagonal)."""
    configs = np.ascontiguousarray(configs, dtype=np.float64)
    valid = np.ascontiguousarray(valid, dtype=np.bool_)
    n = configs.shape[0]
    W = np.zeros((n, n))
    _min_pair_times(configs, valid, np.asarray(v_max, np.float64), np.asarray(a_max, np.float64), W)
    return W


def _two_opt_order(W: np.ndarray, order: np.ndarray, fixed_first: bool, closed: bool, max_moves: int) -> np.ndarray:
    """Best-improvement 2-opt on a symmetric matrix, at most ``max_moves`` improving moves.

    Closed tours keep position 0 (a rotation loses nothing; a home at position 0 stays).
    Open tours get zero-cost virtual ends, so a new first stop is possible unless
    ``fixed_first``.
    """
    order = order.copy()
    L = len(order)
    if L < 3:
        return order
    for _ in range(max_moves):
        if closed:
            ext = np.concatenate([order, order[:1]])
            P = W[np.ix_(ext, ext)]
            off, lo_i = 0, 1
        else:
            P = np.zeros((L + 2, L + 2))
            P[1 : L + 1, 1 : L + 1] = W[np.ix_(order, order)]
            off, lo_i = 1, (2 if fixed_first else 1)
        ii, jj = np.triu_indices(L + off, k=1)
        keep = (ii >= lo_i) & (jj <= L - 1 + off)
        ii, jj = ii[keep], jj[keep]
        if ii.size == 0:
            break
        delta = P[ii - 1, jj] + P[ii, jj + 1] - P[ii - 1, ii] - P[jj, jj + 1]
        k = int(np.argmin(delta))
        if not delta[k] < -1e-12:
            break
        i, j = ii[k] - off, jj[k] - off
        order[i : j + 1] = order[i : j + 1][::-1]
    return order


def _nearest_neighbour_order(costs: _Costs, W: np.ndarray, home) -> np.ndarray:
    """(n,) int64 nearest-neighbour order on the stop costs ``W`` (n, n), s.

    It starts at stop 0, or with a ``home`` (d,) at the stop whose configurations come nearest to it.
    """
    n = W.shape[0]
    if home is not None:
        first = int(np.argmin([costs.from_home(home, j).min() for j in range(n)]))
    else:
        first = 0
    seen = np.zeros(n, bool)
    order = [first]
    seen[first] = True
    for _ in range(n - 1):
        row = np.where(seen, _INF, W[order[-1]])
        nxt = int(np.argmin(row))
        order.append(nxt)
        seen[nxt] = True
    return np.asarray(order, np.int64)


def _two_opt_with_configs(costs: _Costs, order, conf, home, closed, max_moves: int) -> np.ndarray:
    """The (n,) order 2-opt gives on the leg times of the chosen configurations ``conf`` (overrides applied).

    Leg times are symmetric, so a reversed stretch keeps its cost; a ``home`` is a fixed
    first stop (and the last when ``closed``).
    """
    n = len(order)
    Q = costs.configs[order, conf]  # (n, d)
    Wq = pairwise_leg_times(Q, Q, costs.v, costs.a)
    for (si, ci, sj, cj), t in costs.overrides.items():
        pi = np.flatnonzero((order == si) & (conf == ci))
        pj = np.flatnonzero((order == sj) & (conf == cj))
        if pi.size and pj.size:
            Wq[pi[0], pj[0]] = Wq[pj[0], pi[0]] = t
    if home is None:
        perm = _two_opt_order(Wq, np.arange(n), fixed_first=False, closed=closed, max_moves=max_moves)
    else:
        Wh = np.zeros((n + 1, n + 1))
        Wh[1:, 1:] = Wq
        th = leg_time(home[None, :], Q, costs.v, costs.a)
        Wh[0, 1:] = Wh[1:, 0] = th
        perm = _two_opt_order(Wh, np.arange(n + 1), fixed_first=True, closed=closed, max_moves=max_moves)[1:] - 1
    return order[perm]


def tour_joint_space(
    configs,
    valid,
    v_max,
    a_max,
    *,
    home=None,
    closed=True,
    dwell_s=0.0,
    overrides=None,
    initial_order=None,
    max_rounds: int = 20,
    max_moves: int = 2000,
) -> TourResult:
    """Joint-space order, DP configurations, then local search that never worsens.

    Parameters
    ----------
    configs : (n, c, d) float, rad
    valid : (n, c) bool
    v_max, a_max : (d,) float, rad/s and rad/s^2
    home : (d,) float, optional fixed start (and end when closed)
    initial_order : (n,) int, optional; also tried, the better start wins
    max_rounds : int, rounds of (2-opt, Or-opt, DP); max_moves : improving moves per 2-opt call
    """
    costs = _Costs(configs, valid, v_max, a_max, overrides)
    n = costs.configs.shape[0]
    home = None if home is None else np.asarray(home, float)
    W = stop_cost_matrix(costs.configs, costs.valid, costs.v, costs.a)
    # nearest-neighbour order on W from stop 0 (or from the stop nearest home), then 2-opt
    order = _nearest_neighbour_order(costs, W, home)
    order = _two_opt_order(W, order, fixed_first=home is not None, closed=closed, max_moves=max_moves)
    starts = [order]
    if initial_order is not None:
        starts.append(_check_order(initial_order, n))
    best = None
    for o in starts:
        conf = _dp(costs, o, home, closed)
        r = _result(costs, o, conf, home, closed, dwell_s, "joint_space")
        if best is None or r.cycle_time_s < best.cycle_time_s:
            best = r
    order, conf = best.order.copy(), best.config_index.copy()
    current = best.cycle_time_s
    trace = [current]
    for _ in range(max_rounds):
        improved = False
        # 2-opt with the chosen configurations, then the DP for the new order
        cand_order = _two_opt_with_configs(costs, order, conf, home, closed, max_moves)
        cand_conf = _dp(costs, cand_order, home, closed)
        r = _result(costs, cand_order, cand_conf, home, closed, dwell_s, "joint_space")
        if r.cycle_time_s < current - 1e-9:
            order, conf, current = cand_order, cand_conf, r.cycle_time_s
            improved = True
        # Or-opt: move one stop elsewhere, re-choosing its configuration
        o2, c2, cur2 = _or_opt(costs, order, conf, home, closed, dwell_s, current)
        if cur2 < current - 1e-9:
            order, conf = o2, _dp(costs, o2, home, closed)
            r = _result(costs, order, conf, home, closed, dwell_s, "joint_space")
            current = min(cur2, r.cycle_time_s)
            if r.cycle_time_s > cur2:  # the DP is optimal for the order: cannot be worse
                conf = c2
                current = cur2
            improved = True
        if improved:
            trace.append(current)
        else:
            break
    return _result(costs, order, conf, home, closed, dwell_s, "joint_space", trace)


def _or_opt(costs: _Costs, order, conf, home, closed, dwell_s, current):
    """One pass of single-stop relocation with configuration re-choice (best insertion per stop).

    A move is kept only if the tour's exact cost (overrides included) strictly improves.
    """
    n = len(order)
    if n < 3:
        return order, conf, current
    order = order.copy()
    conf = conf.copy()
    dwell = float(dwell_s) * n
    for s_pos in range(n):
        s = order[s_pos]
        rest_o = np.delete(order, s_pos)
        rest_c = np.delete(conf, s_pos)
        m = n - 1
        Q = costs.configs[rest_o, rest_c]  # (m, d)
        T = pairwise_leg_times(costs.configs[s], Q, costs.v, costs.a)  # (c, m)
        T[~costs.valid[s]] = _INF
        E = leg_time(Q[:-1], Q[1:], costs.v, costs.a)  # (m-1,) inner edges of the rest
        h = costs.from_home(home, s) if home is not None else None  # (c,)
        hq = leg_time(home[None, :], Q, costs.v, costs.a) if home is not None else None  # (m,)
        # candidate edges (left, right) as add (c, e) and remove (e,)
        adds = [T[:, :-1] + T[:, 1:]]
        removes = [E]
        slots = list(range(1, m))  # insert before rest[k]
        if home is not None:
            adds.append((h + T[:, 0])[:, None])
            removes.append(np.array([hq[0]]))
            slots.append(0)
            if closed:
                adds.append((T[:, -1] + h)[:, None])
                removes.append(np.array([hq[-1]]))
            else:
                adds.append(T[:, -1:])
                removes.append(np.zeros(1))
            slots.append(m)
        elif closed:
            adds.append((T[:, -1] + T[:, 0])[:, None])
            removes.append(np.array([float(leg_time(Q[-1], Q[0], costs.v, costs.a))]))
            slots.append(m)
        else:
            adds.append(T[:, :1])
            removes.append(np.zeros(1))
            slots.append(0)
            adds.append(T[:, -1:])
            removes.append(np.zeros(1))
            slots.append(m)
        add = np.concatenate(adds, axis=1)
        rem = np.concatenate(removes)
        gain = add - rem[None, :]  # (c, e)
        ci, e = np.unravel_index(int(np.argmin(gain)), gain.shape)
        base = _legs(costs, rest_o, rest_c, home, closed).sum()
        if base + gain[ci, e] + dwell < current - 1e-9:
            k = slots[e]
            cand_o = np.insert(rest_o, k, s)
            cand_c = np.insert(rest_c, k, ci)
            true_total = _legs(costs, cand_o, cand_c, home, closed).sum() + dwell
            if true_total < current - 1e-9:
                order, conf, current = cand_o, cand_c, true_total
    return order, conf, current
