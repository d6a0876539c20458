"""The ``[robot]`` section of the plan configuration and the cell it builds.

``model = "none"`` (default) leaves the plan without a robot.  ``model = "ur5e"`` alone
gives a working cell for parts up to about 0.5 m: the arm's base stands on the table
(table plane z = 0 in the DH base frame), the part's bounding-box bottom centre sits on the
table at x = -450 mm, y = 0 (in front of the arm along the DH -x axis, where its q = 0 pose
points), and the camera looks along the flange's +Z, 100 mm out, with a camera body of
radius 25 mm.  Defaults per model (``default_part_position_mm``): UR5e (-450, 0, 0),
UR10e (-650, 0, 0), ABB IRB 2400/10 (900, 0, 0), KUKA KR6 R700 sixx (450, 0, 0) mm; a part
so long in x that its near edge would come within ``BASE_CLEARANCE_MM`` (100 mm) of the base
capsule is moved out along x until it does not (a 0.5 m part stays at -450 mm on a UR5e).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Literal

import numpy as np
from pydantic import Field, model_validator

from viewplan._strict import MAX_LENGTH_MM, MAX_SECONDS, AngleDeg, Coordinate, JointDeg, StrictSettings

if TYPE_CHECKING:  # the cell's classes are needed to build one, not to read a configuration
    from viewplan.robot.collision import Cell

__all__ = [
    "BoxConfig",
    "TurntableConfig",
    "RobotConfig",
    "DEFAULT_PART_POSITION_MM",
    "BASE_CLEARANCE_MM",
    "pose_from_xyz_rpy",
    "CellObjectConfig",
    "resolve_model",
    "default_part_position_mm",
    "build_objects",
    "check_cell_files",
    "part_placement",
    "build_cell",
]

#: default placement only: the part's near edge stays this far beyond the base capsule (mm),
#: moving a large part away from the arm along x
BASE_CLEARANCE_MM = 100.0

#: bounding-box bottom centre of the part in the base frame (mm), per model
DEFAULT_PART_POSITION_MM = {
    "ur5e": (-450.0, 0.0, 0.0),
    "ur10e": (-650.0, 0.0, 0.0),
    "irb2400_10": (900.0, 0.0, 0.0),
    "kr6_r700_sixx": (450.0, 0.0, 0.0),
    "m10ia": (800.0, 0.0, 0.0),
}


class BoxConfig(StrictSettings):
    """A keep-out box, axis-aligned in the robot's base frame."""

    min_mm: tuple[Coordinate, Coordinate, Coordinate] = Field(description="lowest corner (x, y, z) in the base frame, mm")
    max_mm: tuple[Coordinate, Coordinate, Coordinate] = Field(description="highest corner (x, y, z) in the base frame, mm")
    name: str = Field("box", description="name used in reports")

    @model_validator(mode="after")
    def _ordered(self) -> "BoxConfig":
        if any(lo >= hi for lo, hi in zip(self.min_mm, self.max_mm)):
            raise ValueError(f"keep-out box {self.name!r}: min_mm {self.min_mm} must be below max_mm {self.max_mm} on every axis")
        return self


class TurntableConfig(StrictSettings):
    """A rotary table under the part (optional)."""

    axis: tuple[Coordinate, Coordinate, Coordinate] = Field((0.0, 0.0, 1.0),
                                                            description="rotation axis direction in the base frame (unit-less, normalised)")
    point_mm: tuple[Coordinate, Coordinate, Coordinate] | None = Field(
        None, description="a point on the axis in the base frame, mm (default: the part's bounding-box bottom centre)"
    )
    step_deg: float = Field(45.0, gt=0, le=360, description="spacing of the discrete table angles the reach stage tries, deg")
    min_deg: float = Field(-180.0, ge=-360.0, le=360.0, description="lowest table angle, deg")
    max_deg: float = Field(180.0, ge=-360.0, le=360.0, description="highest table angle, deg")
    speed_deg_s: float = Field(60.0, gt=0, le=36_000.0, description="table speed limit, deg/s")
    accel_deg_s2: float = Field(120.0, gt=0, le=1e7, description="table acceleration limit, deg/s^2")

    @model_validator(mode="after")
    def _range(self) -> "TurntableConfig":
        if self.min_deg > self.max_deg:
            raise ValueError(f"turntable.min_deg ({self.min_deg}) must not exceed turntable.max_deg ({self.max_deg})")
        if math.hypot(*self.axis) < 1e-9:  # hypot: no overflow warning for a huge axis
            raise ValueError("turntable.axis must not be the zero vector")
        return self

    def angles_deg(self) -> tuple[float, ...]:
        """The discrete angles: 0 and every step within the limits, ascending (deg)."""
        k_lo = math.ceil(self.min_deg / self.step_deg - 1e-9)
        k_hi = math.floor(self.max_deg / self.step_deg + 1e-9)
        angles = [k * self.step_deg for k in range(k_lo, k_hi + 1)]
        # a full turn of a table whose limits span 360 deg would repeat an angle
        out: list[float] = []
        for a in angles:
            if not any(abs(((a - b) + 180.0) % 360.0 - 180.0) < 1e-9 for b in out):
                out.append(float(a))
        return tuple(out)


