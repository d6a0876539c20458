"""Recording of the robot cell: reach per candidate and the arm along the tour.

Follows the conventions of the other stage families: ``log_<stage>(rec, ...)`` functions read artifacts
(references), log under `rerun_blueprints.paths.Paths`, bulk data as columns, styling static.
The world is the part frame (mm), as everywhere in the recording; the arm's base hangs in it
at ``inv(T_base_part)`` (``world/robot/base``), the table and the arm's capsules below it.

    log_reach(rec, poses, reach)             candidates by reach reason, reach per candidate
    log_robot_tour(rec, part, reach, tour)   the arm's capsules on the ``robot_time`` timeline (s)

Segments: `LOGGERS` names them for the ``reach`` and ``robot_tour`` stages.
"""

from __future__ import annotations

import json

from typing import Any, Mapping

import numpy as np
import rerun as rr

from rerun_blueprints.paths import Paths, Timelines
from tasks import store
from tasks.recording._common import lineage_params
from tasks.recording.context import with_stages
from tasks.robot import robot_rolls
from viewplan.constants import REASON_VALID, ROBOT_REASON_NAMES

__all__ = ["ROBOT_REASON_COLORS", "ANIMATION_HZ", "log_reach", "log_robot_tour", "tour_timeline", "robot_rolls"]

Ref = Mapping[str, Any]

#: reach reason (`viewplan.constants.REASON_*` 4..8) -> arrow colour under ``world/candidates/rejected/<slug>``
ROBOT_REASON_COLORS = {
    4: (120, 120, 255),  # unreachable
    5: (255, 90, 200),  # joint_limits
    6: (255, 230, 40),  # singular
    7: (255, 60, 60),  # arm_collides
    8: (170, 90, 40),  # tool_collides
}
_VALID_COLOR = (40, 170, 80)
_ARM_COLOR = (90, 110, 140, 200)
_TOOL_COLOR = (255, 140, 0, 220)
_TABLE_COLOR = (150, 120, 90, 90)
#: frames per second of the arm's animation (plus every waypoint and both ends of every dwell)
ANIMATION_HZ = 10.0


def _quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat()


def _viridis(t: np.ndarray) -> np.ndarray:
    stops = np.array([(68, 1, 84), (59, 81, 139), (33, 144, 141), (92, 200, 99), (253, 231, 37)], float)
    t = np.clip(np.nan_to_num(np.asarray(t, float)), 0, 1) * (len(stops) - 1)
    i = np.minimum(t.astype(int), len(stops) - 2)
    w = (t - i)[:, None]
    return ((1 - w) * stops[i] + w * stops[i + 1]).astype(np.uint8)


def log_reach(rec: rr.RecordingStream, poses: Ref, reach: Ref, *, arrow_mm: float | None = None) -> None:
    """Candidates by reach reason, and reach per candidate.

    ``world/candidates/valid`` is re-logged with the reachable candidates only (the reach
    segment comes after the candidates' in the recording), each reach reason gets
    ``world/candidates/rejected/<slug>`` (`viewplan.constants.ROBOT_REASON_NAMES`), and
    ``world/robot/reach`` shows the reachable ones coloured by their share of valid
    configurations (viridis: yellow = every configuration valid).  ``world/robot/base`` is
    the arm's base in the part frame, with the table slab under it; a bar chart counts the
    candidates per reason.
    """
    r = store.read_artifact(reach, ["candidate", "best_reason", "valid_count", "reason"])
    attrs = store.read_attrs(reach)["attrs"]
    pose = store.read_artifact(poses, ["poses"])["poses"][r["candidate"]]
    scan = float(lineage_params(poses).get("scan_distance_mm", 20.0))
    length = float(arrow_mm) if arrow_mm is not None else 0.25 * scan
    origins = pose[:, :3, 3].astype(np.float32)
    vectors = (pose[:, :3, 2] * length).astype(np.float32)
    width = 0.04 * length
    best = r["best_reason"]
    for code, name in ROBOT_REASON_NAMES.items():
        sel = best == code
        if code == REASON_VALID:
            rec.log(Paths.CANDIDATES_VALID, rr.Arrows3D(origins=origins[sel], vectors=vectors[sel], colors=_VALID_COLOR,
                                                        radii=width), static=True, strict=True)
            share = r["valid_count"][sel] / max(1, r["reason"].shape[1])
            rec.log(Paths.ROBOT_REACH, rr.Arrows3D(origins=origins[sel], vectors=vectors[sel], colors=_viridis(share),
                                                   radii=width), static=True, strict=True)
        elif sel.any():
            rec.log(Paths.rejected(name), rr.Arrows3D(origins=origins[sel], vectors=vectors[sel],
                                                      colors=ROBOT_REASON_COLORS.get(code, (128, 128, 128)), radii=width),
                    static=True, strict=True)
    counts = np.array([int((best == c).sum()) for c in ROBOT_REASON_NAMES], dtype=np.float64)
    rec.log(Paths.ROBOT_REACH_PLOT, rr.BarChart(counts, color=(90, 110, 200)), static=True, strict=True)
    T_part_base = np.linalg.inv(np.asarray(attrs["T_base_part"], float))
    robot = lineage_params(reach).get("robot", {})
    base = rr.Transform3D(translation=T_part_base[:3, 3], mat3x3=T_part_base[:3, :3])
    rec.log(Paths.ROBOT_BASE, rr.TransformAxes3D(axis_length=100.0), static=True, strict=True)
    if robot.get("turntable") is None:
        rec.log(Paths.ROBOT_BASE, base, static=True, strict=True)
    else:  # the turntable turns the base against the part on robot_time (log_robot_tour): not static
        rec.set_time(Timelines.ROBOT_TIME, duration=0.0)
        rec.log(Paths.ROBOT_BASE, base, strict=True)
        rec.reset_time()
    table_z = robot.get("table_z_mm", 0.0)
    if table_z is not None:
        rec.log(Paths.ROBOT_TABLE, rr.Boxes3D(centers=[[0.0, 0.0, table_z - 5.0]], half_sizes=[[1500.0, 1500.0, 5.0]],
                                              colors=[_TABLE_COLOR]), static=True, strict=True)


