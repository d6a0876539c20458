"""Tilted candidate views on analytic shapes: geometry of the poses, determinism, and rescue."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import viewplan.coverage.tilt as tilt_module
from viewplan.constants import REASON_COLLISION, REASON_ENCLOSED, REASON_OCCLUDED, REASON_VALID
from viewplan.coverage.tilt import rescue_poses, tilt_directions, tilted_poses
from viewplan.coverage.viewpoints import check_pose_validity, compute_poses, rotation_to_axis
from viewplan.geometry.raycast import PartScene

# normals along and against every axis, plus oblique ones
NORMALS = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [1, 1, 1], [0.3, -0.2, 0.9], [1, 1, 0]],
    dtype=np.float64,
)
NORMALS /= np.linalg.norm(NORMALS, axis=1, keepdims=True)


def _translated_box(extents, centre) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(centre))


def _roofed_plate() -> trimesh.Trimesh:
    """A 100 x 100 x 10 plate (top z = 5) under a floating 20 x 20 x 2 roof (z 14..16); two closed bodies."""
    return trimesh.util.concatenate([_translated_box((100, 100, 10), (0, 0, 0)), _translated_box((20, 20, 2), (0, 0, 15))])


def _box_with_slot(width: float, depth: float) -> trimesh.Trimesh:
    """An 80 x 80 x 40 box (top z = 20) with a slot ``width`` wide in x, 60 long in y, ``depth`` deep."""
    box = trimesh.creation.box(extents=(80, 80, 40))
    slot = _translated_box((width, 60, depth + 0.02), (0, 0, 20 - depth / 2 + 0.01))
    return box.difference(slot, engine="manifold")


def _on_surface(mesh: trimesh.Trimesh, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The face each point lies on and its normal."""
    _, distance, face = trimesh.proximity.closest_point(mesh, points)
    assert np.all(distance < 1e-9)
    return face.astype(np.int64), mesh.face_normals[face]


def _own_reason(scene, mesh, points, faces, *, radius):
    own = compute_poses(mesh, faces, scan_distance_mm=20.0, seed_point=points)
    return check_pose_validity(scene, mesh, own, faces, sphere_radius_mm=radius, seed_point=points)