class CellObjectConfig(StrictSettings):
    """One object of the cell (``[[robot.objects]]``): a mesh file placed in a frame."""

    name: str = Field(description="name used in reports and the recording")
    mesh: str = Field(description="mesh file: STL, OBJ, PLY or STEP")
    frame: Literal["base", "part", "flange", "camera"] = Field(
        "part", description="'base': fixed in the cell; 'part': moves with the part in every setup (a fixture, its "
        "clamps); 'flange' or 'camera': moves with the camera (its mount, a ring light)",
    )
    xyz_mm: tuple[Coordinate, Coordinate, Coordinate] = Field((0.0, 0.0, 0.0),
                                                              description="the object's origin in its frame, mm")
    rpy_deg: tuple[AngleDeg, AngleDeg, AngleDeg] = Field((0.0, 0.0, 0.0),
                                                         description="its orientation in its frame, roll-pitch-yaw, deg")
    units: Literal["mm", "m", "in"] = Field("mm", description="length unit of the mesh file (STEP files carry their own)")


class RobotConfig(StrictSettings):
    """The robot cell (``[robot]``): arm, part placement, table, keep-out boxes, tool, turntable, timing."""

    model: Literal["none", "ur5e", "ur10e", "irb2400_10", "kr6_r700_sixx", "m10ia", "urdf"] = Field(
        "none", description="arm model; 'none' plans without a robot (the study's pipeline unchanged); 'urdf': the arm "
        "of robot.urdf (set by giving robot.urdf)"
    )
    urdf: str | None = Field(None, description="the arm's URDF (.urdf or .xacro): its chain, limits and collision meshes")
    base_link: str | None = Field(None, description="URDF: the link the arm's base frame is (default: the tree's root link)")
    tip_link: str = Field("tool0", description="URDF: the flange link the camera is mounted on")
    package_paths: tuple[str, ...] = Field((), description="URDF: folders package:// mesh paths are resolved against "
                                           "(before the URDF's own folder and its parents)")
    objects: tuple[CellObjectConfig, ...] = Field((), description="cell objects from mesh files: fixtures, clamps, "
                                                  "walls, camera mount, ring light")
    part_position_mm: tuple[Coordinate, Coordinate, Coordinate] | None = Field(
        None, description="position of the part's anchor in the base frame, mm (default per model, see DEFAULT_PART_POSITION_MM)"
    )
    part_rpy_deg: tuple[AngleDeg, AngleDeg, AngleDeg] = Field(
        (0.0, 0.0, 0.0), description="rotation of the part about its anchor, roll-pitch-yaw (x, y, z fixed axes), deg"
    )
    part_anchor: Literal["bbox_bottom_center", "origin"] = Field(
        "bbox_bottom_center",
        description="what part_position_mm places: the bottom centre of the part's bounding box (after rotation) or the part frame's origin",
    )
    table_z_mm: Coordinate | None = Field(0.0,
                                          description="height of the table plane in the base frame, mm ('none': no table)")
    keep_out: tuple[BoxConfig, ...] = Field((), description="keep-out boxes in the base frame")
    tool_xyz_mm: tuple[Coordinate, Coordinate, Coordinate] = Field((0.0, 0.0, 100.0),
                                                                   description="camera origin in the flange frame, mm")
    tool_rpy_deg: tuple[AngleDeg, AngleDeg, AngleDeg] = Field(
        (0.0, 0.0, 0.0), description="camera orientation in the flange frame, roll-pitch-yaw, deg (0: camera +Z = flange +Z)"
    )
    camera_body_radius_mm: float = Field(25.0, gt=0, le=MAX_LENGTH_MM,
                                         description="radius of the camera body capsule, mm")
    camera_body_front_offset_mm: float | None = Field(
        None, ge=0, le=MAX_LENGTH_MM,
        description="front end of the camera body behind the optical centre, mm (default: the body radius)"
    )
    clearance_mm: float = Field(0.0, ge=0, le=MAX_LENGTH_MM,
                                description="extra margin added to every link and tool radius, mm")
    sample_spacing_mm: float = Field(10.0, gt=0, le=100, description="spacing of capsule samples for the part distance query, mm")
    joint_limits_deg: tuple[tuple[JointDeg, JointDeg], ...] | None = Field(
        None, description="one (min, max) pair per joint (six, or seven for a seven-axis URDF arm) overriding the model's, deg"
    )
    redundancy_step_deg: float = Field(
        30.0, ge=1.0, le=180.0, description="a seven-axis URDF arm's IK: its third joint is held at values this far "
        "apart across its limits and the other six solved, so the branches sample the self-motion at this step, deg "
        "(smaller: more of the self-motion tried, the reach stage slower)",
    )
    manipulability_min: float = Field(
        1e-3, ge=0, le=1.0,
        description="configurations with a normalised Yoshikawa manipulability below this are singular (dimensionless)"
    )
    motion_resolution_deg: float = Field(1.0, gt=0, le=1.0, description="largest joint step between two checked states of a motion, deg")
    rolls: Literal["auto", "none"] = Field(
        "auto", description="rolls about the optical axis: 'auto' (90 deg steps for a square field of view, else 180), 'none' (0 only)"
    )
    turntable: TurntableConfig | None = Field(None, description="optional turntable under the part")
    dwell_s: float = Field(0.5, ge=0, le=MAX_SECONDS, description="time at each stop for the image, s")
    home_joints_deg: tuple[JointDeg, ...] | None = Field(
        None, description="home: where every program starts (after a slow move from wherever the arm is) and ends, deg, "
        "one value per joint (six, or seven for a seven-axis URDF arm), "
        "in the controller's convention (FANUC: J3 against the horizontal); None: the model's default home (README)"
    )
    closed_tour: bool = Field(True, description="return to the first stop (or home) at the end")
    trigger_line: str = Field("set_standard_digital_out(0, True)", description="URScript line that fires the camera at each stop")
    trigger_reset_line: str = Field(
        "set_standard_digital_out(0, False)", description="URScript line after the dwell (empty: none)"
    )
    program_formats: tuple[Literal["urscript", "rapid", "krl", "tp", "ros2", "json", "csv"], ...] | None = Field(
        None, description="programs written per setup: urscript (UR), rapid (ABB), krl (KUKA), tp (FANUC), ros2 "
        "(a JointTrajectory, any arm), json, csv (None: the model's native program, json and csv; json is always written)",
    )
    trigger_output: int = Field(1, ge=1, le=4096, description="digital output that fires the camera in RAPID, KRL and "
                                "FANUC TP programs ($OUT[n], DO[n])")
    rapid_trigger_signal: str = Field("doCamTrigger", pattern=r"^[A-Za-z][A-Za-z0-9_]{0,31}$",
                                      description="RAPID name of the camera's digital output")
    camera_mass_kg: float = Field(1.0, gt=0, le=100, description="camera and bracket mass for RAPID's tooldata, kg "
                                  "(set your tool's: the controller's load model uses it)")
    krl_points_per_module: int = Field(1000, ge=2, le=100_000, description="most motion points in one KRL module; "
                                       "longer tours are split into modules called from the main one")
    retract_mm: float = Field(60.0, gt=0, le=MAX_LENGTH_MM,
                              description="replanning: retract distance along the camera's -Z, mm")
    planner_seed: int = Field(0, ge=0, le=2**32 - 1, description="seed of the sampling-based replanner (RRT-Connect)")
    planner_iterations: int = Field(3000, ge=1, le=1_000_000, description="RRT-Connect iteration limit per leg")
    alternatives: Literal["tilted", "none"] = Field(
        "tilted",
        description="where no reachable candidate measures a point the plan without the arm measures: 'tilted' tries "
        "poses aimed at it from inside the tilt cone (sampling.tilt_deg), at every standoff inside the depth of view "
        "and every allowed roll, and keeps the first the arm takes; 'none' keeps the reachable candidates only",
    )
    max_setups: int = Field(
        3, ge=1, le=8,
        description="most setups of the part (its resting poses on the table, each its own program); 1: the part as "
        "placed only",
    )
    setup_cost_s: float = Field(
        120.0, ge=0, le=MAX_SECONDS,
        description="cost of each setup beyond the first (re-clamping the part), s; traded against "
        "viewpoints (the first setup's time per stop), never against measured area",
    )
    setup_min_gain_fraction: float = Field(
        0.005, ge=0, lt=1, description="least fraction of the part's area a further setup must add to be used",
    )
    setup_candidates: int = Field(
        8, ge=1, le=64, description="setups offered to the choice (the part as given, its stable resting poses by "
        "probability, then their turns about the table's normal); each costs one reach of the candidates it could add",
    )
    placement: Literal["given", "search"] = Field(
        "given", description="'given': the part where part_position_mm and part_rpy_deg put it; 'search': the planner "
        "searches the table in front of the arm (position and yaw) for the most measured area, then the least cycle time",
    )
    placement_range_mm: float = Field(400.0, gt=0, le=MAX_LENGTH_MM,
                                      description="placement search: side of the square searched about the "
                                      "default placement, mm")
    placement_step_mm: float = Field(100.0, gt=0, le=MAX_LENGTH_MM,
                                     description="placement search: grid step, mm (refined down to a quarter)")
    placement_yaws_deg: tuple[AngleDeg, ...] = Field((0.0, 90.0, 180.0, 270.0), min_length=1,
                                                  description="placement search: yaws tried at every position, deg")
    placement_evaluations: int = Field(24, ge=1, le=1000, description="placement search: most placements evaluated (each "
                                       "one reach of every valid candidate): the search's deterministic work limit")
    alternative_spacing_fraction: float = Field(
        0.1, gt=0, le=1,
        description="spacing of the points that get alternatives, as a fraction of the camera footprint side "
        "(dimensionless; 6.9 mm for the study's camera)",
    )

    @model_validator(mode="before")
    @classmethod
    def _urdf_model(cls, data):
        if isinstance(data, dict) and data.get("urdf") and "model" not in data:
            data = {**data, "model": "urdf"}
        return data

    @model_validator(mode="after")
    def _urdf_given(self) -> "RobotConfig":
        if (self.model == "urdf") != (self.urdf is not None):
            raise ValueError("robot.model = 'urdf' and robot.urdf go together (give the URDF file, or a built-in model)")
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise ValueError(f"robot.objects: names must be unique, got {names}")
        return self

    @model_validator(mode="after")
    def _limits(self) -> "RobotConfig":
        if self.joint_limits_deg is not None:
            if len(self.joint_limits_deg) not in (6, 7) or (len(self.joint_limits_deg) == 7 and self.model != "urdf"):
                raise ValueError(f"robot.joint_limits_deg must list one (min, max) pair per joint (6, or 7 for a "
                                 f"seven-axis URDF arm), got {len(self.joint_limits_deg)}")
            for i, (lo, hi) in enumerate(self.joint_limits_deg):
                if not lo < hi or lo < -540 or hi > 540:
                    raise ValueError(f"robot.joint_limits_deg[{i}] = ({lo}, {hi}): need min < max within -540..540 deg")
        if self.home_joints_deg is not None and (
                len(self.home_joints_deg) not in (6, 7) or (len(self.home_joints_deg) == 7 and self.model != "urdf")):
            raise ValueError(f"robot.home_joints_deg must list one value per joint (6, or 7 for a seven-axis URDF "
                             f"arm), got {len(self.home_joints_deg)}")
        vendor = {"urscript": ("ur5e", "ur10e", "urdf"), "rapid": ("irb2400_10",), "krl": ("kr6_r700_sixx",), "tp": ("m10ia",)}
        for fmt in self.program_formats or ():
            if self.model != "none" and fmt in vendor and self.model not in vendor[fmt]:
                raise ValueError(f"robot.program_formats: {fmt!r} is not a program for {self.model!r} "
                                 f"(its controller loads {', '.join(k for k, v in vendor.items() if self.model in v)}; "
                                 "'ros2', 'json' and 'csv' suit any arm)")
        return self


