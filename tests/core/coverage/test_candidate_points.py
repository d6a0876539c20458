"""Candidates per unit area from the camera and the curvature, not from the face count."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from viewplan.geometry.refine import refine_mesh
from viewplan.coverage.candidate_points import SurfaceSpacing, footprint_side_mm, sample_candidate_points, thin_faces
from viewplan.coverage.viewpoints import sample_surface_points, select_seed_faces

SPACING = SurfaceSpacing(flat_mm=12.0, curved_mm=3.0, turn_full_deg=60.0)


def _box() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(120.0, 80.0, 60.0))


def test_footprint_of_the_study_camera():
    # 120 deg field of view at 20 mm: 69.3 mm; the 60 deg glance limit gives the same diameter
    assert footprint_side_mm(20.0, 120.0, 120.0, 60.0) == pytest.approx(69.282, abs=1e-3)
    assert footprint_side_mm(20.0, 60.0, 120.0, 80.0) == pytest.approx(2 * 20 * np.tan(np.radians(30)))


def test_density_per_area_does_not_follow_the_face_count():
    coarse = _box()
    fine, _ = refine_mesh(coarse, max_edge_mm=4.0)  # the same box, about 4x finer than any useful mesh of it
    assert len(fine.faces) > 100 * len(coarse.faces)
    counts = []
    for mesh in (coarse, fine):
        pts, face_index, info = sample_candidate_points(mesh, SPACING, seed=1)
        counts.append(pts.size // 3)
        # on the surface and on the faces they name
        _, dist, tri = trimesh.proximity.closest_point(mesh, pts)
        assert np.max(dist) < 1e-6
    assert abs(counts[1] - counts[0]) / counts[0] < 0.08, counts


def test_denser_where_the_normal_turns():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=8.0)  # curvature radius below the flat spacing
    box = trimesh.creation.box(extents=(200.0, 200.0, 200.0))  # flat but for its edges
    # the sphere holds some 25 candidates: its density is taken over five seeds (2.8x the box's on average)
    d_sphere = np.mean([sample_candidate_points(sphere, SPACING, seed=k)[2]["density_per_mm2"] for k in range(5)])
    d_box = sample_candidate_points(box, SPACING, seed=0)[2]["density_per_mm2"]
    assert d_sphere > 2.4 * d_box


def test_poisson_spacing_holds_and_is_seeded():
    box = _box()
    a = sample_candidate_points(box, SPACING, seed=4)
    b = sample_candidate_points(box, SPACING, seed=4)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    from scipy.spatial import cKDTree

    d, _ = cKDTree(a[0]).query(a[0], k=2)
    assert d[:, 1].min() >= SPACING.curved_mm - 1e-9


def test_the_study_rule_still_gives_a_tenth_of_the_faces():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
    _, face_index = sample_surface_points(mesh, int(round(0.1 * len(mesh.faces))), seed=0)
    assert face_index.size == round(0.1 * len(mesh.faces))
    seeds = select_seed_faces(face_index)
    assert 0.08 * len(mesh.faces) < seeds.size <= 0.1 * len(mesh.faces)


def test_thin_faces_keeps_them_apart():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
    kept = thin_faces(mesh, np.arange(len(mesh.faces)), 5.0, seed=0)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(mesh.triangles_center[kept]).query(mesh.triangles_center[kept], k=2)
    assert d[:, 1].min() >= 5.0 and kept.size > 50
    assert thin_faces(mesh, np.zeros(0, dtype=int), 5.0).size == 0


def test_bad_spacing_is_refused():
    with pytest.raises(ValueError, match="curved"):
        SurfaceSpacing(flat_mm=2.0, curved_mm=3.0, turn_full_deg=60.0)


def test_a_small_part_gets_at_least_the_floor_and_a_large_one_is_untouched():
    small = trimesh.creation.box(extents=(30.0, 20.0, 10.0))  # about 110 candidates at SPACING (its edges)
    floored = SurfaceSpacing(flat_mm=12.0, curved_mm=3.0, turn_full_deg=60.0, min_count=600)
    plain = sample_candidate_points(small, SPACING, seed=2)
    pts, face_index, info = sample_candidate_points(small, floored, seed=2)
    assert plain[0].shape[0] < 200
    assert face_index.size >= 600 and pts.shape == (face_index.size, 3)
    assert info["min_count"] == 600 and info["filled"] == face_index.size - plain[1].size
    assert 0 < info["fill_mm"] < SPACING.curved_mm
    # the points the spacings gave all stay, first; the fill is on the surface, on the faces it names
    assert np.array_equal(pts[: plain[1].size], plain[0]) and np.array_equal(face_index[: plain[1].size], plain[1])
    on_face = trimesh.triangles.closest_point(small.triangles[face_index], pts)
    assert np.max(np.linalg.norm(on_face - pts, axis=1)) < 1e-6
    # blue noise: no fill point closer than the fill spacing to any other point
    from scipy.spatial import cKDTree

    d, _ = cKDTree(pts).query(pts[plain[1].size:], k=2)
    assert d[:, 1].min() >= info["fill_mm"] - 1e-9
    # spread over the part by area: each of the six sides holds its share within a third
    share = np.bincount(np.argmax(np.abs(small.face_normals[face_index]), axis=1), minlength=3) / face_index.size
    expected = np.array([2 * 200.0, 2 * 300.0, 2 * 600.0]) / small.area  # faces normal to x, y, z
    assert np.all(np.abs(share - expected) < expected / 3), (share, expected)
    # same seed, same bytes
    again = sample_candidate_points(small, floored, seed=2)
    assert np.array_equal(again[0], pts) and np.array_equal(again[1], face_index)
    # a part that already has the floor's count samples exactly as without it
    box = _box()
    a = sample_candidate_points(box, SPACING, seed=3)
    b = sample_candidate_points(box, SurfaceSpacing(12.0, 3.0, 60.0, min_count=a[1].size), seed=3)
    assert np.array_equal(a[0], b[0]) and b[2]["filled"] == 0 and b[2]["fill_mm"] == 0.0


def test_a_negative_floor_is_refused():
    with pytest.raises(ValueError, match="min_count"):
        SurfaceSpacing(flat_mm=12.0, curved_mm=3.0, turn_full_deg=60.0, min_count=-1)
