"""The [robot] configuration, the default cell, reach reason codes and the turntable."""

import math

import numpy as np
import pytest
import trimesh
from pydantic import ValidationError

from viewplan.robot import kinematics as kin
from viewplan.robot.collision import REASON_TOOL_COLLIDES, REASON_UNREACHABLE, ROBOT_REASON_NAMES
from viewplan.robot.config import BASE_CLEARANCE_MM, DEFAULT_PART_POSITION_MM, RobotConfig, TurntableConfig, build_cell, part_placement
from viewplan.robot.motion import plan_legs
from viewplan.robot.pipeline import reach_configs
from viewplan.robot.reach import REACH_PROGRESS, compute_reach, reach_summary, rolls_for_fov


def _top_poses(mesh, n=60, standoff=20.0):
    """Cameras above the part's top face looking down, and some looking at the sides."""
    rng = np.random.default_rng(0)
    hi = mesh.bounds[1]
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:, 0, 3] = rng.uniform(mesh.bounds[0][0], hi[0], n) * 0.8
    T[:, 1, 3] = rng.uniform(mesh.bounds[0][1], hi[1], n) * 0.8
    T[:, 2, 3] = hi[2] + standoff
    return T


def test_config_validation():
    assert RobotConfig().model == "none"
    with pytest.raises(ValidationError):
        RobotConfig(model="ur5e", speed=3)  # unknown key
    with pytest.raises(ValidationError, match="joint_limits_deg"):
        RobotConfig(model="ur5e", joint_limits_deg=((0, 1),) * 5)
    with pytest.raises(ValidationError, match="min < max"):
        RobotConfig(model="ur5e", joint_limits_deg=((10, -10),) * 6)
    with pytest.raises(ValidationError):
        RobotConfig(model="ur5e", motion_resolution_deg=2.0)
    with pytest.raises(ValidationError, match="min_mm"):
        RobotConfig(model="ur5e", keep_out=({"min_mm": (0, 0, 0), "max_mm": (1, -1, 1)},))
    with pytest.raises(ValueError, match="'none'"):
        build_cell(RobotConfig(), np.zeros((3, 3)), np.array([[0, 1, 2]]))
    for name, field in RobotConfig.model_fields.items():
        assert field.description, name


def test_default_cell_places_the_part_on_the_table():
    mesh = trimesh.creation.box(extents=(500, 400, 300))
    mesh.apply_translation((1000, 2000, 3000))  # arbitrary part frame
    T = part_placement(RobotConfig(model="ur5e"), mesh.vertices)
    v = mesh.vertices @ T[:3, :3].T + T[:3, 3]
    assert math.isclose(v[:, 2].min(), 0.0, abs_tol=1e-9)
    assert np.allclose((v.min(axis=0)[:2] + v.max(axis=0)[:2]) / 2, DEFAULT_PART_POSITION_MM["ur5e"][:2])
    # a long part is moved away from the base, a given position is kept as given
    long = trimesh.creation.box(extents=(800, 300, 100))
    T = part_placement(RobotConfig(model="ur5e"), long.vertices)
    assert math.isclose((long.vertices[:, 0] + T[0, 3]).max(), -(75.0 + BASE_CLEARANCE_MM))
    T = part_placement(RobotConfig(model="ur5e", part_position_mm=(-450, 0, 0)), long.vertices)
    assert math.isclose(T[0, 3], -450.0)


@pytest.mark.parametrize(
    "model,size",
    [("ur5e", 150.0), ("ur5e", 500.0), ("ur10e", 500.0), ("irb2400_10", 150.0), ("kr6_r700_sixx", 150.0)],
)
def test_default_cell_reaches_the_top_of_a_part(model, size):
    """One line (model = "ur5e") gives a cell in which most top views of parts up to 0.5 m are reachable.

    Also guards every model's capsules against self-collision false positives.
    """
    mesh = trimesh.creation.box(extents=(size, size, size * 0.6))
    cell = build_cell(RobotConfig(model=model), mesh.vertices, mesh.faces)
    reach = compute_reach(cell, _top_poses(mesh), rolls_for_fov(120, 120))
    assert reach.reachable.mean() > 0.8


