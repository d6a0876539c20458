"""Frozen robot models: kinematic parameters, joint limits, speeds and link solids.

Two families with analytic inverse kinematics:

* ``URModel``: Universal Robots e-series from the published standard DH parameters
  (``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, alpha = pi/2, 0, 0, pi/2, -pi/2, 0).
* ``OPWModel``: ortho-parallel arms with a spherical wrist in the parameterisation of
  Brandstoetter, Angerer and Hofbaur, "An analytical solution of the inverse kinematics
  problem of industrial serial manipulators with an ortho-parallel basis and a spherical
  wrist", Austrian Robotics Workshop 2014 (parameters a1, a2, b, c1..c4, joint offsets and
  sign corrections, as in the ``opw_kinematics`` package).  The controller's joint value
  q_i and the paper's geometric angle theta_i are related by
  ``theta_i = sign_i * q_i - offset_i`` (the convention of ``opw_kinematics``).

A third, ``ChainModel``, is an arm read from its URDF with neither geometry (a six-axis arm
without a spherical wrist, or a redundant seven-axis arm such as the Panda): the chain's own
forward kinematics and a deterministic numerical IK that samples a redundant arm's
self-motion at a stated step.

A model is immutable (Pinocchio's Model/Data split): functions in
:mod:`viewplan.robot.kinematics` and :mod:`viewplan.robot.collision` take it and joint
arrays.  Lengths of the kinematics are metres (``_m``), as published; the cell around the
arm (:mod:`viewplan.robot.collision`) is in millimetres like the rest of viewplan.

Link solids are capsules: for the OPW arms the segment between two skeleton points (see
:func:`viewplan.robot.kinematics.skeleton_points`) with a stated radius, simplified envelopes
chosen to contain the real links' tubes (no real link geometry of these arms is at hand to
check them); for the UR arms, segments fixed in the DH frames, fitted to the real links'
collision meshes (see ``_UR5_CB3_ENVELOPES_MM``).  ``self_collision_pairs`` lists the capsule pairs tested against each other
(adjacent links and pairs that touch by construction are left out); the tool capsule is
index ``len(link_capsules)`` in those pairs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from viewplan.robot.self_collision import LinkMeshes

__all__ = [
    "Capsule",
    "URModel",
    "OPWModel",
    "ChainModel",
    "RobotModel",
    "UR5E",
    "UR10E",
    "IRB2400_10",
    "KR6_R700_SIXX",
    "M10IA",
    "MODELS",
    "get_model",
]

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class Capsule:
    """A link solid: a segment inflated by ``radius_m``.

    Either between skeleton points ``a`` and ``b`` (``frame`` = -1, the built-in models), or
    fixed in a chain frame: ends ``a_local_m`` and ``b_local_m`` (3,) in frame ``frame`` of
    :func:`viewplan.robot.kinematics.fk_frames` (envelopes fitted to a link's mesh).
    """

    name: str
    a: int
    b: int
    radius_m: float
    frame: int = -1
    a_local_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    b_local_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, eq=False, kw_only=True)
class _ArmModel:
    """What every arm model holds besides its kinematics: limits and link solids (keyword-only).

    Attributes
    ----------
    q_min_rad, q_max_rad : (d,) tuple of float
        Joint limits, rad.
    qd_max_rad_s, qdd_max_rad_s2 : (d,) tuple of float
        Joint speed (rad/s) and acceleration (rad/s^2) limits.
    link_capsules : tuple of Capsule
    self_collision_pairs : tuple of (int, int)
        Capsule index pairs tested for self-collision (tool capsule = ``len(link_capsules)``).
    link_meshes : LinkMeshes or None
        The links' collision meshes (an arm from its URDF), the narrow phase of the link pairs.
    """

    q_min_rad: tuple[float, ...]
    q_max_rad: tuple[float, ...]
    qd_max_rad_s: tuple[float, ...]
    qdd_max_rad_s2: tuple[float, ...]
    link_capsules: tuple[Capsule, ...]
    self_collision_pairs: tuple[tuple[int, int], ...]
    #: an arm from its URDF: its links' collision meshes, which decide the checked link pairs whose
    #: capsules overlap (:mod:`viewplan.robot.self_collision`); None: the capsules decide
    link_meshes: LinkMeshes | None = None


@dataclass(frozen=True)
class URModel(_ArmModel):
    """A Universal Robots arm from its standard DH parameters (metres, radians).

    Attributes
    ----------
    name : str
    d1_m, a2_m, a3_m, d4_m, d5_m, d6_m : float
        The non-zero DH parameters (a2, a3 negative as published).
    q_min_rad, q_max_rad : (6,) tuple of float
        Joint limits.
    qd_max_rad_s, qdd_max_rad_s2 : (6,) tuple of float
        Joint speed and acceleration limits.
    link_capsules : tuple of Capsule
        Over the skeleton points O0 (base) .. O6 (flange) of the DH frames.
    self_collision_pairs : tuple of (int, int)
        Capsule index pairs tested for self-collision (tool capsule = index 6).
    """

    name: str
    d1_m: float
    a2_m: float
    a3_m: float
    d4_m: float
    d5_m: float
    d6_m: float
    family: str = field(default="ur", init=False)
    #: (6,) ``theta_dh = sign * q + offset``: the URDF's joint values against the DH angles
    joint_signs: tuple[int, ...] = (1, 1, 1, 1, 1, 1)
    joint_offsets_rad: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    #: (4, 4) rows, m: the DH base frame in the arm's base frame (None: the same frame)
    T_base_dh: tuple[tuple[float, ...], ...] | None = None
    #: (4, 4) rows, m: the tip (tool flange) in the DH frame 6 (None: the same frame)
    T_dh6_tip: tuple[tuple[float, ...], ...] | None = None
    #: where the model came from: '' for a built-in model, else the URDF path and hash
    source: str = ""

    @property
    def dh_a_m(self) -> np.ndarray:
        """(6,) DH a, m."""
        return np.array([0.0, self.a2_m, self.a3_m, 0.0, 0.0, 0.0])

    @property
    def dh_d_m(self) -> np.ndarray:
        """(6,) DH d, m."""
        return np.array([self.d1_m, 0.0, 0.0, self.d4_m, self.d5_m, self.d6_m])

    @property
    def dh_alpha_rad(self) -> np.ndarray:
        """(6,) DH alpha, rad."""
        return np.array([math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0])

    #: the arm's joints
    dof = 6

    @property
    def reach_m(self) -> float:
        """Characteristic length (m): |a2| + |a3|, used to normalise manipulability."""
        return abs(self.a2_m) + abs(self.a3_m)


@dataclass(frozen=True)
class OPWModel(_ArmModel):
    """An ortho-parallel arm with a spherical wrist (Brandstoetter et al. 2014), metres, radians.

    Attributes
    ----------
    name : str
    a1_m, a2_m, b_m, c1_m, c2_m, c3_m, c4_m : float
        The seven OPW parameters.
    offsets_rad : (6,) tuple of float
    sign_corrections : (6,) tuple of int
        ``theta_geometric = sign * q - offset``.
    q_min_rad, q_max_rad, qd_max_rad_s, qdd_max_rad_s2 : (6,) tuple of float
    link_capsules, self_collision_pairs
        Over the skeleton points P0 base, P1 shoulder (axis 2), P2 elbow (axis 3),
        P3 forearm corner, P4 wrist centre, P5 flange; tool capsule = index 5 (or, for an
        arm from its URDF, fixed in the frames of :func:`viewplan.robot.kinematics.fk_frames`).
    T_base_opw, T_opw6_tip : (4, 4) rows or None
        An arm from its URDF: the OPW frames in the URDF's base and tip links (m).
    joint_names, source : the URDF's joint names and file (empty for a built-in model)
    """

    name: str
    a1_m: float
    a2_m: float
    b_m: float
    c1_m: float
    c2_m: float
    c3_m: float
    c4_m: float
    offsets_rad: tuple[float, ...]
    sign_corrections: tuple[int, ...]
    family: str = field(default="opw", init=False)
    #: (4, 4) rows, m: the OPW base frame (axis 1 along z) in the arm's base frame (None: the same frame)
    T_base_opw: tuple[tuple[float, ...], ...] | None = None
    #: (4, 4) rows, m: the tip (tool flange) in the OPW flange frame (None: the same frame)
    T_opw6_tip: tuple[tuple[float, ...], ...] | None = None
    #: (6,) the URDF's joint names of an arm read from its URDF ('' for a built-in model)
    joint_names: tuple[str, ...] = ()
    #: where the model came from: '' for a built-in model, else the URDF path and hash
    source: str = ""

    #: the arm's joints
    dof = 6

    @property
    def reach_m(self) -> float:
        """Characteristic length (m): c2 + sqrt(a2^2 + c3^2)."""
        return self.c2_m + math.hypot(self.a2_m, self.c3_m)


@dataclass(frozen=True, eq=False)
class ChainModel(_ArmModel):
    """An arm from its URDF with neither UR nor OPW geometry (6 or 7 revolute joints): the chain's own FK, numerical IK.

    Attributes
    ----------
    name : str
    chain : viewplan.robot.urdf.UrdfChain, the serial chain (metres, radians)
    q_min_rad, q_max_rad, qd_max_rad_s, qdd_max_rad_s2 : (d,) tuple of float, d = 6 or 7 joints
    link_capsules, self_collision_pairs : as for the other models (capsules fixed in the frames of
        :func:`viewplan.robot.kinematics.fk_frames`: the base, the child link of each movable joint
        but the last, the tip)
    joint_names, source : the URDF's joint names and file
    ik_seeds, ik_iterations, ik_seed : the numerical IK's starts, its damped-least-squares steps from
        each (a fixed work limit) and its random seed (:func:`viewplan.robot.numeric_ik.ik_numeric`)
    redundant_joint, redundancy_step_deg : a seven-axis arm's IK holds this joint (0-based) at values
        this far apart across its limits and solves the other six (``robot.redundancy_step_deg``)
    """

    name: str
    chain: object
    family: str = field(default="chain", init=False)
    joint_names: tuple[str, ...] = ()
    source: str = ""
    ik_seeds: int = 32
    ik_iterations: int = 60
    ik_seed: int = 0
    redundant_joint: int = 2
    redundancy_step_deg: float = 30.0

    @property
    def dof(self) -> int:
        """The arm's joints (6 or 7)."""
        return len(self.q_min_rad)

    @property
    def reach_m(self) -> float:
        """Characteristic length (m): the length of the polyline through the joint origins and the tip at zero."""
        from viewplan.robot.urdf import chain_frames

        F = chain_frames(self.chain, np.zeros(self.dof))
        pts = F[:, :3, 3]
        return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))


