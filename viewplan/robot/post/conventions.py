"""Each controller's joint convention: zero, signs, units and coupling, with sources.

viewplan plans in the joint values of :mod:`viewplan.robot.models` (radians).  A controller
shows and accepts its own values: ``to_controller_deg`` maps the planner's joints to them,
``from_controller_deg`` back.  For UR, ABB and KUKA arms the planner's joints already are the
controller's (the OPW offsets and sign corrections of ``opw_kinematics`` exist to map them),
so only the unit changes.  FANUC's controller couples joints 2 and 3: its J3 is the forearm's
angle against the horizontal, not against the upper arm, so ``J3 = q3 - q2`` where q3 is the
decoupled (serial) angle the planner uses.

References
----------
Universal Robots, "DH parameters for calculations of kinematics and dynamics" (the joint
values of URScript's ``movej`` are the DH angles; PolyScope's default Home is the upright
pose, 0, -90, 0, -90, 0, 0 deg).
ABB, "Product specification IRB 2400" (axis directions and the calibration position, all
axes 0 deg, the forearm horizontal); ROS-Industrial ``abb_irb2400_support`` (joint axes).
KUKA, "KR AGILUS sixx" specification and KSS's default ``$H_POS`` = {A1 0, A2 -90, A3 90,
A4 0, A5 0, A6 0}; ROS-Industrial ``kuka_experimental`` / ``opw_kinematics`` (sign
corrections -1 on A1, A4, A6, the -90 deg offset on A2).
FANUC: ROS-Industrial ``fanuc_m10ia_support`` (joint axes z, y, -y, -x, -y, -x and the
decoupled joint 3 of the ROS description) and ``fanuc_driver``'s ``J23_factor`` (the joint
2/3 coupling compensated between the ROS and the controller's values).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Convention", "CONVENTIONS", "convention_for", "program_convention", "urdf_home_deg", "SLOW_FRACTION"]

#: the one move whose start is unknown (to home) runs at this fraction of the axis limits
SLOW_FRACTION = 0.1


@dataclass(frozen=True)
class Convention:
    """How one model's controller reads joint values.

    Attributes
    ----------
    model : str, the viewplan model name
    vendor : str, "ur", "abb", "kuka" or "fanuc"
    native_format : str, the program format the controller loads
    joint_names : (d,) str, the ROS-Industrial description's joint names (d = 6, or 7 for a redundant URDF arm)
    home_deg : (d,) float, deg, the default home in the controller's convention
    coupled_j23 : bool, FANUC's J3 against the horizontal (``J3 = q3 - q2``)
    zero : str, what the arm looks like with every controller joint at 0
    source : str, where the convention is stated
    """

    model: str
    vendor: str
    native_format: str
    joint_names: tuple[str, ...]
    home_deg: tuple[float, ...]
    coupled_j23: bool
    zero: str
    source: str

    def to_controller_deg(self, q_rad) -> np.ndarray:
        """(..., d) planner joints, rad -> (..., d) the controller's values, deg (a turntable's angle dropped)."""
        q = np.degrees(np.asarray(q_rad, float)[..., : len(self.home_deg)])
        if self.coupled_j23:
            q = q.copy()
            q[..., 2] = q[..., 2] - q[..., 1]
        return q

    def from_controller_deg(self, v_deg) -> np.ndarray:
        """(..., d) the controller's values, deg -> (..., d) planner joints, rad."""
        v = np.asarray(v_deg, float)[..., : len(self.home_deg)].copy()
        if self.coupled_j23:
            v[..., 2] = v[..., 2] + v[..., 1]
        return np.radians(v)

    @property
    def home_rad(self) -> np.ndarray:
        """(d,) the default home in planner joints, rad."""
        return self.from_controller_deg(np.asarray(self.home_deg, float))


_UR_NAMES = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
_UR = dict(vendor="ur", native_format="urscript", joint_names=_UR_NAMES, home_deg=(0.0, -90.0, 0.0, -90.0, 0.0, 0.0),
           coupled_j23=False, zero="arm stretched out horizontally along the base's -x (DH zero)",
           source="Universal Robots DH parameters; PolyScope's default Home (upright)")

