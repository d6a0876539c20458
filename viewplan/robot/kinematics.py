"""Forward and analytic inverse kinematics of the arm models, vectorised over poses.

Conventions: joint angles in radians, lengths in metres, poses 4x4 homogeneous with the
translation in metres.  ``T_base_flange`` is the flange (tool0) frame in the arm's base
frame: the DH base frame for UR arms (the URDF ``base_link`` of Universal Robots is turned
a half turn about z against it), the OPW base frame (z up through axis 1, x towards the
arm at theta_1 = 0) for OPW arms.

IK for ``(n, 4, 4)`` targets returns ``(n, 8, d)`` joint angles (d = ``model.dof``: 6, or 7
for a redundant arm read from its URDF) and an ``(n, 8)`` mask;
branches where the target is out of reach are masked False (their angles are NaN) and
every unmasked branch has been verified by forward kinematics to within
``IK_CHECK_TOL`` (position m, rotation as the Frobenius norm of the difference of the
rotation matrices), so no branch is garbage.

Branch index ``b`` (same meaning for both families): bit 2 = shoulder (UR: sign of the
theta_1 root; OPW: front / back solution), bit 1 = elbow (sign of the elbow root), bit 0 =
wrist (sign of theta_5, "flip").

Joint representatives.  A revolute joint with limits wider than one turn has several
angles for the same pose; :func:`wrap_to_limits` chooses, per joint, the representative
``q + 2 pi k`` inside the limits that is closest to 0 (rule documented here and used
everywhere), and marks the branch ``within_limits = False`` when no representative fits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from viewplan.robot._matrix4 import matmul4_into
from viewplan.robot.models import ChainModel, OPWModel, RobotModel, URModel

__all__ = [
    "IK_BRANCHES",
    "IK_CHECK_TOL",
    "fk",
    "fk_frames",
    "skeleton_points",
    "ik",
    "IKResult",
    "solve_ik",
    "wrap_to_limits",
    "within_limits",
    "jacobian",
    "manipulability",
    "is_singular",
]

#: IK branches per pose, both families
IK_BRANCHES = 8
#: an IK branch is kept only if its FK matches the target to within this (m, and rotation
#: matrix Frobenius norm): guards against round-off at the edge of the workspace
IK_CHECK_TOL = 1e-7
#: acos/asin arguments beyond 1 by less than this are clipped (round-off), beyond it the
#: pose is out of reach
_ACOS_SLACK = 1e-10


def _check_q(q: np.ndarray, dof: int = 6) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (dof,):
        raise ValueError(f"joint angles must have shape (..., {dof}), got {q.shape}")
    return q


def _check_T(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.ndim == 2:
        T = T[None]
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"target poses must have shape (n,4,4), got {T.shape}")
    return T


def _rot_z(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0] = c
    R[..., 0, 1] = -s
    R[..., 1, 0] = s
    R[..., 1, 1] = c
    R[..., 2, 2] = 1.0
    return R


def _rot_y(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0] = c
    R[..., 0, 2] = s
    R[..., 2, 0] = -s
    R[..., 2, 2] = c
    R[..., 1, 1] = 1.0
    return R


def _dh(theta: np.ndarray, d: float, a: float, alpha: float) -> np.ndarray:
    """(..., 4, 4) standard DH transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    T = np.zeros(theta.shape + (4, 4))
    T[..., 0, 0] = ct
    T[..., 0, 1] = -st * ca
    T[..., 0, 2] = st * sa
    T[..., 0, 3] = a * ct
    T[..., 1, 0] = st
    T[..., 1, 1] = ct * ca
    T[..., 1, 2] = -ct * sa
    T[..., 1, 3] = a * st
    T[..., 2, 1] = sa
    T[..., 2, 2] = ca
    T[..., 2, 3] = d
    T[..., 3, 3] = 1.0
    return T


def _inv(T: np.ndarray) -> np.ndarray:
    R = T[..., :3, :3]
    Ti = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    Ti[..., 3, 3] = 1.0
    return Ti


def _frames_in_arm(frames: np.ndarray, T_base_solver, T_solver6_tip) -> np.ndarray:
    """(..., 7, 4, 4) solver frames (DH or OPW, base .. flange) in the arm's base, the last one at the tip.

    ``T_base_solver``, ``T_solver6_tip`` : (4, 4) rows (m) or None (the same frame).
    """
    if T_base_solver is not None:
        frames = np.asarray(T_base_solver) @ frames
    if T_solver6_tip is not None:
        frames[..., 6, :, :] = frames[..., 6, :, :] @ np.asarray(T_solver6_tip)
    return frames


