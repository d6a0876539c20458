"""The cell's collision checks: known answers for links, camera body, table, boxes and the part."""

import math

import numpy as np
import pytest
import trimesh

from viewplan.robot.collision import (
    REASON_ARM_COLLIDES,
    REASON_JOINT_LIMITS,
    REASON_TOOL_COLLIDES,
    REASON_VALID,
    capsules_hit_environment,
    interpolate_joints,
    motion_valid,
    segment_box_distance,
    segment_segment_distance,
    state_reasons,
    tool_capsule_mm,
)
from viewplan.robot.config import BoxConfig, RobotConfig, build_cell


def _far_part():
    # a small cube far from the arm's q = 0 pose, so only the boxes / table matter
    return trimesh.creation.box(extents=(50, 50, 50))


def _cell(**kw):
    m = kw.pop("mesh", None) or _far_part()
    cfg = RobotConfig(model=kw.pop("model", "ur5e"), **kw)
    return build_cell(cfg, m.vertices, m.faces)


def test_segment_distances_against_brute_force():
    rng = np.random.default_rng(0)
    a, b, c, d = (rng.normal(size=(60, 3)) for _ in range(4))
    t = np.linspace(0, 1, 201)
    P = a[:, None] + (b - a)[:, None] * t[None, :, None]
    Q = c[:, None] + (d - c)[:, None] * t[None, :, None]
    brute = np.linalg.norm(P[:, :, None] - Q[:, None], axis=-1).min(axis=(1, 2))
    exact = segment_segment_distance(a, b, c, d)
    assert np.all(exact <= brute + 1e-12) and np.all(brute - exact < 2e-2)
    lo, hi = np.array([-0.5, -0.5, -0.5]), np.array([0.5, 0.3, 0.2])
    box_brute = np.linalg.norm(np.maximum(np.maximum(lo - P, 0), P - hi), axis=-1).min(axis=1)
    box = segment_box_distance(a, b, lo, hi)
    assert np.all(box <= box_brute + 1e-9) and np.all(box_brute - box < 2e-2)
    # parallel and degenerate segments
    z = np.zeros(3)
    assert math.isclose(segment_segment_distance(z, np.array([1.0, 0, 0]), np.array([0, 2.0, 0]), np.array([1.0, 2, 0])), 2.0)
    assert math.isclose(segment_segment_distance(z, z, np.array([0, 0, 3.0]), np.array([0, 0, 3.0])), 3.0)


def test_zero_pose_is_free_and_a_link_through_a_box_collides():
    q0 = np.zeros((1, 6))
    assert state_reasons(_cell(), q0)[0] == REASON_VALID
    # the real upper arm runs along -x at z = d1 = 162.5 mm, 138 mm beside the DH skeleton (y = -138 mm):
    # a box around x = -250 mm there cuts it
    box = BoxConfig(min_mm=(-280, -168, 140), max_mm=(-220, -108, 190))
    assert state_reasons(_cell(keep_out=(box,)), q0)[0] == REASON_ARM_COLLIDES
    # the same box 200 mm higher misses it (envelope radius 90 mm), and so does one on the skeleton itself
    high = BoxConfig(min_mm=(-280, -168, 340), max_mm=(-220, -108, 390))
    assert state_reasons(_cell(keep_out=(high,)), q0)[0] == REASON_VALID
    skeleton = BoxConfig(min_mm=(-280, 0, 140), max_mm=(-220, 30, 190))
    assert state_reasons(_cell(keep_out=(skeleton,)), q0)[0] == REASON_VALID


def test_table_and_joint_limits():
    cell = _cell(table_z_mm=100.0)  # table above the wrist and the camera at q = 0 (z = 62.8 mm)
    assert state_reasons(cell, np.zeros((1, 6)))[0] == REASON_TOOL_COLLIDES  # the tool's verdict comes first
    q_up = np.array([[0, 0, 0, math.pi / 2, 0, 0]])  # wrist 1 turns the tool up, the wrist 2 stays low
    assert state_reasons(cell, q_up)[0] == REASON_ARM_COLLIDES
    bad = np.array([[0, 0, math.radians(200), 0, 0, 0]])
    assert state_reasons(_cell(), bad)[0] == REASON_JOINT_LIMITS


def test_tool_against_box_is_tool_collides():
    # at q = 0 the flange is at (-817.2, -232.9, 62.8) mm pointing along -y; camera 100 mm out
    box = BoxConfig(min_mm=(-850, -320, 40), max_mm=(-790, -300, 90))
    assert state_reasons(_cell(keep_out=(box,)), np.zeros((1, 6)))[0] == REASON_TOOL_COLLIDES