def pose_from_xyz_rpy(xyz_mm, rpy_deg) -> np.ndarray:
    """(4, 4) pose: translation ``xyz_mm`` and rotation Rz(yaw) Ry(pitch) Rx(roll), angles deg."""
    r, p, y = (math.radians(v) for v in rpy_deg)
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Ry @ Rx
    T[:3, 3] = xyz_mm
    return T


def _root_link(path: str) -> str:
    from viewplan.robot.urdf import root_link

    return root_link(path)


def resolve_model(config: RobotConfig):
    """The arm model of a configuration: a built-in one by name, or the URDF's (cached per file)."""
    if config.model == "none":
        raise ValueError("robot.model is 'none': there is no arm")
    if config.model != "urdf":
        from viewplan.robot.models import get_model

        return get_model(config.model)
    from viewplan.robot.urdf_model import arm_from_urdf

    base = config.base_link or _root_link(config.urdf)
    return arm_from_urdf(config.urdf, base, config.tip_link, package_paths=config.package_paths,
                         redundancy_step_deg=config.redundancy_step_deg).model


def default_part_position_mm(config: RobotConfig, model=None) -> tuple[float, float, float]:
    """Where the part's anchor goes without ``part_position_mm`` (mm, base frame).

    Built-in models: ``DEFAULT_PART_POSITION_MM``.  A URDF arm: 0.55 of its reach in front of
    it, where its zero pose points (DH -x of a UR arm, OPW +x of an ortho-parallel one, the tip's
    direction across the table for another chain, expressed in its base frame); another chain's
    reach is the farthest its tip gets from the base's z axis over 4,096 seeded configurations.
    """
    if config.model != "urdf":
        return DEFAULT_PART_POSITION_MM[config.model]
    model = model or resolve_model(config)
    if model.family == "opw":  # the OPW zero points the arm along the OPW base's +x
        T = np.asarray(model.T_base_opw) if model.T_base_opw is not None else np.eye(4)
        x = T[:3, :3] @ np.array([0.55 * model.reach_m * 1000.0, 0.0, 0.0])
    elif model.family == "chain":  # where the tip points at the zero configuration, across the table
        from viewplan.robot import kinematics as kin

        tip = kin.fk(model, np.zeros(model.dof))[:3, 3]
        d = tip[:2] / np.linalg.norm(tip[:2]) if np.linalg.norm(tip[:2]) > 1e-9 else np.array([1.0, 0.0])
        # its reach across the table: the farthest the tip gets from axis 1 over seeded configurations
        lo, hi = np.asarray(model.q_min_rad), np.asarray(model.q_max_rad)
        q = lo + (hi - lo) * np.random.default_rng(0).random((4096, model.dof))
        across_m = float(np.max(np.linalg.norm(kin.fk(model, q)[:, :2, 3], axis=1)))
        x = 0.55 * across_m * 1000.0 * np.r_[d, 0.0]
    else:
        T = np.asarray(model.T_base_dh) if model.T_base_dh is not None else np.eye(4)
        x = T[:3, :3] @ np.array([-0.55 * model.reach_m * 1000.0, 0.0, 0.0])
    return (float(x[0]), float(x[1]), 0.0)


