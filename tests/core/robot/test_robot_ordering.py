"""Timing and the joint-space tour: trapezoid times, DP optimality, local search never worse."""

import math

import numpy as np
import pytest

from viewplan.robot.ordering import stop_cost_matrix, tour_cost, tour_cartesian_dp, tour_cartesian_nearest, tour_joint_space
from viewplan.robot.timing import leg_time, pairwise_leg_times, path_time, synchronised_speed, trapezoid_time

V = np.full(6, math.pi)
A = np.full(6, 4.0)


def test_trapezoid_times():
    # triangular: 2 sqrt(D / a); trapezoidal: D / v + v / a
    assert math.isclose(float(trapezoid_time(1.0, math.pi, 4.0)), 2 * math.sqrt(1 / 4.0))
    assert math.isclose(float(trapezoid_time(10.0, math.pi, 4.0)), 10 / math.pi + math.pi / 4)
    # continuous at the switch D = v^2 / a
    d = math.pi**2 / 4.0
    assert math.isclose(float(trapezoid_time(d - 1e-12, math.pi, 4.0)), float(trapezoid_time(d + 1e-12, math.pi, 4.0)), rel_tol=1e-9)
    assert float(trapezoid_time(0.0, 1.0, 1.0)) == 0.0
    # the slowest joint decides
    q0, q1 = np.zeros(6), np.array([0.1, 2.0, 0.0, 0.0, 0.0, -3.0])
    assert math.isclose(float(leg_time(q0, q1, V, A)), float(trapezoid_time(3.0, math.pi, 4.0)))
    assert math.isclose(path_time(np.stack([q0, q1, q0]), V, A), 2 * float(leg_time(q0, q1, V, A)))
    # UR10e-like limits: movej's synchronised speed keeps the slow base within its 120 deg/s
    v = np.radians([120, 120, 180, 180, 180, 180])
    a = np.radians([180, 180, 180, 180, 180, 180])
    vs, acc = synchronised_speed(np.zeros(6), np.array([1.0, 0, 0, 0, 0, 1.2]), v, a)
    assert vs * 1.0 / 1.2 <= v[0] + 1e-12 and vs <= v[5] + 1e-12


def _instance(seed, n, c, p_valid=0.75):
    rng = np.random.default_rng(seed)
    Q = rng.uniform(-3, 3, (n, c, 6))
    valid = rng.random((n, c)) < p_valid
    valid[np.arange(n), rng.integers(0, c, n)] = True
    return Q, valid


@pytest.mark.parametrize("closed", [True, False])
@pytest.mark.parametrize("with_home", [False, True])
def test_dp_is_optimal_against_brute_force(closed, with_home):
    n, c = 6, 8
    Q, valid = _instance(11, n, c)
    home = np.zeros(6) if with_home else None
    order = np.array([2, 0, 5, 1, 4, 3])
    dp = tour_cartesian_dp(Q, valid, order, V, A, home=home, closed=closed)
    # brute force over all 8^6 choices, vectorised: total[c_0, ..., c_5] by broadcasting
    mats = []
    for k in range(n - 1):
        M = pairwise_leg_times(Q[order[k]], Q[order[k + 1]], V, A)
        M[~valid[order[k]]] = np.inf
        M[:, ~valid[order[k + 1]]] = np.inf
        mats.append(M)
    total = np.zeros((c,) * n)
    for k, M in enumerate(mats):
        shape = [1] * n
        shape[k], shape[k + 1] = c, c
        total = total + M.reshape(shape)
    if with_home:
        for k in ([0, n - 1] if closed else [0]):
            h = leg_time(home[None], Q[order[k]], V, A)
            shape = [1] * n
            shape[k] = c
            total = total + h.reshape(shape)
    elif closed:
        M = pairwise_leg_times(Q[order[-1]], Q[order[0]], V, A)
        shape = [1] * n
        shape[0], shape[-1] = c, c
        total = total + M.T.reshape(shape)
    best = float(total.min())
    combo = np.unravel_index(int(np.argmin(total)), total.shape)
    assert math.isclose(tour_cost(Q, valid, order, combo, V, A, home=home, closed=closed).motion_time_s, best, rel_tol=1e-12)
    assert math.isclose(dp.motion_time_s, best, rel_tol=1e-12, abs_tol=1e-12)
    assert valid[dp.order, dp.config_index].all()
    greedy = tour_cartesian_nearest(Q, valid, order, V, A, home=home, closed=closed)
    assert greedy.motion_time_s >= dp.motion_time_s - 1e-12


@pytest.mark.parametrize("closed", [True, False])
@pytest.mark.parametrize("with_home", [False, True])
def test_joint_space_search_never_worsens(closed, with_home):
    Q, valid = _instance(5, 40, 8)
    home = np.zeros(6) if with_home else None
    order = np.arange(40)
    dp = tour_cartesian_dp(Q, valid, order, V, A, home=home, closed=closed, dwell_s=0.5)
    js = tour_joint_space(Q, valid, V, A, home=home, closed=closed, dwell_s=0.5, initial_order=order)
    trace = js.trace_cycle_time_s
    assert np.all(np.diff(trace) <= 1e-12)
    assert js.cycle_time_s <= trace[0] + 1e-12
    assert js.cycle_time_s <= dp.cycle_time_s + 1e-12  # the given order is one of its starts
    assert sorted(js.order.tolist()) == list(range(40))
    assert valid[js.order, js.config_index].all()
    # its accounting matches an independent evaluation, dwell included
    again = tour_cost(Q, valid, js.order, js.config_index, V, A, home=home, closed=closed, dwell_s=0.5)
    assert math.isclose(again.cycle_time_s, js.cycle_time_s, rel_tol=1e-12)
    assert math.isclose(js.dwell_time_s, 40 * 0.5)
    # deterministic
    js2 = tour_joint_space(Q, valid, V, A, home=home, closed=closed, dwell_s=0.5, initial_order=order)
    assert np.array_equal(js.order, js2.order) and np.array_equal(js.config_index, js2.config_index)


def test_overrides_enter_the_cost_and_bad_inputs():
    Q, valid = _instance(3, 5, 4)
    order = np.arange(5)
    dp = tour_cartesian_dp(Q, valid, order, V, A)
    k = (int(dp.order[0]), int(dp.config_index[0]), int(dp.order[1]), int(dp.config_index[1]))
    slow = tour_cost(Q, valid, dp.order, dp.config_index, V, A, overrides={k: 100.0})
    assert math.isclose(slow.leg_time_s[0], 100.0)
    dp2 = tour_cartesian_dp(Q, valid, order, V, A, overrides={k: 100.0})
    assert dp2.motion_time_s < slow.motion_time_s
    W = stop_cost_matrix(Q, valid, V, A)
    assert np.allclose(W, W.T) and np.all(np.diag(W) == 0)
    bad = valid.copy()
    bad[2] = False
    with pytest.raises(ValueError, match="no valid configuration"):
        tour_cartesian_dp(Q, bad, order, V, A)
    with pytest.raises(ValueError, match="permutation"):
        tour_cartesian_dp(Q, valid, np.array([0, 0, 1, 2, 3]), V, A)
