"""The diagnosis with a robot cell: faces only arm-rejected candidates would measure, and what would help."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from viewplan.constants import (
    REASON_ENCLOSED,
    DIAGNOSIS_ARM_COLLIDES,
    DIAGNOSIS_OF_ROBOT_REASON,
    DIAGNOSIS_SLUGS,
    DIAGNOSIS_UNREACHABLE,
    REASON_ARM_COLLIDES,
    REASON_UNREACHABLE,
    REASON_VALID,
    ROBOT_REASON_NAMES,
)
from viewplan.diagnosis import diagnose_uncovered, what_would_help
from viewplan.geometry.raycast import PartScene
from viewplan.geometry.refine import refine_mesh
from viewplan.robot.config import RobotConfig
from viewplan.robot.help import alternative_cells, own_poses_reachable, robot_what_would_help
from viewplan.robot.reach import rolls_for_fov
from viewplan.coverage.viewpoints import compute_poses
from viewplan.coverage.visibility import ViewCriteria

CRIT = ViewCriteria(fov_h_deg=120, fov_v_deg=120, dov_min_mm=18, dov_max_mm=22, glance_max_deg=60)


@pytest.fixture(scope="module")
def block():
    mesh = trimesh.creation.box(extents=(30, 30, 30))
    mesh, _ = refine_mesh(mesh, max_edge_mm=6.0)
    seeds = np.arange(len(mesh.faces))
    return mesh, PartScene(mesh), compute_poses(mesh, seeds, scan_distance_mm=20.0), seeds


def test_codes_follow_the_reach_reasons():
    robot = {r: c for r, c in DIAGNOSIS_OF_ROBOT_REASON.items() if r != REASON_ENCLOSED}
    assert set(robot) == set(ROBOT_REASON_NAMES) - {REASON_VALID}
    for reason, code in robot.items():
        assert DIAGNOSIS_SLUGS[code] == ROBOT_REASON_NAMES[reason]
    # the other pose the camera could take but nothing reaches: one in a sealed void
    assert DIAGNOSIS_SLUGS[DIAGNOSIS_OF_ROBOT_REASON[REASON_ENCLOSED]] == "sealed_void"


def test_faces_only_arm_rejected_candidates_measure_get_their_reason(block):
    mesh, scene, poses, seeds = block
    f = len(mesh.faces)
    top = mesh.face_normals[:, 2] > 0.9
    reason = np.full(f, REASON_VALID, np.uint8)
    reason[top] = REASON_UNREACHABLE  # the arm cannot take any pose above the top face
    measurable = ~top  # as if the visibility stage had dropped those columns
    code, detail = diagnose_uncovered(mesh, scene, poses, reason, seeds, measurable, CRIT,
                                      sphere_radius_mm=4.0, scan_distance_mm=20.0)
    assert np.all(code[top] == DIAGNOSIS_UNREACHABLE) and np.all(code[~top] == 0)
    assert detail["pair_robot"].any() and not (detail["pair_robot"] & detail["pair_valid"]).any()
    # the furthest reason wins: arm_collides got further than unreachable
    reason2 = reason.copy()
    reason2[np.flatnonzero(top)[::2]] = REASON_ARM_COLLIDES
    code2, _ = diagnose_uncovered(mesh, scene, poses, reason2, seeds, measurable, CRIT,
                                  sphere_radius_mm=4.0, scan_distance_mm=20.0)
    assert np.all(code2[top] >= DIAGNOSIS_UNREACHABLE) and (code2[top] == DIAGNOSIS_ARM_COLLIDES).any()
    # the seeding entry counts only own poses the arm can take
    none_ok = np.zeros(detail["uncovered_index"].size, bool)
    helps = what_would_help(mesh, scene, poses, reason, seeds, detail, CRIT, sphere_radius_mm=4.0, own_pose_ok=none_ok)
    assert next(h for h in helps if h["change"] == "sampling.seed_fraction")["faces"] == 0


def test_robot_what_would_help_is_computed_on_the_pairs(block):
    mesh, scene, poses, seeds = block
    config = RobotConfig(model="ur5e")
    changes = [c for c, *_ in alternative_cells(config)]
    assert changes == ["robot.turntable", "robot.part_rpy_deg", "robot.part_position_mm", "robot.part_position_mm",
                       "robot.model"]
    f = len(mesh.faces)
    top = mesh.face_normals[:, 2] > 0.9
    reason = np.full(f, REASON_VALID, np.uint8)
    reason[top] = REASON_UNREACHABLE
    _, detail = diagnose_uncovered(mesh, scene, poses, reason, seeds, ~top, CRIT, sphere_radius_mm=4.0,
                                   scan_distance_mm=20.0)
    rolls = rolls_for_fov(120, 120)
    helps = robot_what_would_help(config, mesh.vertices, mesh.faces, mesh.area_faces, poses, detail, rolls)
    assert [h["bound"] for h in helps] == ["lower"] * len(changes)
    # the top of a block on the table in front of a UR5e is reachable in every one of these cells
    assert all(h["faces"] == int(top.sum()) for h in helps), helps
    ok = own_poses_reachable(config, mesh, detail, 20.0, rolls)
    assert ok.shape == detail["uncovered_index"].shape and ok[detail["own_pose_sees"]].all()
    with pytest.raises(ValueError, match="none"):
        alternative_cells(RobotConfig())
