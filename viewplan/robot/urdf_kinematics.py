"""Inverse kinematics for an arm read from its URDF: analytic where the geometry allows, else numerical.

Analytic (UR geometry).  A six-revolute chain whose axes at the zero configuration are
those of a Universal Robots arm (axis 1 perpendicular to and meeting axis 2; axes 2, 3, 4
parallel; axis 5 perpendicular to and meeting axis 4; axis 6 perpendicular to and meeting
axis 5) is turned into a :class:`~viewplan.robot.models.URModel`: its DH frames are built
from the axis lines (Denavit-Hartenberg, with the published UR sign pattern: alpha = pi/2,
0, 0, pi/2, -pi/2, 0; a2, a3 < 0; d1, d4, d5, d6 >= 0), the URDF joint values tied to the
DH angles by a sign and an offset per joint, and the base and tip links tied to the DH
base and flange by fixed transforms.  The model is accepted only if its forward kinematics
equals the URDF chain's at ``FK_CHECK_CONFIGURATIONS`` seeded random configurations to
``FK_CHECK_TOL_MM``; otherwise :class:`~viewplan.robot.urdf.UrdfError` says by how much
they differ.

Numerical (any chain): :func:`viewplan.robot.numeric_ik.ik_numeric`, re-exported here.
"""

from __future__ import annotations

import math

import numpy as np

from viewplan.robot.models import Capsule, OPWModel, URModel
from viewplan.robot.numeric_ik import ik_numeric
from viewplan.robot.urdf import UrdfChain, UrdfError, chain_fk, chain_frames, joint_axes_at

__all__ = [
    "FK_CHECK_CONFIGURATIONS",
    "FK_CHECK_TOL_MM",
    "detect_ur",
    "ur_model_from_chain",
    "detect_opw",
    "opw_model_from_chain",
    "fk_difference_mm",
    "ik_numeric",
]

#: configurations at which an extracted analytic model must reproduce the URDF chain
FK_CHECK_CONFIGURATIONS = 1000
#: largest position difference (mm) accepted there; rotations to the same relative figure
FK_CHECK_TOL_MM = 1e-6
#: geometric tests of the axis pattern (unit vectors, m)
_AXIS_TOL = 1e-7


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _closest_points(p1, w1, p2, w2) -> tuple[np.ndarray, np.ndarray, float]:
    """Closest points of two non-parallel lines and their distance (m)."""
    n = np.cross(w1, w2)
    nn = float(n @ n)
    r = p2 - p1
    t1 = float(np.cross(r, w2) @ n) / nn
    t2 = float(np.cross(r, w1) @ n) / nn
    c1, c2 = p1 + t1 * w1, p2 + t2 * w2
    return c1, c2, float(np.linalg.norm(c1 - c2))


def _foot(point, p, w) -> np.ndarray:
    """Foot of the perpendicular from ``point`` onto the line through p along unit w."""
    return p + float((point - p) @ w) * w


def _six_revolute_axes(chain: UrdfChain) -> tuple[str, np.ndarray, np.ndarray]:
    """The joint axes at the zero configuration: ``(why, w, p)``, why '' for six revolute joints.

    w, p : (6, 3) unit axis directions and a point on each axis (m); empty when ``why`` is set.
    """
    if chain.dof != 6 or any(chain.kinds[e] != "revolute" for e in np.flatnonzero(chain.dof_index >= 0)):
        return f"{chain.dof} joints, not six revolute ones", np.zeros((0, 3)), np.zeros((0, 3))
    w, p = joint_axes_at(chain, chain_frames(chain, np.zeros(6)))
    return "", w, p


def _axis_pattern_failure(w: np.ndarray, pattern: tuple[tuple[int, str, int], ...]) -> str:
    """'' when the axes w (6, 3) follow ``pattern``, else one phrase naming the first pair that does not.

    ``pattern`` rows: ``(i, relation, j)``, 1-based axis numbers, relation 'perpendicular' or 'parallel'.
    """
    for i, relation, j in pattern:
        u, v = w[i - 1], w[j - 1]
        if relation == "perpendicular" and not abs(u @ v) < _AXIS_TOL:
            return f"axis {i} is not perpendicular to axis {j}"
        if relation == "parallel" and not np.linalg.norm(np.cross(u, v)) < _AXIS_TOL:
            return f"axes {i} and {j} are not parallel"
    return ""


def detect_ur(chain: UrdfChain) -> str:
    """'' when the chain has UR geometry, else one phrase saying which condition fails."""
    why, w, p = _six_revolute_axes(chain)
    if why:
        return why
    why = _axis_pattern_failure(w, ((1, "perpendicular", 2), (2, "parallel", 3), (3, "parallel", 4),
                                     (4, "perpendicular", 5), (5, "perpendicular", 6)))
    if why:
        return why
    for i, j in ((0, 1), (3, 4), (4, 5)):
        if _closest_points(p[i], w[i], p[j], w[j])[2] > _AXIS_TOL:
            return f"axes {i + 1} and {j + 1} do not meet"
    return ""


