"""Frustum, depth of view, glance angle and occlusion boundaries, placed either side."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from viewplan.geometry.raycast import PartScene
from viewplan.coverage.visibility import (
    CODE_DOV,
    CODE_FRUSTUM,
    CODE_GLANCE,
    CODE_PASS,
    ViewCriteria,
    assemble_measurable,
    build_face_blocks,
    cast_visibility_chunk,
    criteria_codes,
)

CRIT = ViewCriteria(fov_h_deg=120, fov_v_deg=90, dov_min_mm=18, dov_max_mm=22, glance_max_deg=60)
EPS = 1e-6
IDENTITY = np.eye(4)[None]  # camera at the origin looking along +Z (camera frame = part frame)


def _facing_camera(points: np.ndarray) -> np.ndarray:
    """Unit normals pointing from each point back to the origin."""
    return -points / np.linalg.norm(points, axis=1, keepdims=True)


def _codes(points, normals=None, crit=CRIT):
    points = np.asarray(points, dtype=float)
    normals = _facing_camera(points) if normals is None else np.asarray(normals, dtype=float)
    return criteria_codes(IDENTITY, points, normals, crit)[0]


def test_horizontal_and_vertical_frustum_edges():
    z = 20.0
    xh = z * math.tan(math.radians(60))
    yv = z * math.tan(math.radians(45))
    pts = [(xh * (1 - EPS), 0, z), (xh * (1 + EPS), 0, z), (-xh * (1 - EPS), 0, z), (-xh * (1 + EPS), 0, z),
           (0, yv * (1 - EPS), z), (0, yv * (1 + EPS), z), (0, -yv * (1 - EPS), z), (0, -yv * (1 + EPS), z)]
    # normals straight at -Z so the glance test (60 deg) does not interfere at the horizontal edge
    normals = np.tile([0, 0, -1.0], (len(pts), 1))
    crit = ViewCriteria(fov_h_deg=120, fov_v_deg=90, dov_min_mm=0, dov_max_mm=1e3, glance_max_deg=90)
    codes = _codes(pts, normals, crit)
    assert list(codes) == [CODE_PASS, CODE_FRUSTUM] * 4


def test_behind_the_camera_is_outside():
    assert _codes([(0, 0, -20.0)])[0] == CODE_FRUSTUM


@pytest.mark.parametrize("radial", [False, True])
def test_depth_of_view_edges(radial):
    crit = ViewCriteria(fov_h_deg=120, fov_v_deg=120, dov_min_mm=18, dov_max_mm=22, glance_max_deg=89, radial=radial)
    depths = [18 * (1 - EPS), 18 * (1 + EPS), 22 * (1 - EPS), 22 * (1 + EPS)]
    on_axis = [(0, 0, d) for d in depths]
    assert list(_codes(on_axis, crit=crit)) == [CODE_DOV, CODE_PASS, CODE_PASS, CODE_DOV]
    # off the axis the two readings differ: axial depth 20, distance 20 / cos(40 deg) = 26.1
    off = [(20 * math.tan(math.radians(40)), 0, 20.0)]
    normals = [(0, 0, -1.0)]
    code = _codes(off, normals, crit)[0]
    assert code == (CODE_DOV if radial else CODE_PASS)


def test_glance_angle_edges():
    p = np.array([[0, 0, 20.0]] * 2)
    tilt = [math.radians(60) * (1 - 1e-5), math.radians(60) * (1 + 1e-5)]
    normals = np.array([[math.sin(t), 0, -math.cos(t)] for t in tilt])
    crit = ViewCriteria(fov_h_deg=120, fov_v_deg=120, dov_min_mm=18, dov_max_mm=22, glance_max_deg=60)
    assert list(_codes(p, normals, crit)) == [CODE_PASS, CODE_GLANCE]
    # a face turned away from the camera
    assert _codes([(0, 0, 20.0)], [(0, 0, 1.0)], crit)[0] == CODE_GLANCE


def _tiny_triangles(centres: np.ndarray, normals: np.ndarray, size: float = 0.05) -> trimesh.Trimesh:
    """Small separate triangles with the given centroids and normals (an open 'part' of patches)."""
    verts, faces = [], []
    for i, (c, n) in enumerate(zip(centres, normals)):
        n = n / np.linalg.norm(n)
        a = np.cross(n, [1, 0, 0] if abs(n[0]) < 0.9 else [0, 1, 0])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        tri = np.array([c + size * a, c + size * (-0.5 * a + 0.866 * b), c + size * (-0.5 * a - 0.866 * b)])
        tri += c - tri.mean(axis=0)
        verts.extend(tri)
        faces.append([3 * i, 3 * i + 1, 3 * i + 2])
    m = trimesh.Trimesh(np.array(verts), np.array(faces), process=False)
    # orient each triangle to its intended normal
    flip = np.einsum("ij,ij->i", m.face_normals, normals) < 0
    f = m.faces.copy()
    f[flip] = f[flip][:, ::-1]
    return trimesh.Trimesh(m.vertices, f, process=False)


def test_ray_cast_chunk_agrees_with_codes_and_boundaries():
    z = 20.0
    xh = z * math.tan(math.radians(60))
    # spread sideways so no patch hides another
    centres = np.array([(xh * 0.999, 0, z), (xh * 1.001, 0, z), (0, 2, 17.9), (0, 4, 18.1), (0, 6, 21.9), (0, 8, 22.1)])
    normals = np.tile([0, 0, -1.0], (len(centres), 1))
    part = _tiny_triangles(centres, normals)
    crit = ViewCriteria(fov_h_deg=120, fov_v_deg=120, dov_min_mm=18, dov_max_mm=22, glance_max_deg=90)
    indptr, indices, stats = cast_visibility_chunk(PartScene(part), IDENTITY, build_face_blocks(part.triangles_center, part.face_normals, block_size=2), crit)
    assert list(indices) == [0, 3, 4]
    assert stats["candidates"] == 3


def test_face_behind_a_wall_is_never_measurable():
    wall = trimesh.creation.box(extents=(60, 60, 1), transform=trimesh.transformations.translation_matrix((0, 0, 10)))
    target = _tiny_triangles(np.array([[0, 0, 20.0], [25, 0, 20.0]]), np.array([[0, 0, -1.0], [0, 0, -1.0]]), size=0.5)
    part = trimesh.util.concatenate([wall, target])
    target_index = np.arange(len(wall.faces), len(part.faces))
    crit = ViewCriteria(fov_h_deg=120, fov_v_deg=120, dov_min_mm=18, dov_max_mm=22, glance_max_deg=60)
    # many cameras on the other side of the wall, all looking at the targets
    rng = np.random.default_rng(0)
    poses = np.tile(np.eye(4), (50, 1, 1))
    poses[:, :2, 3] = rng.uniform(-10, 10, size=(50, 2))
    poses[:, 2, 3] = rng.uniform(-2, 1, size=50)
    indptr, indices, _ = cast_visibility_chunk(PartScene(part), poses, build_face_blocks(part.triangles_center, part.face_normals), crit)
    assert not np.isin(target_index, indices).any()
    # without the wall the same cameras do see them
    indptr2, indices2, _ = cast_visibility_chunk(PartScene(target), poses, build_face_blocks(target.triangles_center, target.face_normals), crit)
    assert indices2.size > 0


def test_chunks_assemble_to_the_same_matrix():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=30.0)
    from viewplan.coverage.viewpoints import compute_poses

    poses = compute_poses(sphere, np.arange(0, len(sphere.faces), 5), scan_distance_mm=20.0)
    crit = ViewCriteria(fov_h_deg=120, fov_v_deg=120, dov_min_mm=15, dov_max_mm=30, glance_max_deg=60)
    scene = PartScene(sphere)
    blocks = build_face_blocks(sphere.triangles_center, sphere.face_normals)
    whole = assemble_measurable([cast_visibility_chunk(scene, poses, blocks, crit)[:2]], len(sphere.faces))
    parts = [cast_visibility_chunk(scene, poses[s : s + 7], blocks, crit)[:2] for s in range(0, len(poses), 7)]
    joined = assemble_measurable(parts, len(sphere.faces))
    assert (whole != joined).nnz == 0
    # ray batches bound a chunk's memory and change nothing: a few rays per batch, same matrix
    ip, ix, st = cast_visibility_chunk(scene, poses, blocks, crit, ray_batch=50)
    ip0, ix0, st0 = cast_visibility_chunk(scene, poses, blocks, crit)
    assert st["batches"] > st0["batches"] and st["candidates"] == st0["candidates"]
    np.testing.assert_array_equal(ip, ip0)
    np.testing.assert_array_equal(ix, ix0)
    # brute force on the codes: every measurable pair passes all geometric criteria
    codes = criteria_codes(poses, sphere.triangles_center, sphere.face_normals, crit)
    dense = whole.toarray().T
    assert np.all(codes[dense] == CODE_PASS)
    # on a convex sphere nothing is occluded: measurable == passes the cheap tests
    np.testing.assert_array_equal(dense, codes == CODE_PASS)
    # each seed's own face is measurable (it lies on the axis at the scanning distance)
    assert all(dense[j, s] for j, s in enumerate(np.arange(0, len(sphere.faces), 5)))