def _pose_in_solver(T_base_tip: np.ndarray, T_base_solver, T_solver6_tip) -> np.ndarray:
    """(n, 4, 4) tip poses in the arm's base -> the solver's flange (frame 6) in the solver's base; inverse of `_frames_in_arm`."""
    T = T_base_tip
    if T_base_solver is not None:
        T = _inv(np.asarray(T_base_solver)) @ T
    if T_solver6_tip is not None:
        T = T @ _inv(np.asarray(T_solver6_tip))
    return T


# ---------------------------------------------------------------------------- FK


@numba.njit(cache=True, nogil=True)
def _dh_chain(q, a, d, ca, sa, out):  # pragma: no cover - compiled
    """out (n, 7, 4, 4) <- the DH frames 0..6 of q (n, 6); the chain product written out."""
    n = q.shape[0]
    for k in range(n):
        T = np.eye(4)
        out[k, 0] = T
        for i in range(6):
            ct = math.cos(q[k, i])
            st = math.sin(q[k, i])
            # A = Rz(q) Tz(d) Tx(a) Rx(alpha)
            A = np.empty((4, 4))
            A[0, 0] = ct
            A[0, 1] = -st * ca[i]
            A[0, 2] = st * sa[i]
            A[0, 3] = a[i] * ct
            A[1, 0] = st
            A[1, 1] = ct * ca[i]
            A[1, 2] = -ct * sa[i]
            A[1, 3] = a[i] * st
            A[2, 0] = 0.0
            A[2, 1] = sa[i]
            A[2, 2] = ca[i]
            A[2, 3] = d[i]
            A[3, 0] = 0.0
            A[3, 1] = 0.0
            A[3, 2] = 0.0
            A[3, 3] = 1.0
            Tn = np.empty((4, 4))
            matmul4_into(T, A, Tn)
            T = Tn
            out[k, i + 1] = T


def _ur_theta(model: URModel, q: np.ndarray) -> np.ndarray:
    """DH angles of joint values (..., 6): ``sign * q + offset``."""
    if model.joint_signs == (1, 1, 1, 1, 1, 1) and not any(model.joint_offsets_rad):
        return q
    return q * np.asarray(model.joint_signs, float) + np.asarray(model.joint_offsets_rad, float)


def _ur_frames(model: URModel, q: np.ndarray) -> np.ndarray:
    a, d, al = model.dh_a_m, model.dh_d_m, model.dh_alpha_rad
    flat = np.ascontiguousarray(_ur_theta(model, q).reshape(-1, 6), dtype=np.float64)
    out = np.empty((flat.shape[0], 7, 4, 4))
    ca, sa = np.cos(al), np.sin(al)
    ca[np.abs(ca) < 1e-15] = 0.0  # cos(pi/2) exactly 0, as in the published DH
    _dh_chain(flat, a, d, ca, sa, out)
    out = _frames_in_arm(out, model.T_base_dh, model.T_dh6_tip)
    return out.reshape(q.shape[:-1] + (7, 4, 4))


def _opw_geometric(model: OPWModel, q: np.ndarray) -> np.ndarray:
    sign = np.asarray(model.sign_corrections, dtype=np.float64)
    off = np.asarray(model.offsets_rad, dtype=np.float64)
    return q * sign - off


def _opw_frames(model: OPWModel, q: np.ndarray) -> np.ndarray:
    """(..., 7, 4, 4): base, then frames at P1 (shoulder), P2 (elbow), P3, C (twice) and flange."""
    th = _opw_geometric(model, q)
    R1 = _rot_z(th[..., 0])
    R12 = R1 @ _rot_y(th[..., 1])
    R0c = R1 @ _rot_y(th[..., 1] + th[..., 2])
    R0e = R0c @ _rot_z(th[..., 3]) @ _rot_y(th[..., 4]) @ _rot_z(th[..., 5])
    p1 = R1 @ np.array([model.a1_m, model.b_m, model.c1_m])
    p2 = p1 + R12[..., :, 2] * model.c2_m
    p3 = p2 + R0c[..., :, 0] * model.a2_m
    c = p3 + R0c[..., :, 2] * model.c3_m
    pe = c + R0e[..., :, 2] * model.c4_m
    R4 = R0c @ _rot_z(th[..., 3])
    R5 = R4 @ _rot_y(th[..., 4])
    frames = np.zeros(q.shape[:-1] + (7, 4, 4))
    frames[..., :, 3, 3] = 1.0
    for k, (R, p) in enumerate(
        [(np.broadcast_to(np.eye(3), R1.shape), np.zeros_like(p1)), (R1, p1), (R12, p2), (R0c, p3), (R4, c), (R5, c), (R0e, pe)]
    ):
        frames[..., k, :3, :3] = R
        frames[..., k, :3, 3] = p
    return _frames_in_arm(frames, model.T_base_opw, model.T_opw6_tip)