def _pocket_part():
    import manifold3d  # noqa: F401  (trimesh's boolean engine)

    block = trimesh.creation.box(extents=(200, 200, 100))
    pocket = trimesh.creation.box(extents=(40, 40, 60))
    pocket.apply_translation((0, 0, 50 - 30 + 1e-3))  # open at the top face, 60 mm deep
    return block.difference(pocket)


def test_camera_body_in_a_pocket():
    part = _pocket_part()
    assert part.is_watertight
    # camera looking down into the pocket, optical centre 20 mm above its floor (z = -10 + 20)
    T_part_cam = np.eye(4)
    T_part_cam[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T_part_cam[:3, 3] = [0, 0, -10 + 20]
    wide = _cell(mesh=part, part_anchor="origin", part_position_mm=(-400, 0, 300), table_z_mm=None)
    T_base_cam = wide.T_base_part @ T_part_cam
    a, b = tool_capsule_mm(wide, T_base_cam[None])
    hit = capsules_hit_environment(wide, a[:, None], b[:, None], wide.radii_mm[-1:])
    assert hit[0, 0]  # a 25 mm body does not fit a 40 mm pocket
    thin = _cell(
        mesh=part, part_anchor="origin", part_position_mm=(-400, 0, 300), table_z_mm=None,
        camera_body_radius_mm=10.0, camera_body_front_offset_mm=10.0,
    )
    a, b = tool_capsule_mm(thin, T_base_cam[None])
    assert not capsules_hit_environment(thin, a[:, None], b[:, None], thin.radii_mm[-1:])[0, 0]
    # the thin body shifted 15 mm sideways touches the pocket wall
    T_off = T_base_cam.copy()
    T_off[0, 3] += 15.0
    a, b = tool_capsule_mm(thin, T_off[None])
    assert capsules_hit_environment(thin, a[:, None], b[:, None], thin.radii_mm[-1:])[0, 0]


def test_capsule_deep_inside_the_part_collides():
    big = trimesh.creation.box(extents=(400, 400, 400))
    cell = _cell(mesh=big, part_anchor="origin", part_position_mm=(-500, 0, 300), table_z_mm=None)
    c = cell.T_base_part[:3, 3]
    a = (c + [-20, 0, 0])[None, None]
    b = (c + [20, 0, 0])[None, None]
    assert capsules_hit_environment(cell, a, b, np.array([5.0]))[0, 0]
    # and one far outside does not
    assert not capsules_hit_environment(cell, a + 400, b + 400, np.array([5.0]))[0, 0]


def test_motion_check_resolution():
    s = interpolate_joints(np.zeros(6), np.radians([10, -3, 0, 0, 0, 0.5]), 1.0)
    assert np.max(np.abs(np.diff(s, axis=0))) <= math.radians(1.0) + 1e-12
    assert np.allclose(s[0], 0) and np.allclose(s[-1], np.radians([10, -3, 0, 0, 0, 0.5]))
    cell = _cell()
    with pytest.raises(ValueError, match="resolution_deg"):
        motion_valid(cell, np.zeros(6), np.ones(6), resolution_deg=2.0)
    # a box in the path of the base rotation blocks the motion, not its ends
    box = BoxConfig(min_mm=(-30, -600, 140), max_mm=(30, -400, 190))
    blocked = _cell(keep_out=(box,))
    q1 = np.array([math.pi, 0, 0, 0, 0, 0])
    ok, reasons = motion_valid(blocked, np.zeros(6), q1)
    assert reasons[0] == REASON_VALID and reasons[-1] == REASON_VALID and not ok
    assert motion_valid(cell, np.zeros(6), q1)[0]


def test_distance_grid_bounds_the_exact_distance():
    from viewplan.robot.collision import _distance_grid

    part = _pocket_part()
    cell = _cell(mesh=part, part_anchor="origin", part_position_mm=(-400, 0, 300), table_z_mm=None)
    origin, h, lower, upper, side = _distance_grid(cell, 60.0)
    nodes = origin + h * np.stack(np.meshgrid(*[np.arange(n) for n in lower.shape], indexing="ij"), axis=-1).reshape(-1, 3)
    pick = np.random.default_rng(0).choice(len(nodes), 4000, replace=False)
    exact = cell.part_scene.distance(nodes[pick]).astype(float)
    assert np.all(lower.ravel()[pick] <= exact + 1e-3) and np.all(exact <= upper.ravel()[pick] + 1e-3)
    known = side.ravel()[pick] > 0
    inside = cell.part_scene.inside(nodes[pick][known])
    assert np.array_equal(side.ravel()[pick][known] == 2, inside)
    assert known.mean() > 0.5 and (side == 2).any() and (side == 1).any()
