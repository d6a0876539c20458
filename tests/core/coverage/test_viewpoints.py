"""Poses, collision and occlusion on analytic shapes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from viewplan.constants import REASON_COLLISION, REASON_INSIDE, REASON_OCCLUDED, REASON_VALID
from viewplan.geometry.raycast import PartScene
from viewplan.coverage.viewpoints import (
    check_pose_validity,
    compute_poses,
    rotation_to_axis,
    sample_surface_points,
    select_seed_faces,
)


@pytest.fixture(scope="module")
def sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=3, radius=30.0)


def test_poses_at_scan_distance_looking_at_seed(sphere):
    seeds = np.arange(len(sphere.faces))
    poses = compute_poses(sphere, seeds, scan_distance_mm=20.0)
    centroid = sphere.triangles_center[seeds]
    normal = sphere.face_normals[seeds]
    origin = poses[:, :3, 3]
    np.testing.assert_allclose(np.linalg.norm(origin - centroid, axis=1), 20.0, rtol=1e-12)
    # +Z of the camera points from the origin to the seed centroid
    look = (centroid - origin) / 20.0
    np.testing.assert_allclose(poses[:, :3, 2], look, atol=1e-12)
    np.testing.assert_allclose(poses[:, :3, 2], -normal, atol=1e-12)
    r = poses[:, :3, :3]
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    np.testing.assert_array_equal(poses[:, 3], np.broadcast_to([0, 0, 0, 1.0], (len(seeds), 4)))


@pytest.mark.parametrize("goal", [(0, 0, -1.0), (0, 0, 1.0), (1.0, 0, 0), (0, 1.0, 0), (1e-12, 0, -1.0)])
def test_rotation_handles_parallel_and_antiparallel(goal):
    g = np.asarray(goal, dtype=float)
    g /= np.linalg.norm(g)
    m = rotation_to_axis(g[None])[0]
    assert np.all(np.isfinite(m))
    np.testing.assert_allclose(m @ [0, 0, 1.0], g, atol=1e-9)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(m) == pytest.approx(1.0)


def test_sampling_is_seeded_and_on_the_surface(sphere):
    a, fa = sample_surface_points(sphere, 500, seed=3)
    b, fb = sample_surface_points(sphere, 500, seed=3)
    c, _ = sample_surface_points(sphere, 500, seed=4)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(fa, fb)
    assert not np.array_equal(a, c)
    # each point lies on the plane of its face
    n = sphere.face_normals[fa]
    d = np.einsum("ij,ij->i", a - sphere.triangles[fa][:, 0], n)
    np.testing.assert_allclose(d, 0.0, atol=1e-9)
    seeds = select_seed_faces(fa)
    assert np.all(np.diff(seeds) > 0)
    assert set(seeds) == set(fa)


def test_sphere_poses_are_all_valid(sphere):
    scene = PartScene(sphere)
    seeds = np.arange(0, len(sphere.faces), 7)
    poses = compute_poses(sphere, seeds, scan_distance_mm=20.0)
    reason = check_pose_validity(scene, sphere, poses, seeds, sphere_radius_mm=4.0)
    assert np.all(reason == REASON_VALID)


def _box_with_slot(width: float) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=(80, 80, 40))
    slot = trimesh.creation.box(extents=(width, 60, 30), transform=trimesh.transformations.translation_matrix((0, 0, 10.01)))
    return box.difference(slot, engine="manifold")


def test_seed_in_narrow_slot_collides():
    part = _box_with_slot(6.0)  # narrower than the camera sphere's 8 mm diameter
    assert part.is_watertight
    scene = PartScene(part)
    c = part.triangles_center
    n = part.face_normals
    # faces on the slot floor: z = 20 - 30 + 10.01 = -4.99, facing up, |x| < 3
    floor = np.flatnonzero((np.abs(c[:, 2] + 4.99) < 1e-6) & (n[:, 2] > 0.99) & (np.abs(c[:, 0]) < 3))
    assert floor.size > 0
    poses = compute_poses(part, floor, scan_distance_mm=20.0)
    reason = check_pose_validity(scene, part, poses, floor, sphere_radius_mm=4.0)
    assert np.all(reason == REASON_COLLISION)


def test_seed_behind_an_overhang_is_occluded():
    # a ground block and a floating roof above part of it: seeds under the roof see the roof first
    ground = trimesh.creation.box(extents=(100, 100, 10))
    roof = trimesh.creation.box(extents=(40, 40, 2), transform=trimesh.transformations.translation_matrix((0, 0, 15)))
    part = trimesh.util.concatenate([ground, roof])
    scene = PartScene(part)
    c, n = part.triangles_center, part.face_normals
    top = np.flatnonzero((np.abs(c[:, 2] - 5) < 1e-9) & (n[:, 2] > 0.99))
    poses = compute_poses(part, top, scan_distance_mm=20.0)
    reason = check_pose_validity(scene, part, poses, top, sphere_radius_mm=1.0)
    # the ground's top faces are two triangles spanning the whole top: their centroids are under the roof
    under = (np.abs(c[top, 0]) < 20) & (np.abs(c[top, 1]) < 20)
    assert np.any(under)
    assert np.all(np.isin(reason[under], [REASON_OCCLUDED, REASON_COLLISION, REASON_INSIDE]))


def test_origin_inside_the_part_is_rejected():
    # seeds on the inner wall of a hollow shell point into the cavity... build an inward pose by hand:
    box = trimesh.creation.box(extents=(100, 100, 100))
    scene = PartScene(box)
    poses = np.eye(4)[None].copy()  # origin at the centre, 50 mm from every wall
    reason = check_pose_validity(scene, box, poses, np.array([0]), sphere_radius_mm=4.0)
    assert reason[0] == REASON_INSIDE