def tour_timeline(robot_tour: Ref, *, hz: float = ANIMATION_HZ) -> tuple[np.ndarray, np.ndarray]:
    """Joint states along the program and their times: (t,) s and (t, d) rad.

    Without a home, the program starts at stop 0 and dwells there; every leg is followed
    by the dwell at the stop it arrives at (none after the closing leg).  Within a segment
    between two waypoints the joints move linearly in time (the trapezoid's shape is not
    drawn; its duration is).
    """
    a = store.read_artifact(robot_tour, ["waypoints", "waypoint_indptr", "waypoint_time_s", "stop_q"])
    attrs = store.read_attrs(robot_tour)["attrs"]
    params = lineage_params(robot_tour).get("robot", {})
    dwell = float(params.get("dwell_s", 0.0))
    program = json.loads(store.read_artifact(robot_tour, ["program_json"])["program_json"].tobytes().decode())
    home = program["robot"]["home_joints_rad"] is not None
    closed = bool(params.get("closed_tour", True))
    n = int(attrs["stops"])
    times: list[np.ndarray] = []
    states: list[np.ndarray] = []
    t0 = 0.0

    def hold(q: np.ndarray) -> None:
        nonlocal t0
        if dwell > 0:
            times.append(np.array([t0, t0 + dwell]))
            states.append(np.stack([q, q]))
            t0 += dwell

    if not home and n:
        hold(a["stop_q"][0])
    ip = a["waypoint_indptr"]
    legs = ip.size - 1
    for li in range(legs):
        wp = a["waypoints"][ip[li]: ip[li + 1]]
        wt = a["waypoint_time_s"][ip[li]: ip[li + 1]]
        if wp.shape[0] == 0:
            continue
        span = float(wt[-1])
        ts = np.union1d(wt, np.arange(0.0, span, 1.0 / hz))
        q = np.stack([np.interp(ts, wt, wp[:, j]) for j in range(wp.shape[1])], axis=1)
        times.append(t0 + ts)
        states.append(q)
        t0 += span
        closing = closed and li == legs - 1
        if not closing:
            hold(wp[-1])
    if not times:
        return np.zeros(0), np.zeros((0, a["stop_q"].shape[1] if a["stop_q"].ndim == 2 else 6))
    return np.concatenate(times), np.concatenate(states)


