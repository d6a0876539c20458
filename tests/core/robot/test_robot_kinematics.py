"""Kinematics of the arm models: FK/IK round trips, known poses, an independent FK."""

import math

import numpy as np
import pytest

from viewplan.robot import kinematics as kin
from viewplan.robot.models import IRB2400_10, KR6_R700_SIXX, MODELS, UR5E, UR10E, get_model

ALL = list(MODELS.values())


def _rand_q(seed, n=500):
    return np.random.default_rng(seed).uniform(-math.pi, math.pi, (n, 6))


@pytest.mark.parametrize("model", ALL, ids=lambda m: m.name)
def test_every_branch_reproduces_the_target(model):
    q = _rand_q(1)
    T = kin.fk(model, q)
    sols, ok = kin.ik(model, T)
    assert sols.shape == (500, 8, 6) and ok.shape == (500, 8)
    assert ok.any(axis=1).all()
    Tq = kin.fk(model, np.where(ok[..., None], sols, 0.0))
    pos = np.linalg.norm(Tq[..., :3, 3] - T[:, None, :3, 3], axis=-1)[ok]
    rot = np.abs(Tq[..., :3, :3] - T[:, None, :3, :3]).max(axis=(-2, -1))[ok]
    assert pos.max() < 1e-9 and rot.max() < 1e-9
    # the joint vector we started from is one of the branches (modulo 2 pi)
    diff = np.abs(np.mod(sols - q[:, None] + math.pi, 2 * math.pi) - math.pi).max(axis=-1)
    assert (np.nanmin(diff, axis=1) < 1e-6).all()
    # masked branches are NaN, never garbage
    assert np.isnan(sols[~ok]).all()


@pytest.mark.parametrize("model", ALL, ids=lambda m: m.name)
def test_branches_are_distinct(model):
    q = np.array([0.3, -1.2, 1.1, -0.7, 0.9, 0.4])
    sols, ok = kin.ik(model, kin.fk(model, q)[None])
    s = sols[0, ok[0]]
    assert len(s) >= 4
    d = np.abs(s[:, None] - s[None]).max(axis=-1) + np.eye(len(s))
    assert d.min() > 1e-6


def test_ur5e_flange_at_zero():
    T = kin.fk(UR5E, np.zeros(6))
    assert np.allclose(T[:3, 3], [-0.8172, -0.2329, 0.0628], atol=1e-12)
    # (a2 + a3, -(d4 + d6), d1 - d5)
    assert np.allclose(T[:3, 3], [UR5E.a2_m + UR5E.a3_m, -(UR5E.d4_m + UR5E.d6_m), UR5E.d1_m - UR5E.d5_m])


def test_irb2400_wrist_centre_at_zero():
    """ABB's product specification: wrist centre at x 855 mm, z 1455 mm at q = 0."""
    T = kin.fk(IRB2400_10, np.zeros(6))
    assert np.allclose(T[:3, 3], [0.855 + 0.085, 0.0, 1.455], atol=1e-12)
    assert np.allclose(T[:3, 2], [1, 0, 0], atol=1e-12)  # tool pointing forward


@pytest.mark.parametrize("model", ALL, ids=lambda m: m.name)
def test_unreachable_pose_has_no_solution(model):
    T = np.eye(4)
    T[:3, 3] = [5.0, 0.0, 0.5]  # metres away
    sols, ok = kin.ik(model, T[None])
    assert not ok.any() and np.isnan(sols).all()
    res = kin.solve_ik(model, T[None])
    assert not res.reachable.any() and not res.within_limits.any()


def test_ur_pose_inside_the_base_column_is_unreachable():
    # the wrist point on the base axis: the theta_1 equation has no root
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.3 - UR5E.d6_m]
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    _, ok = kin.ik(UR5E, T[None])
    assert not ok.any()


def test_empty_and_bad_shapes():
    q, ok = kin.ik(UR5E, np.zeros((0, 4, 4)))
    assert q.shape == (0, 8, 6) and ok.shape == (0, 8)
    with pytest.raises(ValueError, match="target poses"):
        kin.ik(UR5E, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="joint angles"):
        kin.fk(UR5E, np.zeros(5))
    with pytest.raises(ValueError, match="unknown robot model"):
        get_model("ur99")


def test_independent_ur_fk_and_ik():
    """ur-analytic-ik (a separate implementation, test extra) agrees on FK and on the IK set."""
    uik = pytest.importorskip("ur_analytic_ik")
    for model, ref in ((UR5E, uik.ur5e), (UR10E, uik.ur10e)):
        for q in _rand_q(7, 25):
            T_ref = np.asarray(ref.forward_kinematics(*q))
            assert np.allclose(kin.fk(model, q), T_ref, atol=1e-12)
            sols, ok = kin.ik(model, T_ref[None])
            theirs = np.asarray(ref.inverse_kinematics(T_ref)).reshape(-1, 6)
            mine = sols[0, ok[0]]
            # every one of their solutions is one of ours (modulo 2 pi)
            for s in theirs:
                d = np.abs(np.mod(mine - s + math.pi, 2 * math.pi) - math.pi).max(axis=1)
                assert d.min() < 1e-6