def _chain_model_frames(model: ChainModel, q: np.ndarray) -> np.ndarray:
    """(..., d + 1, 4, 4): the base, the child frame of each movable joint but the last, the tip (it moves with the last)."""
    from viewplan.robot.urdf import chain_frames

    F = chain_frames(model.chain, q)  # (..., k + 1, 4, 4) every link of the chain
    movable = np.flatnonzero(np.asarray(model.chain.dof_index) >= 0)
    return F[..., [0, *(movable[: model.dof - 1] + 1), F.shape[-3] - 1], :, :]


def fk_frames(model: RobotModel, q: np.ndarray) -> np.ndarray:
    """Every frame of the chain in the base frame.

    Parameters
    ----------
    model : URModel, OPWModel or ChainModel
    q : (..., d) float, rad (d = ``model.dof``)

    Returns
    -------
    (..., d + 1, 4, 4) float, translations in m.  UR: the DH frames 0..6 (6 = flange).  A chain
    (numerical IK): the base, the child link of each of joints 1..d-1, the tip.  OPW: the
    base, shoulder, elbow, forearm corner, wrist centre (axis 4 frame), wrist centre (axis 5
    frame: it turns with joints 1-5, its z is axis 6), flange.  Frame i moves with joints 1..i.
    """
    q = _check_q(q, model.dof)
    if isinstance(model, URModel):
        return _ur_frames(model, q)
    if isinstance(model, ChainModel):
        return _chain_model_frames(model, q)
    return _opw_frames(model, q)


def fk(model: RobotModel, q: np.ndarray) -> np.ndarray:
    """``T_base_flange`` of joint vectors ``q`` (..., d) rad -> (..., 4, 4), translation in m."""
    return fk_frames(model, q)[..., -1, :, :]


def skeleton_points(model: RobotModel, q: np.ndarray) -> np.ndarray:
    """The points the link capsules join, in the base frame.

    Parameters
    ----------
    q : (..., 6) float, rad

    Returns
    -------
    (..., k, 3) float, m.  UR: k = 7, the DH frame origins O0..O6.  OPW: k = 6, base
    origin, shoulder, elbow, forearm corner, wrist centre, flange.
    """
    frames = fk_frames(model, q)
    pts = frames[..., :3, 3]
    if isinstance(model, OPWModel):
        pts = np.delete(pts, 5, axis=-2)  # wrist centre appears twice
    return pts


# ---------------------------------------------------------------------------- IK