RobotModel = URModel | OPWModel | ChainModel


def _deg(*values: float) -> tuple[float, ...]:
    return tuple(float(v) * _DEG for v in values)


def _ur_link_capsules(d1_m: float, a2_m: float, a3_m: float, table: tuple) -> tuple[Capsule, ...]:
    """Capsules fixed in the DH frames, from envelopes of the real links' collision meshes.

    ``table`` rows: (name, frame, a (3,) mm, b (3,) mm, radius mm), ends in DH frame ``frame``
    (frame 2's x runs from axis 3 back to axis 2, a2 < 0; the z offsets are the real links'
    offsets along the parallel axes, which the DH skeleton does not have).  A first capsule,
    the base column, runs up axis 1 from the base to the shoulder (d1) with radius
    ``_UR_COLUMN_RADIUS_M``: the e-series base is taller than the CB3's.  Lengths along a link are
    the model's own (``-a2``, ``-a3``); the offsets and radii are those of the nearest real
    link geometry at hand (see the model's comment).
    """
    caps = [Capsule("base_column", -1, -1, _UR_COLUMN_RADIUS_M, frame=0, a_local_m=(0.0, 0.0, 0.0), b_local_m=(0.0, 0.0, d1_m))]
    for name, frame, a, b, r in table:
        a = [v / 1000.0 for v in a]
        b = [v / 1000.0 for v in b]
        if frame == 2:  # along the upper arm: from axis 2 (x = -a2) to axis 3 (x = 0)
            a[0], b[0] = -a2_m + 0.002, -0.002
        if frame == 3:  # along the forearm: from axis 3 (x = -a3) to axis 4 (x = 0)
            a[0], b[0] = -a3_m + 0.004, -0.004
        caps.append(Capsule(name, -1, -1, r / 1000.0, frame=frame, a_local_m=tuple(a), b_local_m=tuple(b)))
    return tuple(caps)