def test_reasons_and_progress():
    mesh = trimesh.creation.box(extents=(150, 150, 150))
    cell = build_cell(RobotConfig(model="ur5e"), mesh.vertices, mesh.faces)
    T = _top_poses(mesh, 4)
    far = T[:1].copy()
    far[0, 0, 3] += 3000.0  # out of reach
    under = T[:1].copy()
    under[0, :3, :3] = np.diag([1.0, 1.0, 1.0])  # looking up from under the table
    under[0, 2, 3] = mesh.bounds[0][2] - 20
    reach = compute_reach(cell, np.concatenate([T, far, under]), (0.0, 180.0))
    assert reach.reachable[:4].all()
    assert reach.best_reason[4] == REASON_UNREACHABLE and reach.best_reason[5] == REASON_TOOL_COLLIDES
    assert set(REACH_PROGRESS) == set(ROBOT_REASON_NAMES)
    summary = reach_summary(reach)
    assert summary["candidates"] == 6 and summary["reachable"] == 4
    assert summary["by_reason"]["unreachable"] == 1 and summary["by_reason"]["tool_collides"] == 1
    assert sum(summary["configurations_by_reason"].values()) == 6 * 16
    # configuration bookkeeping
    assert reach.config_roll_deg.tolist() == [0.0] * 8 + [180.0] * 8
    i, c = np.nonzero(reach.valid)
    T_base_flange = kin.fk(cell.model, reach.q[i, c])
    roll = np.array([np.diag([1, 1, 1, 1.0]), np.diag([-1, -1, 1, 1.0])])[(reach.config_roll_deg[c] > 90).astype(int)]
    T_base_cam = cell.T_base_part @ np.concatenate([T, far, under])[i] @ roll
    T_expect = T_base_cam @ np.linalg.inv(cell.tool.T_flange_cam)
    assert np.allclose(T_base_flange[:, :3, 3] * 1000, T_expect[:, :3, 3], atol=1e-6)
    assert np.all(reach.manipulability[i, c] >= cell.manipulability_min)
    # the result does not depend on the chunk size
    r2 = compute_reach(cell, np.concatenate([T, far, under]), (0.0, 180.0), chunk=2)
    assert np.array_equal(r2.reason, reach.reason)


def test_turntable_adds_angles_and_an_axis():
    mesh = trimesh.creation.box(extents=(150, 150, 150))
    tt = TurntableConfig(step_deg=90.0)
    assert tt.angles_deg() == (-180.0, -90.0, 0.0, 90.0)
    cfg = RobotConfig(model="ur5e", turntable=tt, part_position_mm=(-550, 0, 0))
    cell = build_cell(cfg, mesh.vertices, mesh.faces)
    # a camera looking at the far side (+x, away from the arm at -x... the part's -x face is far)
    T = np.eye(4)
    T[:3, :3] = np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]])  # +Z_cam = +x_part
    T[:3, 3] = [-75 - 20, 0, 0]
    reach = compute_reach(cell, T[None], (0.0, 180.0))
    assert reach.q.shape == (1, 4 * 2 * 8, 6)
    ok_turns = set(reach.config_turn_deg[reach.valid[0]].tolist())
    assert ok_turns and ok_turns != {-180.0, -90.0, 0.0, 90.0}  # some table angles help, not all
    configs, valid = reach_configs(reach, [0], turntable=True)
    assert configs.shape == (1, 64, 7)
    c = np.flatnonzero(valid[0])[:2]
    legs = plan_legs(cell, configs[0, c], closed=False)
    assert legs[0].waypoints.shape[1] == 7


def test_turntable_tour_and_program():
    import jsonschema

    from viewplan.robot.pipeline import plan_robot_tour
    from viewplan.robot.program import PROGRAM_SCHEMA

    mesh = trimesh.creation.box(extents=(150, 150, 150))
    cfg = RobotConfig(model="ur5e", turntable=TurntableConfig(step_deg=90.0), part_position_mm=(-550, 0, 0))
    cell = build_cell(cfg, mesh.vertices, mesh.faces)
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, :3] = np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]])
    T[:, :3, 3] = [[-95, -40, 0], [-95, 40, 20], [-95, 0, 40]]
    reach = compute_reach(cell, T, (0.0, 180.0))
    assert reach.reachable.all()
    configs, valid = reach_configs(reach, np.arange(3), turntable=True)
    tour = plan_robot_tour(cell, configs, valid, np.array([10, 11, 12]), dwell_s=0.3)
    jsonschema.validate(tour.program, PROGRAM_SCHEMA)
    turns = [s["turntable_deg"] for s in tour.program["stops"]]
    assert all(t in (-180.0, -90.0, 0.0, 90.0) for t in turns)
    assert tour.program["totals"]["unplannable_legs"] == 0