def log_robot_tour(rec: rr.RecordingStream, part: Ref, reach: Ref, robot_tour: Ref, *, hz: float = ANIMATION_HZ) -> None:
    """The arm's collision solids along the program on ``robot_time`` (s), and the joint angles.

    ``world/robot/base/arm`` holds one thick line per capsule (links, then the camera body
    in orange) at their radii; with a turntable ``world/robot/base`` turns against the
    part (the world stays the part frame).  ``plots/robot/joints/q<j>`` are the angles in deg.
    A further setup k (the artifact's ``setup`` attribute) has its own subtree,
    ``world/setups/setup_<k>/base`` (its cell's base, the part being the world, so a part-frame
    fixture stays with the part) and ``plots/robot/setup_<k>/joints``, its program from 0 s on a
    timeline of its own (`Timelines.robot_setup_time`: ``robot_time_setup_<k>``).
    """
    from tasks._cell import cell_for
    from viewplan.robot.collision import T_base_part_at, arm_capsules_mm

    robot = lineage_params(robot_tour).get("robot") or lineage_params(reach).get("robot")
    cell = cell_for(part, robot)
    t, q = tour_timeline(robot_tour, hz=hz)
    if t.size == 0:
        return
    setup = int(store.read_attrs(robot_tour)["attrs"].get("setup", 1))
    base_path = Paths.robot_setup_base(setup)
    arm_path = Paths.ROBOT_ARM if setup <= 1 else f"{base_path}/arm"
    if setup > 1:  # a further setup: its own base (the part, the world, rests otherwise on the table)
        T_part_base = np.linalg.inv(cell.T_base_part)
        rec.log(base_path, rr.Transform3D(translation=T_part_base[:3, 3], mat3x3=T_part_base[:3, :3]), static=True,
                strict=True)
    arm = cell.model.dof
    a, b = arm_capsules_mm(cell, q[:, :arm])  # (t, m, 3) mm, base frame
    m = a.shape[1]
    radii = cell.radii_mm.astype(np.float32)
    colors = [_ARM_COLOR] * (m - 1) + [_TOOL_COLOR]
    rec.log(arm_path, rr.LineStrips3D.from_fields(radii=radii, colors=colors), static=True, strict=True)
    strips = np.stack([a, b], axis=2).reshape(-1, 2, 3).astype(np.float32)  # (t * m, 2, 3)
    index = [rr.TimeColumn(Timelines.robot_setup_time(setup), duration=t)]
    rec.send_columns(arm_path, indexes=index,
                     columns=rr.LineStrips3D.columns(strips=list(strips)).partition(np.full(t.size, m)), strict=True)
    _log_link_meshes(rec, cell, robot, f"{base_path}/links", q[:, :arm], index)
    _log_cell_objects(rec, cell, base_path, q[:, :arm], index, setup)
    for j in range(min(q.shape[1], arm)):
        rec.send_columns(Paths.robot_setup_joint(setup, j), indexes=index,
                         columns=rr.Scalars.columns(scalars=np.degrees(q[:, j])), strict=True)
    if q.shape[1] == arm + 1 and cell.turntable is not None:
        T_part_base = np.linalg.inv(T_base_part_at(cell, q[:, arm]))  # (t, 4, 4)
        rec.send_columns(base_path, indexes=index, columns=rr.Transform3D.columns(
            translation=T_part_base[:, :3, 3].astype(np.float32),
            quaternion=np.asarray([_quaternion_xyzw(R) for R in T_part_base[:, :3, :3]], np.float32),
        ), strict=True)


def _send_poses(rec: rr.RecordingStream, path: str, T: np.ndarray, index) -> None:
    """(t, 4, 4) poses (mm) of ``path`` on the given time index, as columns."""
    rec.send_columns(path, indexes=index, columns=rr.Transform3D.columns(
        translation=T[:, :3, 3].astype(np.float32),
        quaternion=np.asarray([_quaternion_xyzw(R) for R in T[:, :3, :3]], np.float32),
    ), strict=True)


def _log_link_meshes(rec: rr.RecordingStream, cell, robot: Mapping, path: str, q: np.ndarray, index) -> None:
    """An arm from its URDF: each link's real collision mesh, static in its link frame, posed along ``q``."""
    if not robot or robot.get("urdf") is None:
        return
    from viewplan.robot.urdf import chain_frames, load_urdf, root_link

    chain = load_urdf(robot["urdf"], robot.get("base_link") or root_link(robot["urdf"]), robot.get("tip_link", "tool0"),
                      package_paths=tuple(robot.get("package_paths") or ()))
    frames = chain_frames(chain, q).copy()  # (t, k + 1, 4, 4) m, base frame
    frames[..., :3, 3] *= 1000.0
    where = {name: i for i, name in enumerate(chain.link_names)}
    for g in chain.geometry:
        link_path = f"{path}/{g.link}"
        rec.log(link_path, rr.Mesh3D(vertex_positions=(g.vertices_m * 1000.0).astype(np.float32),
                                     triangle_indices=g.faces.astype(np.uint32), albedo_factor=_ARM_COLOR),
                static=True, strict=True)
        _send_poses(rec, link_path, frames[:, where[g.link]], index)


def _log_cell_objects(rec: rr.RecordingStream, cell, base_path: str, q: np.ndarray, index, setup: int) -> None:
    """The cell's objects in place: part-frame ones in the world (the part frame), base-frame ones under the
    base, tool ones under the base posed along ``q``."""
    from viewplan.robot import kinematics as kin

    for obj in cell.objects:
        mesh = rr.Mesh3D(vertex_positions=obj.vertices_mm.astype(np.float32), triangle_indices=obj.faces.astype(np.uint32),
                         albedo_factor=(120, 160, 200, 160))
        if obj.frame == "part":
            if setup > 1:
                continue  # in the part frame: the same in every setup, logged with the first
            path = f"world/cell/{obj.name}"
            T = obj.T_frame_obj
        else:
            path = f"{base_path}/objects/{obj.name}"
            T = obj.T_frame_obj
        rec.log(path, mesh, static=True, strict=True)
        if not obj.on_tool:
            rec.log(path, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True, strict=True)
            continue
        T_base_flange = kin.fk(cell.model, q).copy()
        T_base_flange[:, :3, 3] *= 1000.0
        carrier = T_base_flange @ cell.tool.T_flange_cam if obj.frame == "camera" else T_base_flange
        _send_poses(rec, path, carrier @ T, index)


#: stage -> logger(rec, ref, context)
LOGGERS = {
    "reach": with_stages("poses", fn=log_reach),
    "robot_tour": with_stages("part", "reach", fn=log_robot_tour),
}