def _safe_acos(x: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ok = ok & (np.abs(x) <= 1.0 + _ACOS_SLACK)
    return np.arccos(np.clip(np.where(ok, x, 0.0), -1.0, 1.0)), ok


def _ur_ik(model: URModel, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = T.shape[0]
    a, d, al = model.dh_a_m, model.dh_d_m, model.dh_alpha_rad
    d4, d6, a2, a3 = model.d4_m, model.d6_m, model.a2_m, model.a3_m
    q = np.full((n, 8, 6), np.nan)
    ok = np.ones((n, 8), bool)
    p05 = T[:, :3, 3] - d6 * T[:, :3, 2]  # (n, 3) wrist point O5
    rxy = np.hypot(p05[:, 0], p05[:, 1])
    psi = np.arctan2(p05[:, 1], p05[:, 0])
    phi, ok1 = _safe_acos(np.where(rxy > 0, d4 / np.maximum(rxy, 1e-300), 2.0), np.ones(n, bool))
    T60 = _inv(T)
    for i1, s1 in enumerate((1.0, -1.0)):
        th1 = psi + s1 * phi + math.pi / 2
        c1, sn1 = np.cos(th1), np.sin(th1)
        arg5 = (T[:, 0, 3] * sn1 - T[:, 1, 3] * c1 - d4) / d6
        acos5, ok5 = _safe_acos(arg5, ok1)
        for i5, s5 in enumerate((1.0, -1.0)):
            th5 = s5 * acos5
            st5 = np.sin(th5)
            wrist_singular = np.abs(st5) < 1e-12
            num = -T60[:, 1, 0] * sn1 + T60[:, 1, 1] * c1
            den = T60[:, 0, 0] * sn1 - T60[:, 0, 1] * c1
            safe = np.where(wrist_singular, 1.0, st5)
            th6 = np.where(wrist_singular, 0.0, np.arctan2(num / safe, den / safe))
            T01 = _dh(th1, d[0], a[0], al[0])
            T45 = _dh(th5, d[4], a[4], al[4])
            T56 = _dh(th6, d[5], a[5], al[5])
            T14 = _inv(T01) @ T @ _inv(T45 @ T56)
            p13 = T14[:, :3, :3] @ np.array([0.0, -d4, 0.0]) + T14[:, :3, 3]
            r13 = np.linalg.norm(p13, axis=1)
            arg3 = (r13**2 - a2**2 - a3**2) / (2.0 * a2 * a3)
            acos3, ok3 = _safe_acos(arg3, ok5)
            for i3, s3 in enumerate((1.0, -1.0)):
                th3 = s3 * acos3
                asin_arg = np.clip(a3 * np.sin(th3) / np.maximum(r13, 1e-300), -1.0, 1.0)
                th2 = -np.arctan2(p13[:, 1], -p13[:, 0]) + np.arcsin(asin_arg)
                T12 = _dh(th2, d[1], a[1], al[1])
                T23 = _dh(th3, d[2], a[2], al[2])
                T34 = _inv(T12 @ T23) @ T14
                th4 = np.arctan2(T34[:, 1, 0], T34[:, 0, 0])
                b = 4 * i1 + 2 * i3 + i5
                q[:, b] = np.stack([th1, th2, th3, th4, th5, th6], axis=1)
                ok[:, b] = ok3
    return q, ok


def _opw_ik(model: OPWModel, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = T.shape[0]
    a1, a2, b, c1, c2, c3, c4 = model.a1_m, model.a2_m, model.b_m, model.c1_m, model.c2_m, model.c3_m, model.c4_m
    sign = np.asarray(model.sign_corrections, dtype=np.float64)
    off = np.asarray(model.offsets_rad, dtype=np.float64)
    R = T[:, :3, :3]
    c = T[:, :3, 3] - c4 * R[:, :, 2]  # (n, 3) wrist centre
    sq = c[:, 0] ** 2 + c[:, 1] ** 2 - b * b
    ok0 = sq >= 0
    rad = np.sqrt(np.maximum(sq, 0.0))
    k = math.hypot(a2, c3)
    psi3 = math.atan2(a2, c3)
    q = np.full((n, 8, 6), np.nan)
    ok = np.ones((n, 8), bool)
    for i1, s1 in enumerate((1.0, -1.0)):
        cx1 = s1 * rad
        th1 = np.arctan2(c[:, 1], c[:, 0]) - np.arctan2(b, cx1)
        xp = cx1 - a1
        zp = c[:, 2] - c1
        cphi = (xp**2 + zp**2 - c2**2 - k**2) / (2.0 * c2 * k)
        acosphi, okp = _safe_acos(cphi, ok0)
        for i3, s3 in enumerate((1.0, -1.0)):
            phi = s3 * acosphi
            th2 = np.arctan2(xp, zp) - np.arctan2(k * np.sin(phi), c2 + k * np.cos(phi))
            th3 = phi - psi3
            R0c = _rot_z(th1) @ _rot_y(th2 + th3)
            Rce = np.swapaxes(R0c, -1, -2) @ R
            s5 = np.hypot(Rce[:, 0, 2], Rce[:, 1, 2])
            th5a = np.arctan2(s5, Rce[:, 2, 2])
            singular = s5 < 1e-12
            th4a = np.where(singular, 0.0, np.arctan2(Rce[:, 1, 2], Rce[:, 0, 2]))
            th6a = np.where(
                singular,
                np.arctan2(Rce[:, 1, 0], Rce[:, 0, 0]),
                np.arctan2(Rce[:, 2, 1], -Rce[:, 2, 0]),
            )
            for i5 in range(2):
                if i5 == 0:
                    th4, th5, th6 = th4a, th5a, th6a
                else:
                    th4, th5, th6 = th4a + math.pi, -th5a, th6a + math.pi
                theta = np.stack([th1, th2, th3, th4, th5, th6], axis=1)
                bidx = 4 * i1 + 2 * i3 + i5
                q[:, bidx] = sign * (theta + off)
                ok[:, bidx] = okp
    return q, ok


def ik(model: RobotModel, T_base_flange: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All IK branches of flange poses, verified by FK: analytic (UR, OPW), or for a `ChainModel`
    the deterministic numerical IK's first 8 distinct solutions from its seeded starts (a redundant
    arm's held joint at the model's ``redundancy_step_deg``).

    Parameters
    ----------
    model : URModel, OPWModel or ChainModel
    T_base_flange : (n, 4, 4) float, translation in m

    Returns
    -------
    q : (n, 8, d) float, rad, wrapped to (-pi, pi]; NaN where not reachable
    reachable : (n, 8) bool
    """
    T = _check_T(T_base_flange)
    if T.shape[0] == 0:
        return np.zeros((0, IK_BRANCHES, model.dof)), np.zeros((0, IK_BRANCHES), bool)
    if isinstance(model, URModel):
        q, ok = _ur_ik(model, _pose_in_solver(T, model.T_base_dh, model.T_dh6_tip))
        q = (q - np.asarray(model.joint_offsets_rad, float)) * np.asarray(model.joint_signs, float)
    elif isinstance(model, ChainModel):
        from viewplan.robot.numeric_ik import ik_numeric

        q, ok = ik_numeric(model.chain, T, seeds=model.ik_seeds, seed=model.ik_seed, iterations=model.ik_iterations,
                           branches=IK_BRANCHES, redundant_joint=model.redundant_joint,
                           redundancy_step_deg=model.redundancy_step_deg)
    else:
        q, ok = _opw_ik(model, _pose_in_solver(T, model.T_base_opw, model.T_opw6_tip))
    q = np.where(ok[..., None], np.mod(q + math.pi, 2 * math.pi) - math.pi, np.nan)
    # verify every branch by FK: never return garbage
    Tq = fk(model, np.where(ok[..., None], q, 0.0))
    pos_err = np.linalg.norm(Tq[..., :3, 3] - T[:, None, :3, 3], axis=-1)
    rot_err = np.linalg.norm(Tq[..., :3, :3] - T[:, None, :3, :3], axis=(-2, -1))
    ok &= (pos_err <= IK_CHECK_TOL) & (rot_err <= IK_CHECK_TOL)
    q[~ok] = np.nan
    return q, ok


def wrap_to_limits(model: RobotModel, q: np.ndarray, *, q_min_rad=None, q_max_rad=None) -> tuple[np.ndarray, np.ndarray]:
    """The representative ``q + 2 pi k`` of every joint that is inside the limits and closest to 0.

    Parameters
    ----------
    q : (..., d) float, rad (NaN allowed: stays NaN, not within)
    q_min_rad, q_max_rad : (d,) float, optional
        Override the model's limits.

    Returns
    -------
    q_wrapped : (..., d) float, rad (the input where no representative fits)
    within : (...,) bool, every joint has a representative inside its limits
    """
    q = _check_q(q, model.dof)
    lo = np.asarray(model.q_min_rad if q_min_rad is None else q_min_rad, dtype=np.float64)
    hi = np.asarray(model.q_max_rad if q_max_rad is None else q_max_rad, dtype=np.float64)
    base = np.mod(q + math.pi, 2 * math.pi) - math.pi
    cands = base[..., None] + 2 * math.pi * np.array([-1.0, 0.0, 1.0])  # (..., d, 3)
    inside = (cands >= lo[:, None] - 1e-12) & (cands <= hi[:, None] + 1e-12)
    score = np.where(inside, np.abs(cands), np.inf)
    pick = np.argmin(score, axis=-1)
    chosen = np.take_along_axis(cands, pick[..., None], axis=-1)[..., 0]
    joint_ok = np.isfinite(np.take_along_axis(score, pick[..., None], axis=-1)[..., 0])
    within = np.all(joint_ok, axis=-1)
    return np.where(joint_ok, chosen, q), within


def within_limits(model: RobotModel, q: np.ndarray, *, q_min_rad=None, q_max_rad=None) -> np.ndarray:
    """(..., d) rad -> (...,) bool: every joint inside its limits as given (no wrapping)."""
    q = _check_q(q, model.dof)
    lo = np.asarray(model.q_min_rad if q_min_rad is None else q_min_rad)
    hi = np.asarray(model.q_max_rad if q_max_rad is None else q_max_rad)
    return np.all((q >= lo - 1e-12) & (q <= hi + 1e-12), axis=-1)


@dataclass(frozen=True)
class IKResult:
    """IK of ``n`` poses: ``q`` (n, 8, d) rad wrapped to the limits, ``reachable`` (n, 8), ``within_limits`` (n, 8)."""

    q: np.ndarray
    reachable: np.ndarray
    within_limits: np.ndarray


def solve_ik(model: RobotModel, T_base_flange: np.ndarray, *, q_min_rad=None, q_max_rad=None) -> IKResult:
    """:func:`ik` followed by :func:`wrap_to_limits` (the rule: representative closest to 0)."""
    q, reachable = ik(model, T_base_flange)
    qw, within = wrap_to_limits(model, np.where(reachable[..., None], q, 0.0), q_min_rad=q_min_rad, q_max_rad=q_max_rad)
    qw = np.where(reachable[..., None], qw, np.nan)
    return IKResult(q=qw, reachable=reachable, within_limits=within & reachable)


# ---------------------------------------------------------------------------- Jacobian


def jacobian(model: RobotModel, q: np.ndarray) -> np.ndarray:
    """Geometric Jacobian of the flange in the base frame.

    Parameters
    ----------
    q : (..., d) float, rad

    Returns
    -------
    (..., 6, d) float: rows 0-2 linear velocity (m/s per rad/s), rows 3-5 angular.
    """
    if isinstance(model, ChainModel):
        from viewplan.robot.urdf import chain_jacobian

        return chain_jacobian(model.chain, _check_q(q, model.dof))
    frames = fk_frames(model, q)
    pe = frames[..., -1, :3, 3]
    if isinstance(model, URModel):
        axes = frames[..., :6, :3, 2] * np.asarray(model.joint_signs, float)[:, None]  # joint i+1 turns about z_i
        origins = frames[..., :6, :3, 3]
    else:
        sign = np.asarray(model.sign_corrections, dtype=np.float64)
        ax = np.stack(
            [
                frames[..., 0, :3, 2],  # axis 1: base z
                frames[..., 1, :3, 1],  # axis 2: y of the turned base
                frames[..., 2, :3, 1],  # axis 3: same direction, at the elbow
                frames[..., 3, :3, 2],  # axis 4: along the forearm
                frames[..., 4, :3, 1],  # axis 5: y after axis 4
                frames[..., 5, :3, 2],  # axis 6: z of the axis-5 frame (the tip may be turned against it)
            ],
            axis=-2,
        )
        axes = ax * sign[:, None]
        origins = np.stack(
            [frames[..., 0, :3, 3], frames[..., 1, :3, 3], frames[..., 2, :3, 3], frames[..., 4, :3, 3], frames[..., 4, :3, 3], frames[..., 4, :3, 3]],
            axis=-2,
        )
    lin = np.cross(axes, pe[..., None, :] - origins)
    J = np.concatenate([lin, axes], axis=-1)  # (..., 6 joints, 6)
    return np.swapaxes(J, -1, -2)


def manipulability(model: RobotModel, q: np.ndarray) -> np.ndarray:
    """Yoshikawa's measure sqrt(det(J J^T)) (= |det J| for six joints) with the linear rows divided by ``model.reach_m``.

    Dimensionless (so one threshold serves arms of any size).  (..., d) rad -> (...,) float.
    """
    J = jacobian(model, q).copy()
    J[..., :3, :] /= model.reach_m
    if J.shape[-1] == 6:
        return np.abs(np.linalg.det(J))
    return np.sqrt(np.maximum(np.linalg.det(J @ np.swapaxes(J, -1, -2)), 0.0))


def is_singular(model: RobotModel, q: np.ndarray, *, threshold: float) -> np.ndarray:
    """(..., d) rad -> (...,) bool: :func:`manipulability` below ``threshold``."""
    return manipulability(model, q) < threshold