@pytest.mark.parametrize("rings, azimuths", [(2, 6), (3, 5), (1, 1)])
def test_tilted_poses_aim_at_their_point_at_the_ring_angle(rings, azimuths):
    rng = np.random.default_rng(7)
    points = rng.uniform(-50, 50, (len(NORMALS), 3))
    poses, owner, tilt = tilted_poses(points, NORMALS, scan_distance_mm=20.0, tilt_deg=30.0, rings=rings, azimuths=azimuths, seed=1)
    m = rings * azimuths
    assert poses.shape == (len(NORMALS) * m, 4, 4) and owner.dtype == np.int64 and tilt.dtype == np.float64
    np.testing.assert_array_equal(owner, np.repeat(np.arange(len(NORMALS)), m))
    origin, axis_z, rot = poses[:, :3, 3], poses[:, :3, 2], poses[:, :3, :3]
    to_point = points[owner] - origin
    np.testing.assert_allclose(np.linalg.norm(to_point, axis=1), 20.0, rtol=1e-12)
    np.testing.assert_allclose(axis_z, to_point / 20.0, atol=1e-12)  # +Z through the point
    np.testing.assert_allclose(rot @ np.swapaxes(rot, 1, 2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_array_equal(poses[:, 3], np.broadcast_to([0, 0, 0, 1.0], (len(poses), 4)))
    # the angle between the view direction and the normal is the ring angle, never above tilt_deg
    angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", -axis_z, NORMALS[owner]), -1, 1)))
    ring = np.tile(np.repeat(30.0 * np.arange(1, rings + 1) / rings, azimuths), len(NORMALS))
    np.testing.assert_allclose(tilt, ring, rtol=0, atol=1e-12)
    np.testing.assert_allclose(angle, ring, atol=1e-6)
    assert np.all(angle <= 30.0 + 1e-6)
    # roll: the convention of compute_poses, the minimal rotation of +Z onto the optical axis
    np.testing.assert_allclose(rot, rotation_to_axis(axis_z), atol=1e-12)


def test_azimuths_are_evenly_spaced_in_the_documented_frame():
    d = tilt_directions(NORMALS, tilt_deg=20.0, rings=2, azimuths=6, seed=3)  # (k, 12, 3)
    assert d.shape == (len(NORMALS), 12, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=2), 1.0, atol=1e-12)
    # tangential parts of one ring: consecutive ones 60 deg apart, turning about the normal
    tangential = d - np.einsum("kmi,ki->km", d, NORMALS)[..., None] * NORMALS[:, None]
    tangential /= np.linalg.norm(tangential, axis=2, keepdims=True)
    for ring in range(2):
        t = tangential[:, ring * 6:(ring + 1) * 6]
        step = np.einsum("kai,kai->ka", t, np.roll(t, -1, axis=1))
        np.testing.assert_allclose(step, np.cos(np.radians(60.0)), atol=1e-9)
        turn = np.einsum("kai,ki->ka", np.cross(t, np.roll(t, -1, axis=1)), NORMALS)
        assert np.all(turn > 0)
    # the first direction's phase is draw i of default_rng(seed), in [0, 60) deg from the frame's u
    u = np.eye(3)[np.argmin(np.abs(NORMALS), axis=1)]
    u -= np.einsum("ki,ki->k", u, NORMALS)[:, None] * NORMALS
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(NORMALS, u)
    phase = np.arctan2(np.einsum("ki,ki->k", tangential[:, 0], v), np.einsum("ki,ki->k", tangential[:, 0], u))
    expected = np.random.default_rng(3).random(len(NORMALS)) * np.radians(60.0)
    np.testing.assert_allclose(phase, expected, atol=1e-9)


def test_same_seed_same_bytes_other_seed_other_phases():
    points = np.zeros((len(NORMALS), 3))
    a = tilted_poses(points, NORMALS, scan_distance_mm=20.0, tilt_deg=25.0, seed=5)
    b = tilted_poses(points, NORMALS, scan_distance_mm=20.0, tilt_deg=25.0, seed=5)
    c = tilted_poses(points, NORMALS, scan_distance_mm=20.0, tilt_deg=25.0, seed=6)
    for x, y in zip(a, b):
        assert x.tobytes() == y.tobytes()
    assert not np.allclose(a[0], c[0])
    np.testing.assert_array_equal(a[2], c[2])  # same rings, other azimuths
    # a point's phase depends on its position only: a prefix of the input gives the prefix of the output
    head = tilt_directions(NORMALS[:4], tilt_deg=25.0, rings=2, azimuths=6, seed=5)
    full = tilt_directions(NORMALS, tilt_deg=25.0, rings=2, azimuths=6, seed=5)
    assert head.tobytes() == full[:4].tobytes()
    # the phases differ between the two seeds point by point
    first_a = tilt_directions(NORMALS, tilt_deg=25.0, rings=1, azimuths=6, seed=5)[:, 0]
    first_c = tilt_directions(NORMALS, tilt_deg=25.0, rings=1, azimuths=6, seed=6)[:, 0]
    assert np.all(np.linalg.norm(first_a - first_c, axis=1) > 1e-6)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"tilt_deg": 0.0}, "tilt_deg"),
        ({"tilt_deg": 91.0}, "tilt_deg"),
        ({"rings": 0}, "rings"),
        ({"azimuths": 0}, "azimuths"),
    ],
)
def test_directions_refuse_bad_parameters(kwargs, message):
    args = {"tilt_deg": 20.0, "rings": 2, "azimuths": 6, "seed": 0} | kwargs
    with pytest.raises(ValueError, match=message):
        tilt_directions(NORMALS, **args)


