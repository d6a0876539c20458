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