CONVENTIONS: dict[str, Convention] = {
    "ur5e": Convention(model="ur5e", **_UR),
    "ur10e": Convention(model="ur10e", **_UR),
    "irb2400_10": Convention(
        model="irb2400_10", vendor="abb", native_format="rapid",
        joint_names=tuple(f"joint_{i}" for i in range(1, 7)), home_deg=(0.0, 0.0, 0.0, 0.0, 30.0, 0.0),
        coupled_j23=False, zero="upper arm vertical, forearm horizontal (ABB's calibration position)",
        source="ABB IRB 2400 product specification; opw_kinematics makeIrb2400_10 (offset -90 deg on axis 3)"),
    "kr6_r700_sixx": Convention(
        model="kr6_r700_sixx", vendor="kuka", native_format="krl",
        joint_names=tuple(f"joint_a{i}" for i in range(1, 7)), home_deg=(0.0, -90.0, 90.0, 0.0, 0.0, 0.0),
        coupled_j23=False, zero="A2 = 0: upper arm horizontal, pointing forward; A1, A4, A6 positive clockwise",
        source="KSS default $H_POS; kuka_experimental / opw_kinematics (signs -1 on A1, A4, A6, A2 offset -90 deg)"),
    "m10ia": Convention(
        model="m10ia", vendor="fanuc", native_format="tp",
        joint_names=tuple(f"joint_{i}" for i in range(1, 7)), home_deg=(0.0, 0.0, 0.0, 0.0, -90.0, 0.0),
        coupled_j23=True, zero="upper arm vertical, forearm horizontal; J3 is measured against the horizontal",
        source="ROS-Industrial fanuc_m10ia_support (axes z, y, -y, -x, -y, -x); fanuc_driver J23_factor"),
}


def urdf_home_deg(q_min_rad, q_max_rad) -> tuple[float, ...]:
    """A URDF arm's default home, deg: its zero configuration, with every joint whose limits leave out 0 at
    the middle of its limits (the Panda's elbow, -176..-4 deg, at -90 deg)."""
    lo, hi = np.degrees(np.asarray(q_min_rad, float)), np.degrees(np.asarray(q_max_rad, float))
    return tuple(float(x) for x in np.where((lo <= 0.0) & (hi >= 0.0), 0.0, np.round((lo + hi) / 2, 6)))


def convention_for(model: str, family: str = "ur", joint_names: tuple[str, ...] | None = None,
                   home_deg: tuple[float, ...] | None = None) -> Convention:
    """The convention of ``model``; ValueError naming the models that have one.

    An arm from its URDF (``model`` "urdf" or "urdf:<name>") takes its family's: UR geometry the
    UR controller's (a UR URDF's joints are the DH angles, its signs and offsets the model's);
    OPW geometry (``family`` "opw") or any other chain of six or seven joints ("chain") the URDF's
    own joint values and ``joint_names``, home ``home_deg`` (default: the URDF's zero; see
    :func:`urdf_home_deg`), ROS 2 as its native program (no vendor's axis conventions are known
    from a URDF: check the controller's zero and directions before writing a vendor's language).
    """
    if model == "urdf" or model.startswith("urdf:"):
        if family in ("opw", "chain"):
            names = tuple(joint_names) if joint_names else tuple(f"joint_{i}" for i in range(1, 7))
            what = "ortho-parallel geometry, checked against its FK" if family == "opw" else "its chain, numerical IK"
            home = tuple(home_deg) if home_deg is not None else (0.0,) * len(names)
            if len(home) != len(names):
                raise ValueError(f"home_deg has {len(home)} joints, the arm {len(names)}")
            return Convention(model=model, vendor="urdf", native_format="ros2", joint_names=names,
                              home_deg=home, coupled_j23=False,
                              zero="the URDF's zero configuration", source=f"the arm's URDF ({what})")
        return Convention(model=model, **{**_UR, "zero": "the URDF's zero configuration",
                                          "source": "the arm's URDF (UR geometry, checked against its FK)"})
    try:
        return CONVENTIONS[model]
    except KeyError:
        raise ValueError(f"no controller convention for robot model {model!r}; known: {sorted(CONVENTIONS)}") from None



def program_convention(program: dict) -> Convention:
    """The convention of a ``robot_program.json`` document's arm (its ``robot`` block: model, family, joint names)."""
    robot = program["robot"]
    return convention_for(robot["model"], robot.get("family", "ur"), tuple(robot.get("joint_names") or ()) or None)