def test_poses_refuse_bad_shapes_and_normals():
    with pytest.raises(ValueError, match="normals"):
        tilt_directions(np.zeros((2, 3)), tilt_deg=20.0, rings=1, azimuths=1, seed=0)
    with pytest.raises(ValueError, match="normals"):
        tilt_directions(np.ones((2, 2)), tilt_deg=20.0, rings=1, azimuths=1, seed=0)
    with pytest.raises(ValueError, match="points"):
        tilted_poses(np.zeros((3, 3)), NORMALS, scan_distance_mm=20.0, tilt_deg=20.0)
    with pytest.raises(ValueError, match="scan_distance_mm"):
        tilted_poses(np.zeros_like(NORMALS), NORMALS, scan_distance_mm=0.0, tilt_deg=20.0)
    poses, owner, tilt = tilted_poses(np.zeros((0, 3)), np.zeros((0, 3)), scan_distance_mm=20.0, tilt_deg=20.0)
    assert poses.shape == (0, 4, 4) and owner.shape == (0,) and owner.dtype == np.int64 and tilt.shape == (0,)


@pytest.fixture(scope="module")
def roofed():
    part = _roofed_plate()
    return part, PartScene(part)


def _rescue(scene, part, points, normals, faces, **kwargs):
    args = dict(scan_distance_mm=20.0, sphere_radius_mm=2.0, tilt_deg=40.0, glance_max_deg=60.0) | kwargs
    return rescue_poses(scene, part, points, normals, faces, **args)


def test_rescue_refuses_a_tilt_beyond_the_glance_limit(roofed):
    part, scene = roofed
    points = np.array([[30.0, 30.0, 5.0]])
    faces, normals = _on_surface(part, points)
    with pytest.raises(ValueError, match=r"tilt_deg \(50.0\).*glance_max_deg \(45.0\)"):
        _rescue(scene, part, points, normals, faces, tilt_deg=50.0, glance_max_deg=45.0)
    with pytest.raises(ValueError, match="max_per_point"):
        _rescue(scene, part, points, normals, faces, max_per_point=0)
    with pytest.raises(ValueError, match="faces"):
        _rescue(scene, part, points, normals, np.array([0, 1]))


def test_rescue_sees_under_an_overhang_and_on_an_open_face(roofed):
    part, scene = roofed
    # under the roof's edge (occluded straight up) and in the open (valid straight up)
    points = np.array([[9.0, 0.0, 5.0], [-30.0, 30.0, 5.0]])
    faces, normals = _on_surface(part, points)
    np.testing.assert_array_equal(_own_reason(scene, part, points, faces, radius=2.0), [REASON_OCCLUDED, REASON_VALID])
    poses, owner, stats = _rescue(scene, part, points, normals, faces)
    np.testing.assert_array_equal(owner, [0, 1])
    reason = check_pose_validity(scene, part, poses, faces[owner], sphere_radius_mm=2.0, seed_point=points[owner])
    assert np.all(reason == REASON_VALID)
    # the preferred pose: the first valid one of the full list, smallest tilt then lowest azimuth
    every, every_owner, every_tilt = tilted_poses(points, normals, scan_distance_mm=20.0, tilt_deg=40.0)
    every_reason = check_pose_validity(scene, part, every, faces[every_owner], sphere_radius_mm=2.0, seed_point=points[every_owner])
    for i in range(2):
        first = np.flatnonzero((every_owner == i) & (every_reason == REASON_VALID))[0]
        np.testing.assert_array_equal(poses[i], every[first])
    assert every_tilt[np.flatnonzero((every_owner == 0) & (every_reason == REASON_VALID))[0]] == pytest.approx(20.0)
    assert stats.points == 2 and stats.rescued == 2 and stats.valid == 2 and stats.tried >= 2