#: the UR5 (CB3) links' collision meshes of example-robot-data 6.0.0, each link's envelope
#: (every vertex inside, viewplan.robot.envelopes) in its DH frame, ends rounded to 1 mm and
#: radius rounded up plus 1 mm (so the rounding keeps every vertex inside)
_UR5_CB3_ENVELOPES_MM = (
    ("base", 0, (0, 36, 9), (0, -2, 9), 76),
    ("shoulder", 1, (0, 1, 7), (1, -8, 6), 88),
    ("upper_arm", 2, (425, 0, 138), (0, 0, 138), 90),
    ("forearm", 3, (388, 0, 42), (-3, -1, 6), 71),
    ("wrist1", 4, (0, -3, -8), (0, -3, 8), 58),
    ("wrist2", 5, (0, 3, -9), (0, 3, 9), 58),
    ("wrist3", 6, (0, 0, -18), (0, -2, -18), 43),
)
#: the same for the UR10 (CB3)
_UR10_CB3_ENVELOPES_MM = (
    ("base", 0, (0, 37, 19), (0, -37, 19), 80),
    ("shoulder", 1, (0, 3, 9), (0, -16, 4), 109),
    ("upper_arm", 2, (612, 0, 175), (0, 0, 175), 117),
    ("forearm", 3, (581, 0, 49), (12, 1, 43), 90),
    ("wrist1", 4, (0, -5, -1), (0, -4, 16), 68),
    ("wrist2", 5, (0, 3, 16), (0, 5, -1), 68),
    ("wrist3", 6, (0, -1, -15), (0, -1, -15), 49),
)
#: radius of the base column (m), the e-series base drum (149 mm across)
_UR_COLUMN_RADIUS_M = 0.075
#: capsule pairs two or more joints apart and clear of each other at q = 0 (the rule of
#: viewplan.robot.urdf_model, the same for both arms); 8 = the camera body, against every link up
#: to wrist 1 (wrists 2 and 3 hold it)
_UR_LINK_PAIRS = ((0, 4), (0, 5), (0, 6), (0, 7), (1, 3), (1, 4), (1, 5), (1, 6), (1, 7), (2, 4), (2, 5), (2, 6), (2, 7), (3, 5),
               (3, 6), (3, 7), (4, 6), (4, 7), (5, 7), (0, 8), (1, 8), (2, 8), (3, 8), (4, 8), (5, 8))

