"""Cell objects from mesh files: a fixture in the part frame follows the part and blocks the camera body."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from viewplan.robot.collision import REASON_TOOL_COLLIDES, transform_points
from viewplan.robot.config import CellObjectConfig, RobotConfig, build_cell
from viewplan.robot.objects import ObjectError, load_object_mesh
from viewplan.robot.reach import compute_reach


def _post(tmp_path):
    path = tmp_path / "post.stl"
    trimesh.creation.box(extents=(40, 40, 150)).export(path)
    return path


def _camera_looking_at_plus_x_face() -> np.ndarray:
    """A camera 60 mm off the cube's +x face, looking along -x (part frame, mm)."""
    T = np.eye(4)
    T[:3, :3] = np.column_stack([[0, 1, 0], [0, 0, 1], [-1, 0, 0]])  # x_cam = y, y_cam = z, z_cam = -x
    T[:3, 3] = [110.0, 0.0, 0.0]
    return T[None]


def _cell(tmp_path, *, fixture: bool, yaw: float = 0.0):
    cube = trimesh.creation.box(extents=(100, 100, 100))
    objects = (CellObjectConfig(name="post", mesh=str(_post(tmp_path)), frame="part", xyz_mm=(140.0, 0.0, 25.0)),) if fixture else ()
    cfg = RobotConfig(model="ur5e", part_rpy_deg=(0.0, 0.0, yaw), objects=objects)
    return build_cell(cfg, cube.vertices, cube.faces)


def test_fixture_follows_the_part_into_a_second_setup(tmp_path):
    first, second = _cell(tmp_path, fixture=True), _cell(tmp_path, fixture=True, yaw=90.0)
    (obj1,), (obj2,) = first.objects, second.objects
    assert obj1.frame == "part"
    v = obj1.vertices_in_frame()
    for cell in (first, second):  # in the base frame it is where the part's frame puts it
        placed = transform_points(cell.T_base_part, v)
        assert np.allclose(placed.mean(axis=0), cell.T_base_part[:3, :3] @ [140.0, 0.0, 25.0] + cell.T_base_part[:3, 3])
    assert not np.allclose(transform_points(first.T_base_part, v), transform_points(second.T_base_part, v))


def test_a_camera_body_hitting_the_fixture_is_rejected_for_that_reason(tmp_path):
    T = _camera_looking_at_plus_x_face()
    free = compute_reach(_cell(tmp_path, fixture=False), T, (0.0,))
    assert free.best_reason[0] != REASON_TOOL_COLLIDES
    for yaw in (0.0, 90.0):  # in both setups: the fixture moved with the part
        blocked = compute_reach(_cell(tmp_path, fixture=True, yaw=yaw), T, (0.0,))
        assert blocked.best_reason[0] == REASON_TOOL_COLLIDES
        assert np.all(blocked.reason[0] == REASON_TOOL_COLLIDES)


def test_a_ring_light_on_the_camera_is_checked_with_the_camera(tmp_path):
    ring = tmp_path / "ring.stl"
    trimesh.creation.annulus(r_min=30, r_max=70, height=20).export(ring)
    cube = trimesh.creation.box(extents=(100, 100, 100))
    T = _camera_looking_at_plus_x_face()
    T[0, :3, 3] = [150.0, 0.0, 0.0]  # 100 mm off the face: the 25 mm body is free, a 70 mm ring reaches the table
    plain = build_cell(RobotConfig(model="ur5e"), cube.vertices, cube.faces)
    lit = build_cell(RobotConfig(model="ur5e", objects=(CellObjectConfig(name="ring", mesh=str(ring), frame="camera",
                                                                            xyz_mm=(0.0, 0.0, -10.0)),)),
                     cube.vertices, cube.faces)
    assert compute_reach(plain, T, (0.0,)).best_reason[0] != REASON_TOOL_COLLIDES
    assert compute_reach(lit, T, (0.0,)).best_reason[0] == REASON_TOOL_COLLIDES


def test_bad_object_files_are_refused(tmp_path):
    with pytest.raises(ObjectError, match="not found"):
        load_object_mesh(tmp_path / "none.stl")
    (tmp_path / "empty.stl").write_bytes(b"")
    with pytest.raises(ObjectError, match="empty"):
        load_object_mesh(tmp_path / "empty.stl")
    (tmp_path / "x.dae").write_text("<x/>")
    with pytest.raises(ObjectError, match="unsupported"):
        load_object_mesh(tmp_path / "x.dae")
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(ObjectError, match="non-finite|no triangles"):
        load_object_mesh(tmp_path / "nan.obj")