def test_rescue_keeps_up_to_max_per_point_in_preference_order(roofed, monkeypatch):
    part, scene = roofed
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-15, 15, 40), rng.uniform(-15, 15, 40), np.full(40, 5.0)])
    faces, normals = _on_surface(part, points)
    poses, owner, stats = _rescue(scene, part, points, normals, faces, max_per_point=3, seed=2)
    every, every_owner, _ = tilted_poses(points, normals, scan_distance_mm=20.0, tilt_deg=40.0, seed=2)
    every_reason = check_pose_validity(scene, part, every, faces[every_owner], sphere_radius_mm=2.0, seed_point=points[every_owner])
    expected = np.concatenate([np.flatnonzero((every_owner == i) & (every_reason == REASON_VALID))[:3] for i in range(40)])
    np.testing.assert_array_equal(owner, every_owner[expected])
    np.testing.assert_array_equal(poses, every[expected])
    assert stats.valid == len(owner) and stats.rescued == len(np.unique(owner)) and stats.tried <= len(every)
    # batches of any size give the same bytes
    monkeypatch.setattr(tilt_module, "_BATCH_POINTS", 7)
    small_poses, small_owner, small_stats = _rescue(scene, part, points, normals, faces, max_per_point=3, seed=2)
    assert small_poses.tobytes() == poses.tobytes() and small_owner.tobytes() == owner.tobytes()
    assert small_stats == stats


def test_rescue_steps_away_from_a_wall_the_normal_camera_touches():
    part = _box_with_slot(width=30.0, depth=25.0)  # floor at z = -5, walls at x = +-15 up to z = 20
    assert part.is_watertight
    scene = PartScene(part)
    points = np.array([[12.0, 0.0, -5.0]])  # 3 mm from the wall: the 4 mm camera sphere 20 mm above it touches it
    faces, normals = _on_surface(part, points)
    assert _own_reason(scene, part, points, faces, radius=4.0)[0] == REASON_COLLISION
    poses, owner, stats = _rescue(scene, part, points, normals, faces, sphere_radius_mm=4.0, azimuths=8)
    np.testing.assert_array_equal(owner, [0])
    reason = check_pose_validity(scene, part, poses, faces[owner], sphere_radius_mm=4.0, seed_point=points[owner])
    assert reason[0] == REASON_VALID
    assert poses[0, 0, 3] < 12.0  # leaning away from the wall
    assert stats.rescued == 1


def test_rescue_finds_nothing_at_the_bottom_of_a_deep_narrow_slot():
    part = _box_with_slot(width=6.0, depth=35.0)  # floor at z = -15, every camera within 20 mm is in the slot
    scene = PartScene(part)
    points = np.array([[0.0, 0.0, -15.0], [1.0, 10.0, -15.0]])
    faces, normals = _on_surface(part, points)
    poses, owner, stats = _rescue(scene, part, points, normals, faces, sphere_radius_mm=4.0, tilt_deg=60.0, max_per_point=2)
    assert poses.shape == (0, 4, 4) and owner.shape == (0,) and owner.dtype == np.int64
    assert stats.tried == 2 * 12 and stats.valid == 0 and stats.rescued == 0


def test_rescue_finds_nothing_in_a_sealed_cavity():
    outer = trimesh.creation.box(extents=(60, 60, 60))
    cavity = trimesh.creation.box(extents=(40, 40, 40))
    cavity.invert()  # wound inward: a void inside the solid
    part = trimesh.util.concatenate([outer, cavity])
    scene = PartScene(part)
    points = np.array([[0.0, 0.0, -20.0]])  # the cavity's floor, facing up into the void
    faces, normals = _on_surface(part, points)
    np.testing.assert_allclose(normals, [[0, 0, 1.0]], atol=1e-12)
    assert _own_reason(scene, part, points, faces, radius=2.0)[0] == REASON_ENCLOSED
    poses, owner, stats = _rescue(scene, part, points, normals, faces)
    assert len(poses) == 0 and len(owner) == 0 and stats.tried == 12 and stats.rescued == 0