#: UR e-series accelerations chosen here (not published as hard limits): 240 deg/s^2 per joint
#: for the UR5e, 180 deg/s^2 for the UR10e, comfortably below the controller's defaults for
#: movej (a = 1.4 rad/s^2 = 80 deg/s^2 is URScript's default; the teach pendant allows far more)
UR5E = URModel(
    name="ur5e",
    d1_m=0.1625,
    a2_m=-0.425,
    a3_m=-0.3922,
    d4_m=0.1333,
    d5_m=0.0997,
    d6_m=0.0996,
    q_min_rad=_deg(-360, -360, -180, -360, -360, -360),
    q_max_rad=_deg(360, 360, 180, 360, 360, 360),
    qd_max_rad_s=_deg(180, 180, 180, 180, 180, 180),
    qdd_max_rad_s2=_deg(240, 240, 240, 240, 240, 240),
    # Link solids: envelopes of the UR5 (CB3) links' real collision meshes placed in the UR5e's DH
    # frames (no UR5e mesh is at hand; the two share a2 and a3 to 0.5 mm).  Skeleton capsules of
    # radius 65 mm, used before, missed the real upper arm, which runs 138 mm beside the DH
    # skeleton along axis 2: every vertex of the CB3 upper arm lay outside, by up to 141 mm.
    link_capsules=_ur_link_capsules(0.1625, -0.425, -0.3922, _UR5_CB3_ENVELOPES_MM),
    self_collision_pairs=_UR_LINK_PAIRS,
)