def build_objects(config: RobotConfig) -> tuple:
    """The cell objects of ``[[robot.objects]]``, files read and checked (ObjectError in one line)."""
    from viewplan.robot.objects import make_cell_object

    return tuple(
        make_cell_object(o.name, o.frame, pose_from_xyz_rpy(o.xyz_mm, o.rpy_deg), o.mesh, units=o.units) for o in config.objects
    )


def check_cell_files(config: RobotConfig) -> None:
    """Read the URDF and every cell object's file now; ``InputError`` in one line if one is bad."""
    from viewplan.errors import InputError
    from viewplan.robot.objects import ObjectError
    from viewplan.robot.urdf import UrdfError

    try:
        if config.model == "urdf":
            model = resolve_model(config)
            if model.family != "ur" and "urscript" in (config.program_formats or ()):
                raise InputError(f"robot.program_formats: 'urscript' is for UR arms; the arm of {config.urdf} is not "
                                 "one ('ros2', 'json' and 'csv' suit it)")
            for key in ("joint_limits_deg", "home_joints_deg"):
                given = getattr(config, key)
                if given is not None and len(given) != model.dof:
                    raise InputError(f"robot.{key} lists {len(given)} joints; the arm of {config.urdf} has {model.dof}")
        build_objects(config)
    except (UrdfError, ObjectError) as exc:
        raise InputError(" ".join(str(exc).split())) from None