def _skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def _exp_twist(w, p, theta):
    """exp([S] theta) of a revolute screw with unit axis w through point p."""
    W = _skew(w)
    R = np.eye(3) + math.sin(theta) * W + (1 - math.cos(theta)) * W @ W
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (np.eye(3) - R) @ p
    return T


@pytest.mark.parametrize("model", [IRB2400_10, KR6_R700_SIXX], ids=lambda m: m.name)
def test_opw_fk_against_product_of_exponentials(model):
    """A hand-written product-of-exponentials FK from the OPW geometry (arm straight up at theta = 0)."""
    a1, a2, b, c1, c2, c3, c4 = model.a1_m, model.a2_m, model.b_m, model.c1_m, model.c2_m, model.c3_m, model.c4_m
    x, y, z = np.eye(3)
    screws = [
        (z, np.zeros(3)),
        (y, np.array([a1, b, c1])),
        (y, np.array([a1, b, c1 + c2])),
        (z, np.array([a1 + a2, b, 0.0])),
        (y, np.array([a1 + a2, b, c1 + c2 + c3])),
        (z, np.array([a1 + a2, b, 0.0])),
    ]
    M = np.eye(4)
    M[:3, 3] = [a1 + a2, b, c1 + c2 + c3 + c4]
    sign = np.asarray(model.sign_corrections, float)
    off = np.asarray(model.offsets_rad)
    for q in _rand_q(3, 50):
        theta = sign * q - off
        T = np.eye(4)
        for (w, p), th in zip(screws, theta):
            T = T @ _exp_twist(w, p, th)
        T = T @ M
        assert np.allclose(kin.fk(model, q), T, atol=1e-12)


def test_wrap_to_limits_rule():
    q = np.array([[3.5, 0.1, 3.0, -6.0, 0.0, 7.0]])
    qw, ok = kin.wrap_to_limits(UR5E, q)
    assert ok.all()
    # every joint moved by a whole number of turns, into (-pi, pi] (closest to 0 within +-360)
    assert np.allclose(np.mod(qw - q + math.pi, 2 * math.pi) - math.pi, 0)
    assert np.all(np.abs(qw) <= math.pi + 1e-12)
    # an elbow beyond +-180 has no representative inside (-180, 180] other than its wrap
    lo = np.radians([-360, -360, -10, -360, -360, -360])
    hi = np.radians([360, 360, 10, 360, 360, 360])
    _, ok2 = kin.wrap_to_limits(UR5E, np.array([[0, 0, 1.0, 0, 0, 0]]), q_min_rad=lo, q_max_rad=hi)
    assert not ok2.any()
    # a 400 deg wrist (IRB axis 6) keeps the representative nearest 0
    qw3, ok3 = kin.wrap_to_limits(IRB2400_10, np.array([[0, 0, 0, 0, 0, math.radians(350)]]))
    assert ok3.all() and math.isclose(qw3[0, 5], math.radians(-10))


@pytest.mark.parametrize("model", ALL, ids=lambda m: m.name)
def test_manipulability_zero_at_wrist_singularity(model):
    q = np.array([0.3, -1.0, 1.2, 0.4, 0.0, 0.2])
    if model.family == "opw":  # theta_5 = 0 in the geometric convention
        q[4] = model.offsets_rad[4] * model.sign_corrections[4]
    w = kin.manipulability(model, q)
    assert w < 1e-12
    assert kin.is_singular(model, q, threshold=1e-3)
    q[4] += 0.8
    assert kin.manipulability(model, q) > 1e-3


@pytest.mark.parametrize("model", ALL, ids=lambda m: m.name)
def test_jacobian_matches_finite_differences(model):
    q = np.array([0.2, -0.9, 1.1, -0.5, 0.7, 0.3])
    J = kin.jacobian(model, q)
    eps = 1e-7
    T0 = kin.fk(model, q)
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = eps
        T1 = kin.fk(model, q + dq)
        v = (T1[:3, 3] - T0[:3, 3]) / eps
        dR = (T1[:3, :3] - T0[:3, :3]) / eps @ T0[:3, :3].T
        w = np.array([dR[2, 1], dR[0, 2], dR[1, 0]])
        assert np.allclose(J[:3, i], v, atol=1e-5)
        assert np.allclose(J[3:, i], w, atol=1e-5)
