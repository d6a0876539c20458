"""A URDF of an ortho-parallel arm, written from its OPW parameters.

For an arm whose vendor publishes no description at hand, and for tests of the URDF
reader's OPW detection: the chain of a built-in :class:`~viewplan.robot.models.OPWModel`
(``base_link``, ``link_1`` .. ``link_6``, ``tool0`` on the flange) with the model's joint
limits and speeds, each joint's URDF value being the model's joint value (its offsets and
sign corrections are written into the joints' axes and the zero configuration), and a
cylinder of collision geometry along each link (a stand-in for the real link's mesh).
Every link frame is parallel to the base frame at the zero configuration.
"""

from __future__ import annotations

import numpy as np

from viewplan.robot.models import OPWModel

__all__ = ["opw_urdf_text", "LINK_RADIUS_M"]

#: radius of the cylinder of collision geometry along each link, m
LINK_RADIUS_M = 0.05


def _xyz(v) -> str:
    return " ".join(f"{float(x):.17g}" for x in v)


def _rpy(R: np.ndarray) -> str:
    """URDF roll, pitch, yaw (fixed axes x, y, z) of a rotation matrix."""
    import warnings

    from scipy.spatial.transform import Rotation

    with warnings.catch_warnings():  # at a gimbal lock any of the equivalent triples is exact
        warnings.simplefilter("ignore", UserWarning)
        return _xyz(Rotation.from_matrix(R).as_euler("xyz"))


def _cylinder(a: np.ndarray, b: np.ndarray) -> str:
    """A collision cylinder from ``a`` to ``b`` (link frame, m), or a sphere where they coincide."""
    d = b - a
    length = float(np.linalg.norm(d))
    if length < 1e-6:
        return f'<collision><origin xyz="{_xyz(a)}"/><geometry><sphere radius="{LINK_RADIUS_M}"/></geometry></collision>'
    z = d / length
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    return (f'<collision><origin xyz="{_xyz((a + b) / 2)}" rpy="{_rpy(R)}"/><geometry>'
            f'<cylinder radius="{LINK_RADIUS_M}" length="{length:.17g}"/></geometry></collision>')


def opw_urdf_text(model: OPWModel, *, name: str | None = None) -> str:
    """The URDF text of ``model``'s chain (see the module).

    Parameters
    ----------
    model : a built-in OPW model (no ``T_base_opw`` or ``T_opw6_tip``)
    name : the robot's name in the file (default: the model's)

    Returns
    -------
    str : the URDF document; its chain ``base_link`` -> ``tool0`` has the model's forward
        kinematics, lengths in m
    """
    from viewplan.robot import kinematics as kin

    if model.T_base_opw is not None or model.T_opw6_tip is not None:
        raise ValueError("opw_urdf_text writes a built-in OPW model (no base or tip transforms)")
    F = kin.fk_frames(model, np.zeros(6))  # (7, 4, 4) m: base, shoulder, elbow, corner, wrist (axes 4, 5), flange
    sign = np.asarray(model.sign_corrections, float)
    axis = [F[0, :3, 2], F[1, :3, 1], F[2, :3, 1], F[3, :3, 2], F[4, :3, 1], F[5, :3, 2]]
    point = [F[0, :3, 3], F[1, :3, 3], F[2, :3, 3], F[3, :3, 3], F[4, :3, 3], F[5, :3, 3]]
    ends = point[1:] + [F[6, :3, 3]]
    links = ["base_link"] + [f"link_{i}" for i in range(1, 7)]
    out = [f'<?xml version="1.0"?>\n<robot name="{name or model.name}">',
           f'  <link name="base_link">{_cylinder(np.zeros(3), np.array([0.0, 0.0, 0.1]))}</link>']
    for i in range(6):
        here = point[i] - (point[i - 1] if i else np.zeros(3))
        out.append(f'  <link name="{links[i + 1]}">{_cylinder(np.zeros(3), ends[i] - point[i])}</link>')
        out.append(
            f'  <joint name="joint_{i + 1}" type="revolute"><parent link="{links[i]}"/><child link="{links[i + 1]}"/>'
            f'<origin xyz="{_xyz(here)}" rpy="0 0 0"/><axis xyz="{_xyz(sign[i] * axis[i])}"/>'
            f'<limit lower="{model.q_min_rad[i]:.17g}" upper="{model.q_max_rad[i]:.17g}" '
            f'velocity="{model.qd_max_rad_s[i]:.17g}" effort="100"/></joint>')
    out.append('  <link name="tool0"/>')
    out.append(f'  <joint name="joint_6-tool0" type="fixed"><parent link="link_6"/><child link="tool0"/>'
               f'<origin xyz="{_xyz(F[6, :3, 3] - point[5])}" rpy="{_rpy(F[6, :3, :3])}"/></joint>')
    return "\n".join(out + ["</robot>", ""])