UR10E = URModel(
    name="ur10e",
    d1_m=0.1807,
    a2_m=-0.6127,
    a3_m=-0.57155,
    d4_m=0.17415,
    d5_m=0.11985,
    d6_m=0.11655,
    q_min_rad=_deg(-360, -360, -180, -360, -360, -360),
    q_max_rad=_deg(360, 360, 180, 360, 360, 360),
    qd_max_rad_s=_deg(120, 120, 180, 180, 180, 180),
    qdd_max_rad_s2=_deg(180, 180, 180, 180, 180, 180),
    # Link solids: envelopes of the UR10 (CB3) links' real collision meshes in the UR10e's DH frames
    # (as for the UR5e; skeleton capsules of radius 85 mm missed the real upper arm by up to 181 mm).
    link_capsules=_ur_link_capsules(0.1807, -0.6127, -0.57155, _UR10_CB3_ENVELOPES_MM),
    self_collision_pairs=_UR_LINK_PAIRS,
)


def _opw_capsules(r_base: float, r_upper: float, r_fore: float, r_wrist: float) -> tuple[Capsule, ...]:
    return (
        Capsule("base", 0, 1, r_base),
        Capsule("upper_arm", 1, 2, r_upper),
        Capsule("elbow", 2, 3, r_fore),
        Capsule("forearm", 3, 4, r_fore),
        Capsule("wrist", 4, 5, r_wrist),
    )


#: 5 = tool; left out: neighbours, and the upper arm against the forearm (they meet at the
#: elbow, only |a2| from the upper arm's end, closer than their radii by construction)
_OPW_PAIRS = ((0, 2), (0, 3), (0, 4), (0, 5), (1, 4), (1, 5), (2, 5))

#: ABB IRB 2400/10.  Geometry: a1 0.100, a2 -0.135, b 0, c1 0.615, c2 0.705, c3 0.755,
#: c4 0.085 m, offset of joint 3 -pi/2 (``makeIrb2400_10`` in opw_kinematics'
#: ``opw_parameters_examples.h``, matching ABB's product specification: wrist centre at
#: x 855 mm, z 1455 mm at q = 0).  Limits and speeds from ABB's IRB 2400 product
#: specification (axis 1 +-180, axis 2 -100..110, axis 3 -60..65, axis 4 +-200,
#: axis 5 +-120, axis 6 +-400 deg; 150, 150, 150, 360, 360, 450 deg/s).  Accelerations
#: are not published: chosen here as 300 deg/s^2 for axes 1-3 and 600 for the wrist.
IRB2400_10 = OPWModel(
    name="irb2400_10",
    a1_m=0.100,
    a2_m=-0.135,
    b_m=0.0,
    c1_m=0.615,
    c2_m=0.705,
    c3_m=0.755,
    c4_m=0.085,
    offsets_rad=(0.0, 0.0, -math.pi / 2, 0.0, 0.0, 0.0),
    sign_corrections=(1, 1, 1, 1, 1, 1),
    q_min_rad=_deg(-180, -100, -60, -200, -120, -400),
    q_max_rad=_deg(180, 110, 65, 200, 120, 400),
    qd_max_rad_s=_deg(150, 150, 150, 360, 360, 450),
    qdd_max_rad_s2=_deg(300, 300, 300, 600, 600, 600),
    link_capsules=_opw_capsules(0.20, 0.11, 0.09, 0.06),
    self_collision_pairs=_OPW_PAIRS,
)