def part_placement(config: RobotConfig, part_vertices_mm: np.ndarray) -> np.ndarray:
    """``T_base_part`` (4, 4), mm, from the configuration and the part's vertices (v, 3) mm."""
    if config.model == "none":
        raise ValueError("robot.model is 'none': there is no cell to place the part in")
    pos = config.part_position_mm if config.part_position_mm is not None else default_part_position_mm(config)
    R = pose_from_xyz_rpy((0, 0, 0), config.part_rpy_deg)
    if config.part_anchor == "origin":
        R[:3, 3] = pos
        return R
    v = np.asarray(part_vertices_mm, float).reshape(-1, 3)
    if v.shape[0] == 0:
        raise ValueError("part_vertices_mm is empty")
    rv = v @ R[:3, :3].T
    lo, hi = rv.min(axis=0), rv.max(axis=0)
    anchor = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    pos = np.asarray(pos, float)
    if config.part_position_mm is None:
        # default placement: keep the part's near edge BASE_CLEARANCE_MM beyond the base capsule
        model = resolve_model(config)
        keep = model.link_capsules[0].radius_m * 1000.0 + BASE_CLEARANCE_MM + (hi[0] - lo[0]) / 2
        if abs(pos[0]) < keep:
            pos = pos.copy()
            pos[0] = math.copysign(keep, pos[0])
    R[:3, 3] = pos - anchor
    return R


