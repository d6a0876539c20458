"""Candidates per unit area from the camera and the curvature, not from the face count."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from viewplan.geometry.refine import refine_mesh
from viewplan.coverage.sampling import SurfaceSpacing, footprint_side_mm, sample_candidate_points, thin_faces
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
    d_sphere = sample_candidate_points(sphere, SPACING, seed=0)[2]["density_per_mm2"]
    d_box = sample_candidate_points(box, SPACING, seed=0)[2]["density_per_mm2"]
    assert d_sphere > 3 * d_box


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