#: KUKA KR 6 R700 sixx: a1 0.025, a2 -0.035, b 0, c1 0.400, c2 0.315, c3 0.365, c4 0.080 m,
#: offset of joint 2 -pi/2, sign corrections (-1, 1, 1, -1, 1, -1) (the
#: ``opw_kinematics_kr6r700sixx.yaml`` of ROS-Industrial's kuka_experimental / the
#: opw_kinematics test parameters).  Limits and speeds from KUKA's KR AGILUS sixx data
#: sheet (A1 +-170, A2 -190..45, A3 -120..156, A4 +-185, A5 +-120, A6 +-350 deg;
#: 360, 300, 360, 381, 388, 615 deg/s).  Accelerations chosen: 600 deg/s^2 (axes 1-3),
#: 1200 (wrist).
KR6_R700_SIXX = OPWModel(
    name="kr6_r700_sixx",
    a1_m=0.025,
    a2_m=-0.035,
    b_m=0.0,
    c1_m=0.400,
    c2_m=0.315,
    c3_m=0.365,
    c4_m=0.080,
    offsets_rad=(0.0, -math.pi / 2, 0.0, 0.0, 0.0, 0.0),
    sign_corrections=(-1, 1, 1, -1, 1, -1),
    q_min_rad=_deg(-170, -190, -120, -185, -120, -350),
    q_max_rad=_deg(170, 45, 156, 185, 120, 350),
    qd_max_rad_s=_deg(360, 300, 360, 381, 388, 615),
    qdd_max_rad_s2=_deg(600, 600, 600, 1200, 1200, 1200),
    link_capsules=_opw_capsules(0.11, 0.07, 0.06, 0.045),
    self_collision_pairs=_OPW_PAIRS,
)

#: FANUC M-10iA: a1 0.150, a2 -0.200, b 0, c1 0.450, c2 0.600, c3 0.640, c4 0.100 m, offset
#: of joint 3 -pi/2, sign corrections (1, 1, -1, -1, -1, -1), read off ROS-Industrial's
#: ``fanuc_m10ia_support/urdf/m10ia_macro.xacro`` (joint origins and axes z, y, -y, -x, -y,
#: -x).  Joint 3 here is the decoupled (serial) angle of that description; the controller's
#: J3 is against the horizontal, ``J3 = q3 - q2`` (see :mod:`viewplan.robot.post.conventions`).
#: Limits and speeds are that description's (J1 +-180, J2 -90..160, decoupled J3 -180..264,
#: J4 +-190, J5 +-190, J6 +-360 deg; 210, 190, 210, 400, 400, 600 deg/s); FANUC's own data
#: sheet was not at hand to check them, and the controller's J2/J3 interference limit is not
#: modelled.  Accelerations chosen: 400 deg/s^2 (axes 1-3), 800 (wrist).
M10IA = OPWModel(
    name="m10ia",
    a1_m=0.150,
    a2_m=-0.200,
    b_m=0.0,
    c1_m=0.450,
    c2_m=0.600,
    c3_m=0.640,
    c4_m=0.100,
    offsets_rad=(0.0, 0.0, -math.pi / 2, 0.0, 0.0, 0.0),
    sign_corrections=(1, 1, -1, -1, -1, -1),
    q_min_rad=_deg(-180, -90, -180, -190, -190, -360),
    q_max_rad=_deg(180, 160, 264, 190, 190, 360),
    qd_max_rad_s=_deg(210, 190, 210, 400, 400, 600),
    qdd_max_rad_s2=_deg(400, 400, 400, 800, 800, 800),
    link_capsules=_opw_capsules(0.16, 0.09, 0.07, 0.05),
    self_collision_pairs=_OPW_PAIRS,
)

#: every model by name
MODELS: dict[str, RobotModel] = {m.name: m for m in (UR5E, UR10E, IRB2400_10, KR6_R700_SIXX, M10IA)}


def get_model(name: str) -> RobotModel:
    """The model called ``name`` (see ``MODELS``); ValueError naming the choices otherwise."""
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(f"unknown robot model {name!r}; choose one of {sorted(MODELS)}") from None