def _frame(x: np.ndarray, z: np.ndarray, o: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, o
    return T


def _signed_angle(u: np.ndarray, v: np.ndarray, axis: np.ndarray) -> float:
    return math.atan2(float(np.cross(u, v) @ axis), float(u @ v))


def _ur_dh_frames(w: np.ndarray, p: np.ndarray, tip: np.ndarray, s: np.ndarray) -> tuple[list, list]:
    """DH frames 0..6 at q = 0 from the axes (directions w, points p) and signs s (6,)."""
    z = [s[i] * w[i] for i in range(6)] + [s[5] * w[5]]
    O1 = _closest_points(p[0], w[0], p[1], w[1])[0]
    O0 = _foot(np.zeros(3), p[0], w[0])  # the base origin's foot on axis 1
    O2 = _foot(O1, p[2], w[2])
    O3 = _foot(O2, p[3], w[3])
    O4 = _closest_points(p[3], w[3], p[4], w[4])[0]
    O5 = _closest_points(p[4], w[4], p[5], w[5])[0]
    O6 = _foot(tip[:3, 3], p[5], w[5])
    x1 = _unit(np.cross(z[0], z[1]))
    x2 = _unit(O1 - O2)  # a2 < 0: x points back from axis 3 to axis 2
    x3 = _unit(O2 - O3)
    x4 = _unit(np.cross(z[3], z[4]))
    x5 = _unit(np.cross(z[5], z[4]))  # alpha5 = -pi/2
    xs = [x1, x1, x2, x3, x4, x5, x5]
    Os = [O0, O1, O2, O3, O4, O5, O6]
    return [_frame(xs[i], z[i], Os[i]) for i in range(7)], z


def _ur_parameters(F: list, z: list) -> tuple[dict, list]:
    d = [float((F[i + 1][:3, 3] - F[i][:3, 3]) @ z[i]) for i in range(6)]
    a = [float((F[i + 1][:3, 3] - F[i][:3, 3]) @ F[i + 1][:3, 0]) for i in range(6)]
    offsets = [_signed_angle(F[i][:3, 0], F[i + 1][:3, 0], z[i]) for i in range(6)]
    params = {"d1_m": d[0], "a2_m": a[1], "a3_m": a[2], "d4_m": d[3], "d5_m": d[4], "d6_m": d[5]}
    return params, offsets


def ur_model_from_chain(
    chain: UrdfChain, *, name: str, capsules: tuple[Capsule, ...] = (), pairs: tuple = (), qdd_max_rad_s2=None, seed: int = 0
) -> URModel:
    """The analytic UR model of a chain with UR geometry, checked against the chain's FK.

    Parameters
    ----------
    chain : UrdfChain with :func:`detect_ur` == ''
    name : str, the model's name
    capsules, pairs : link envelopes in the model's frames and the self-collision pairs
    qdd_max_rad_s2 : (6,) float, acceleration limits (a URDF has none)
    seed : int, of the check configurations

    Raises
    ------
    UrdfError
        Not UR geometry, no DH sign pattern fits, or the model's FK differs from the chain's
        by more than ``FK_CHECK_TOL_MM`` (the difference is named).
    """
    why = detect_ur(chain)
    if why:
        raise UrdfError(f"{chain.path}: not UR geometry ({why})")
    frames0 = chain_frames(chain, np.zeros(6))
    w, p = joint_axes_at(chain, frames0)
    tip = frames0[-1]
    model = None
    for bits in range(16):  # signs of axes 1, 2, 5, 6; axes 3 and 4 follow axis 2
        s = np.ones(6)
        s[0], s[1], s[4], s[5] = (-1.0 if bits >> k & 1 else 1.0 for k in range(4))
        s[2] = s[1] * np.sign(w[1] @ w[2])
        s[3] = s[1] * np.sign(w[1] @ w[3])
        F, z = _ur_dh_frames(w, p, tip, s)
        params, offsets = _ur_parameters(F, z)
        if min(params["d1_m"], params["d4_m"], params["d5_m"], params["d6_m"]) < -_AXIS_TOL or max(params["a2_m"], params["a3_m"]) > 0:
            continue
        limits = dict(q_min_rad=tuple(chain.q_min), q_max_rad=tuple(chain.q_max), qd_max_rad_s=tuple(chain.qd_max))
        model = URModel(
            name=name, **params, **limits,
            qdd_max_rad_s2=tuple(qdd_max_rad_s2) if qdd_max_rad_s2 is not None else tuple(np.radians([240.0] * 6)),
            link_capsules=capsules, self_collision_pairs=tuple(pairs),
            joint_signs=tuple(int(v) for v in s), joint_offsets_rad=tuple(offsets),
            T_base_dh=tuple(map(tuple, F[0])), T_dh6_tip=tuple(map(tuple, np.linalg.inv(F[6]) @ tip)),
            source=f"{chain.path} sha256:{chain.sha256[:16]}",
        )
        break
    if model is None:
        raise UrdfError(f"{chain.path}: UR axes, but no DH sign pattern with a2, a3 < 0 and d1, d4, d5, d6 >= 0 fits")
    _check_fk(chain, model, "UR", seed)
    return model


def fk_difference_mm(chain: UrdfChain, model: URModel | OPWModel, *, seed: int = 0, count: int = FK_CHECK_CONFIGURATIONS) -> tuple[float, float]:
    """Largest difference of the two FKs at ``count`` random configurations within the limits.

    Returns ``(position mm, rotation)``: the rotation as the largest Frobenius norm of the
    difference of the rotation matrices (dimensionless; 1e-9 is 1e-6 mm at 1 m).
    """
    from viewplan.robot import kinematics as kin

    rng = np.random.default_rng(seed)
    lo = np.maximum(chain.q_min, -2 * math.pi)
    hi = np.minimum(chain.q_max, 2 * math.pi)
    q = lo + (hi - lo) * rng.random((count, 6))
    A = chain_fk(chain, q)
    B = kin.fk(model, q)
    pos = float(np.max(np.linalg.norm(A[:, :3, 3] - B[:, :3, 3], axis=1))) * 1000.0
    rot = float(np.max(np.linalg.norm(A[:, :3, :3] - B[:, :3, :3], axis=(1, 2))))
    return pos, rot


# ----------------------------------------------------------------------------- OPW


def detect_opw(chain: UrdfChain) -> str:
    """'' when the chain has ortho-parallel geometry with a spherical wrist, else why not (one phrase).

    At the zero configuration: six revolute joints; axis 2 perpendicular to axis 1; axes 2
    and 3 parallel; axis 4 perpendicular to axis 3; axes 4, 5 and 6 meeting in one point (the
    wrist centre), axis 5 perpendicular to axes 4 and 6.  Axis 1 and axis 2 need not meet
    (the OPW offsets a1 and b).
    """
    why, w, p = _six_revolute_axes(chain)
    if why:
        return why
    why = _axis_pattern_failure(w, ((2, "perpendicular", 1), (2, "parallel", 3), (4, "perpendicular", 3),
                                     (5, "perpendicular", 4), (6, "perpendicular", 5)))
    if why:
        return why
    c45, _, d45 = _closest_points(p[3], w[3], p[4], w[4])
    c56, _, d56 = _closest_points(p[4], w[4], p[5], w[5])
    if d45 > _AXIS_TOL or d56 > _AXIS_TOL or np.linalg.norm(c45 - c56) > _AXIS_TOL:
        return "axes 4, 5 and 6 do not meet in one point (no spherical wrist)"
    return ""


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _opw_parameters(w: np.ndarray, p: np.ndarray, tip: np.ndarray, s: np.ndarray) -> dict:
    """The OPW parameters, signs, offsets and end frames of the zero configuration's axes.

    ``w``, ``p`` (6, 3): axis directions and points (base frame, m); ``tip`` (4, 4) the tip
    link at zero; ``s`` (5,) the signs taken for axes 1, 2, 4, 5, 6 (OPW's z0, y0, forearm,
    axis-5 and flange directions against the URDF's axes).
    """
    z0, y0 = s[0] * w[0], s[1] * w[1]
    F0 = _frame(np.cross(y0, z0), z0, _foot(np.zeros(3), p[0], w[0]))
    R0, O = F0[:3, :3], F0[:3, 3]
    local = lambda v: R0.T @ (v - O)  # noqa: E731 - a point in the OPW base frame
    C = local(_closest_points(p[3], w[3], p[4], w[4])[0])  # the wrist centre
    a2_line, a3_line = local(p[1]), local(p[2])
    a1, c1, b = float(a2_line[0]), float(a2_line[2]), float(C[1])
    P1, P2 = np.array([a1, b, c1]), np.array([a3_line[0], b, a3_line[2]])
    c2 = float(np.linalg.norm(P2 - P1))
    phi2 = math.atan2(P2[0] - P1[0], P2[2] - P1[2])
    zc = R0.T @ (s[2] * w[3])
    th23 = math.atan2(zc[0], zc[2])
    xc = np.array([math.cos(th23), 0.0, -math.sin(th23)])
    c3, a2 = float((C - P2) @ zc), float((C - P2) @ xc)
    Rc = _rot_y(th23)
    a5 = Rc.T @ (R0.T @ (s[3] * w[4]))
    th4 = math.atan2(-a5[0], a5[1])
    R4 = Rc @ _rot_z(th4)
    e4 = R4.T @ (R0.T @ (s[4] * w[5]))
    th5 = math.atan2(e4[0], e4[2])
    R0e = R4 @ _rot_y(th5)
    ze = R0e[:, 2]
    c4 = float((local(_foot(tip[:3, 3], p[5], w[5])) - C) @ ze)
    flange = np.eye(4)
    flange[:3, :3], flange[:3, 3] = R0e, C + c4 * ze
    sign3 = 1.0 if w[2] @ y0 > 0 else -1.0
    return {
        "params": {"a1_m": a1, "a2_m": a2, "b_m": b, "c1_m": c1, "c2_m": c2, "c3_m": c3, "c4_m": c4},
        "sign_corrections": tuple(int(v) for v in (s[0], s[1], sign3, s[2], s[3], s[4])),
        "offsets_rad": (0.0, -phi2, -(th23 - phi2), -th4, -th5, 0.0),
        "T_base_opw": F0, "T_opw6_tip": np.linalg.inv(F0 @ flange) @ tip,
    }


def opw_model_from_chain(
    chain: UrdfChain, *, name: str, capsules: tuple[Capsule, ...] = (), pairs: tuple = (), qdd_max_rad_s2=None, seed: int = 0
) -> OPWModel:
    """The analytic OPW model (Brandstoetter et al. 2014) of a chain with OPW geometry, checked against its FK.

    The OPW base frame has z along axis 1 (origin the base origin's foot on it) and y along
    axis 2 at the zero configuration; the URDF's joint values map to the geometric angles by a
    sign and an offset per joint (``theta = sign * q - offset``); the base and tip links are tied
    to the OPW base and flange by fixed transforms.  Of the sign choices (axes 1, 2, 4, 5, 6) the
    first with the most of c4, c3, c1 >= 0 is taken (the form the vendors publish); the model is accepted only if its FK equals the chain's at
    ``FK_CHECK_CONFIGURATIONS`` seeded random configurations to ``FK_CHECK_TOL_MM``.

    Parameters
    ----------
    chain : UrdfChain with :func:`detect_opw` == ''
    name, capsules, pairs, qdd_max_rad_s2, seed : as in :func:`ur_model_from_chain`

    Raises
    ------
    UrdfError
        Not OPW geometry, or the extracted model's FK differs from the chain's (the difference named).
    """
    why = detect_opw(chain)
    if why:
        raise UrdfError(f"{chain.path}: not ortho-parallel geometry ({why})")
    frames0 = chain_frames(chain, np.zeros(6))
    w, p = joint_axes_at(chain, frames0)
    found, best = None, -1
    for bits in range(32):  # every sign choice is the same arm; prefer the published form c1, c3, c4 >= 0
        s = np.array([-1.0 if bits >> k & 1 else 1.0 for k in range(5)])
        trial = _opw_parameters(w, p, frames0[-1], s)
        score = sum(trial["params"][k] >= -_AXIS_TOL for k in ("c4_m", "c3_m", "c1_m"))
        if score > best:
            found, best = trial, score
    model = OPWModel(
        name=name, **found["params"], offsets_rad=found["offsets_rad"], sign_corrections=found["sign_corrections"],
        q_min_rad=tuple(chain.q_min), q_max_rad=tuple(chain.q_max), qd_max_rad_s=tuple(chain.qd_max),
        qdd_max_rad_s2=tuple(qdd_max_rad_s2) if qdd_max_rad_s2 is not None else tuple(np.radians([240.0] * 6)),
        link_capsules=capsules, self_collision_pairs=tuple(pairs),
        T_base_opw=tuple(map(tuple, found["T_base_opw"])), T_opw6_tip=tuple(map(tuple, found["T_opw6_tip"])),
        joint_names=tuple(chain.joint_names), source=f"{chain.path} sha256:{chain.sha256[:16]}",
    )
    _check_fk(chain, model, "OPW", seed)
    return model


def _check_fk(chain: UrdfChain, model, what: str, seed: int) -> None:
    """UrdfError unless ``model``'s FK equals the chain's at the check configurations."""
    pos_mm, rot = fk_difference_mm(chain, model, seed=seed)
    if pos_mm > FK_CHECK_TOL_MM or rot > FK_CHECK_TOL_MM * 1e-3:
        raise UrdfError(
            f"{chain.path}: the extracted {what} model's FK differs from the URDF chain's by {pos_mm:.3g} mm and "
            f"{rot:.3g} (rotation) at {FK_CHECK_CONFIGURATIONS} random configurations (limit {FK_CHECK_TOL_MM} mm)"
        )
