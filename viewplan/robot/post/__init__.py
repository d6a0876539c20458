"""Post-processors: the planned tour as a program each controller loads.

One interface (:class:`~viewplan.robot.post.base.PostProcessor`, walked by
:func:`~viewplan.robot.post.base.write_program`) and one module per language: URScript (UR),
RAPID (ABB), KRL (KUKA), FANUC TP (ASCII ``.ls``) and a ROS 2
``trajectory_msgs/JointTrajectory`` (YAML).  Joint values are written in each controller's
convention (:mod:`viewplan.robot.post.conventions`).
"""

from __future__ import annotations

from viewplan.robot.post.base import PostOptions, PostProcessor, write_program
from viewplan.robot.post.conventions import CONVENTIONS, SLOW_FRACTION, Convention, convention_for, program_convention
from viewplan.robot.post.fanuc_tp import FanucTPPost
from viewplan.robot.post.krl import KRLPost
from viewplan.robot.post.rapid import RapidPost
from viewplan.robot.post.ros2 import Ros2TrajectoryPost
from viewplan.robot.post.urscript import URScriptPost

__all__ = ["CONVENTIONS", "Convention", "FORMATS", "PostOptions", "PostProcessor", "SLOW_FRACTION", "convention_for",
           "native_format", "write_format", "write_program"]

#: program format -> its writer
FORMATS: dict[str, type[PostProcessor]] = {
    "urscript": URScriptPost,
    "rapid": RapidPost,
    "krl": KRLPost,
    "tp": FanucTPPost,
    "ros2": Ros2TrajectoryPost,
}

#: the formats that only one vendor's controller loads
_VENDOR = {"urscript": "ur", "rapid": "abb", "krl": "kuka", "tp": "fanuc"}
_LABEL = {"urscript": ("URScript", "UR"), "rapid": ("RAPID", "ABB"), "krl": ("KRL", "KUKA"), "tp": ("FANUC TP", "FANUC")}


def native_format(model: str, family: str = "ur") -> str:
    """The program format ``model``'s controller loads ("urscript", "rapid", "krl", "tp"; "ros2" for an
    ortho-parallel arm from its URDF, ``family`` "opw")."""
    return convention_for(model, family).native_format


def write_format(program: dict, fmt: str, options: PostOptions | None = None) -> dict[str, str]:
    """The program in format ``fmt`` as {file name: text}.

    Raises
    ------
    ValueError
        An unknown format, or a vendor's language for another vendor's arm.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown program format {fmt!r}; choose one of {sorted(FORMATS)}")
    conv = program_convention(program)
    if fmt in _VENDOR and _VENDOR[fmt] != conv.vendor:
        raise ValueError(f"{_LABEL[fmt][0]} is for {_LABEL[fmt][1]} arms; this program is for "
                         f"{program['robot']['model']!r} (its native format is {conv.native_format!r}; 'ros2' suits any arm)")
    post = FORMATS[fmt](program, options or PostOptions())
    return write_program(program, post)