def build_cell(config: RobotConfig, part_vertices_mm: np.ndarray, part_faces: np.ndarray) -> Cell:
    """The frozen cell of a configuration and a part mesh (part frame, mm).

    Parameters
    ----------
    config : RobotConfig (model other than 'none')
    part_vertices_mm : (v, 3) float
    part_faces : (f, 3) int

    Returns
    -------
    Cell
    """
    import trimesh

    from viewplan.geometry.raycast import PartScene
    from viewplan.robot.collision import Box, Cell, Tool, Turntable

    if config.model == "none":
        raise ValueError("robot.model is 'none': there is no cell to build")
    model = resolve_model(config)
    v = np.asarray(part_vertices_mm, float)
    f = np.asarray(part_faces, np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"part mesh must be (v,3) vertices and (f,3) faces, got {v.shape} and {f.shape}")
    T_base_part = part_placement(config, v)
    if config.joint_limits_deg is not None:
        if len(config.joint_limits_deg) != model.dof:
            raise ValueError(f"robot.joint_limits_deg lists {len(config.joint_limits_deg)} (min, max) pairs; the arm "
                             f"{model.name} has {model.dof} joints")
        q_min = np.radians([lo for lo, _ in config.joint_limits_deg])
        q_max = np.radians([hi for _, hi in config.joint_limits_deg])
    else:
        q_min, q_max = np.asarray(model.q_min_rad), np.asarray(model.q_max_rad)
    tool = Tool(
        T_flange_cam=pose_from_xyz_rpy(config.tool_xyz_mm, config.tool_rpy_deg),
        body_radius_mm=config.camera_body_radius_mm,
        body_front_offset_mm=(
            config.camera_body_radius_mm if config.camera_body_front_offset_mm is None else config.camera_body_front_offset_mm
        ),
    )
    turntable = None
    if config.turntable is not None:
        tc = config.turntable
        if tc.point_mm is None:
            lo, hi = v.min(axis=0), v.max(axis=0)
            bottom = T_base_part[:3, :3] @ np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]]) + T_base_part[:3, 3]
            point = tuple(float(x) for x in bottom)
        else:
            point = tc.point_mm
        axis = np.asarray(tc.axis, float)
        turntable = Turntable(
            point_mm=point,
            axis=tuple(float(x) for x in axis / np.linalg.norm(axis)),
            angles_deg=tc.angles_deg(),
            min_deg=tc.min_deg,
            max_deg=tc.max_deg,
            speed_deg_s=tc.speed_deg_s,
            accel_deg_s2=tc.accel_deg_s2,
        )
    scene = PartScene(trimesh.Trimesh(v, f, process=False)) if f.shape[0] else None
    return Cell(
        model=model,
        T_base_part=T_base_part,
        part_scene=scene,
        part_min_mm=v.min(axis=0),
        part_max_mm=v.max(axis=0),
        table_z_mm=config.table_z_mm,
        boxes=tuple(Box(tuple(b.min_mm), tuple(b.max_mm), b.name) for b in config.keep_out),
        tool=tool,
        q_min_rad=q_min,
        q_max_rad=q_max,
        manipulability_min=config.manipulability_min,
        sample_spacing_mm=config.sample_spacing_mm,
        clearance_mm=config.clearance_mm,
        resolution_deg=config.motion_resolution_deg,
        turntable=turntable,
        part_vertices_mm=v,
        part_faces=f,
        objects=build_objects(config),
    )
