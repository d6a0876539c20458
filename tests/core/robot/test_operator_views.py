"""The operator's pictures of a setup: the faces that rest on the table, shown where they were."""

from __future__ import annotations

import numpy as np
import trimesh

from viewplan.robot.operator import RESTING_RGB, operator_views, resting_faces


def _placed(rx_deg: float) -> np.ndarray:
    """A placement turning the part about x by ``rx_deg``, its box then standing on z = 0 at x = -450 mm."""
    T = np.eye(4)
    T[:3, :3] = trimesh.transformations.rotation_matrix(np.radians(rx_deg), (1, 0, 0))[:3, :3]
    return T


def _standing(T: np.ndarray, box: trimesh.Trimesh) -> np.ndarray:
    v = box.vertices @ T[:3, :3].T
    T = T.copy()
    T[:3, 3] = (-450.0, 0.0, 0.0) - np.array([(v[:, 0].min() + v[:, 0].max()) / 2, (v[:, 1].min() + v[:, 1].max()) / 2,
                                              v[:, 2].min()])
    return T


def test_the_face_on_the_table_is_found_and_marked_where_it_lay_before():
    box = trimesh.creation.box((40.0, 20.0, 10.0))
    first, second = _standing(_placed(0.0), box), _standing(_placed(90.0), box)
    rest1 = resting_faces(box.vertices, box.faces, first)
    assert np.allclose(box.face_normals[rest1], (0, 0, -1))  # upright: its own -Z side is down
    ov = operator_views(box.vertices, box.faces, second, first, size_px=120)
    # turned 90 deg about x (+Y goes up): its own -Y side faces down now
    assert np.allclose(box.face_normals[ov.resting_face_index], (0, -1, 0))
    assert ov.resting_area_mm2 == np.float64(40.0 * 10.0)
    np.testing.assert_allclose(ov.anchor_mm, (-450.0, 0.0, 0.0), atol=1e-9)
    assert ov.turn is not None and np.allclose(ov.turn_direction, (0.0, -1.0, 0.0))
    blue = np.all(ov.turn == 0, axis=-1) | (ov.turn[..., 2] > ov.turn[..., 0] + 60)
    assert blue.mean() > 0.05  # the faces that go down are visible in the previous setup's picture
    assert ov.side.shape == ov.above.shape == (120, 120, 3)
    assert tuple(RESTING_RGB)[2] > tuple(RESTING_RGB)[0]


def _stepped_block() -> trimesh.Trimesh:
    """A 30 x 30 x 12 mm block with a 12 x 30 x 4 mm step on its top (x 3 .. 15, z 6 .. 10 mm, own frame)."""
    block = trimesh.creation.box(extents=(30, 30, 12))
    step = trimesh.creation.box(extents=(12, 30, 4), transform=trimesh.transformations.translation_matrix((9, 0, 8)))
    return block.union(step, engine="manifold")


def _blue(rgb: np.ndarray) -> np.ndarray:
    """Pixels of the resting faces' colour, whatever the shading (blue well above red and green)."""
    rgb = rgb.astype(int)
    return (rgb[..., 2] > rgb[..., 0] + 60) & (rgb[..., 2] > rgb[..., 1] + 40)


def test_the_sheet_marks_the_faces_that_touch_the_table_where_they_lay_before():
    from viewplan.robot.config import RobotConfig, build_cell, part_placement
    from viewplan.robot.sheet import render_setup_sheet
    from viewplan.views import project_orthographic

    part = _stepped_block()
    upright = RobotConfig(model="ur5e")
    over = RobotConfig(model="ur5e", part_rpy_deg=(180.0, 0.0, 0.0))  # upside down: the step's top goes down
    T1, T2 = part_placement(upright, part.vertices), part_placement(over, part.vertices)
    # the answer, from the geometry: the faces of the step's top (own z = 10, facing +Z), 12 x 30 mm
    own_z = part.vertices[part.faces][:, :, 2]
    step_top = np.flatnonzero(np.isclose(own_z, 10.0).all(axis=1) & np.isclose(part.face_normals[:, 2], 1.0))
    ov = operator_views(part.vertices, part.faces, T2, T1, size_px=200)
    np.testing.assert_array_equal(np.sort(ov.resting_face_index), step_top)
    assert ov.resting_area_mm2 == np.float64(12.0 * 30.0)
    assert (ov.resting.side, ov.resting.flat, ov.resting.patches) == ("+Z", True, 1)
    # placed upside down, the resting faces are the lowest of the part, flat on the table
    placed = part.vertices @ T2[:3, :3].T + T2[:3, 3]
    np.testing.assert_allclose(placed[part.faces[step_top]][..., 2], 0.0, atol=1e-9)
    # marked on the part as it lay in the previous setup: the step's top blue, the block's top beside it not
    lo, hi = (part.vertices @ T1[:3, :3].T + T1[:3, 3]).min(axis=0), (part.vertices @ T1[:3, :3].T + T1[:3, 3]).max(axis=0)
    d = ov.turn_direction + 0.2 * ov.operator_direction
    (c_step, r_step), (c_low, r_low) = project_orthographic(
        np.array([[9.0, 0.0, 10.0], [-6.0, 0.0, 6.0]]) @ T1[:3, :3].T + T1[:3, 3], d, lo, hi, 200)
    blue = _blue(ov.turn)
    assert blue[int(r_step), int(c_step)] and not blue[int(r_low), int(c_low)]
    np.testing.assert_allclose(ov.turn_direction, (0.0, 0.0, 1.0), atol=1e-9)  # seen from above, where they face
    # the sheet carries that picture first: blue in its top-left panel, none in the other two pictures
    cell = build_cell(over, part.vertices, part.faces)
    covered = np.ones(len(part.faces), bool)
    png = render_setup_sheet(cell, covered, title="stepped block - setup 2", previous_T_base_part=T1)
    from PIL import Image
    import io

    sheet = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    h, w = sheet.shape[:2]
    pictures = sheet[: int(0.42 * h)]
    thirds = [_blue(pictures[:, i * w // 3:(i + 1) * w // 3]).sum() for i in range(3)]
    assert thirds[0] > 1000 and thirds[1] == thirds[2] == 0
    assert png == render_setup_sheet(cell, covered.copy(), title="stepped block - setup 2", previous_T_base_part=T1.copy())


def test_a_part_standing_on_edges_marks_the_faces_of_those_edges_that_face_down():
    box = trimesh.creation.box((40.0, 20.0, 10.0))
    T = _standing(_placed(45.0), box)  # turned 45 deg about x: it stands on one long edge
    from viewplan.robot.operator import describe_resting

    r = describe_resting(box.vertices, box.faces, T)
    normals = {tuple(np.round(n, 6)) for n in box.face_normals[r.face_index]}
    # the edge between its own -Z and -Y sides: both face down; the sides rising from the edge are not marked
    assert normals == {(0.0, 0.0, -1.0), (0.0, -1.0, 0.0)} or normals == {(0.0, 0.0, -1.0), (0.0, 1.0, 0.0)}
    assert not r.flat and r.side is None and r.patches == 1
