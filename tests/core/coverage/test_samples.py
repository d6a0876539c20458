"""Coverage samples: the surface as the unit of coverage, independent of the tessellation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from viewplan.config import CameraConfig, PlanConfig
from viewplan.coverage.samples import estimate_sample_count, face_values, sample_coverage
from viewplan.coverage.visibility import ViewCriteria, build_face_blocks, cast_visibility_chunk
from viewplan.coverage.viewpoints import compute_poses
from viewplan.geometry.raycast import PartScene
from viewplan.geometry.refine import refine_mesh


def _sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=3, radius=40.0)


def _box() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(60.0, 40.0, 20.0))


def test_samples_are_blue_noise_with_their_area_shares():
    mesh = _sphere()
    s = sample_coverage(mesh, 2.0, seed=3)
    d, _ = cKDTree(s.point).query(s.point, k=2)
    assert d[:, 1].min() >= 2.0 - 1e-9  # no two closer than the spacing
    gaps, _ = cKDTree(s.point).query(trimesh.sample.sample_surface(mesh, 4000, seed=1)[0])
    assert gaps.max() < 2.0 * 2.0  # and no hole much wider than it
    assert s.area.sum() == pytest.approx(mesh.area, rel=1e-12)
    per_face = np.add.reduceat(s.face_weight, s.face_indptr[:-1])
    np.testing.assert_allclose(per_face, mesh.area_faces, rtol=1e-12)
    assert (s.area > 0).all() and np.allclose(np.linalg.norm(s.normal, axis=1), 1.0)
    np.testing.assert_allclose(s.normal, mesh.face_normals[s.face])
    assert s.face_unit.shape == (len(mesh.faces),)


def test_same_seed_same_samples_byte_for_byte():
    mesh = _box()
    a, b = sample_coverage(mesh, 1.5, seed=7), sample_coverage(mesh, 1.5, seed=7)
    for name in ("point", "face", "area", "face_unit", "face_indptr", "face_sample", "face_weight"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    c = sample_coverage(mesh, 1.5, seed=8)
    assert c.point.tobytes() != a.point.tobytes()


@pytest.mark.parametrize("make", [_box, _sphere])
def test_samples_per_mm2_do_not_follow_the_tessellation(make):
    """The same surface refined to ~10x the faces: the same samples per mm^2 (within 3 %)."""
    mesh = make()
    fine, _ = refine_mesh(mesh, max_edge_mm=float(np.sqrt(mesh.area / len(mesh.faces) / 10.0) * 1.6))
    assert len(fine.faces) >= 8 * len(mesh.faces)
    a, b = sample_coverage(mesh, 1.0, seed=0), sample_coverage(fine, 1.0, seed=0)
    assert b.count / fine.area == pytest.approx(a.count / mesh.area, rel=0.03)
    est = estimate_sample_count(mesh.area, 1.0)
    assert 0.85 < a.count / est < 1.15


def test_what_a_pose_measures_does_not_follow_the_tessellation():
    """The area a pose measures (its samples' shares) on a box and on the box refined ~10x agree within 4 %."""
    cam = CameraConfig(dov_min_mm=15.0, dov_max_mm=25.0)
    criteria = ViewCriteria.from_camera(cam)
    mesh = _box()
    fine, _ = refine_mesh(mesh, max_edge_mm=3.0)
    measured = []
    for m in (mesh, fine):
        s = sample_coverage(m, 0.8, seed=0)
        top = int(np.argmax(m.triangles_center[:, 2] + 1e-6 * m.triangles_center[:, 0]))  # a face of the top
        pose = compute_poses(m, np.array([top]), scan_distance_mm=20.0, seed_point=np.array([[0.0, 0.0, 10.0]]))
        blocks = build_face_blocks(s.point, s.normal, face=s.face)
        indptr, idx, _ = cast_visibility_chunk(PartScene(m), pose, blocks, criteria)
        measured.append(float(s.area[idx].sum()))
    assert measured[0] > 100.0
    assert measured[1] == pytest.approx(measured[0], rel=0.04)


def test_face_values_integrate_by_area():
    mesh = _box()
    s = sample_coverage(mesh, 2.0, seed=1)
    flag = (s.point[:, 2] > 9.0).astype(float)  # the top's samples
    per_face = face_values(s.face_indptr, s.face_sample, s.face_weight, flag)
    assert per_face.sum() == pytest.approx(float(s.area[flag > 0].sum()))
    top = mesh.triangles_center[:, 2] > 9.0
    np.testing.assert_allclose(per_face[top], mesh.area_faces[top])


def test_bad_spacing_is_refused():
    with pytest.raises(ValueError, match="sample_spacing_mm"):
        sample_coverage(_box(), 0.0)
    with pytest.raises(Exception, match="sample_spacing_mm"):
        PlanConfig.model_validate({"coverage": {"sample_spacing_mm": -1.0}})


def test_the_default_spacing_is_tied_to_the_camera():
    c = PlanConfig()
    assert c.sample_spacing_mm() == pytest.approx(c.coverage.spacing_fraction * c.footprint_mm())
    assert c.curved_sample_spacing_mm() == pytest.approx(c.coverage.curved_ratio * c.sample_spacing_mm())
    wide = c.updated(camera={"scan_distance_mm": 40.0, "dov_min_mm": 36.0, "dov_max_mm": 44.0, "sphere_radius_mm": 4.0})
    assert wide.sample_spacing_mm() == pytest.approx(2 * c.sample_spacing_mm())
    assert c.updated(coverage={"unit": "faces"}).sample_spacing_mm() is None


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_thinning_keeps_exactly_the_points_no_earlier_kept_point_drops(seed):
    """`samples._thin` (cell lists, pruned neighbours, a record per kept point) against a brute force:
    visited in order, a point is kept iff no kept point before it lies closer than the spacing on
    its side; a dropped point's owner is such a point. Points on a lattice of the spacing itself put
    many of them on cell faces, where the neighbour pruning's rounding margin matters."""
    from viewplan.coverage.samples import _thin

    rng = np.random.default_rng(seed)
    spacing = 0.7
    grid = np.stack(np.meshgrid(*[np.arange(6) * spacing] * 3, indexing="ij"), -1).reshape(-1, 3)
    points = np.concatenate([rng.uniform(0, 6, (1500, 3)), grid + 1e-13 * rng.standard_normal(grid.shape)])
    normals = rng.standard_normal(points.shape)
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    visit = rng.permutation(points.shape[0])
    kept, owner = _thin(points, normals, spacing, visit)

    tree = cKDTree(points)
    expect = np.zeros(points.shape[0], dtype=bool)
    for i in visit:
        near = np.asarray(tree.query_ball_point(points[i], spacing), dtype=np.int64)
        near = near[expect[near]]
        close = np.einsum("ij,ij->i", points[near] - points[i], points[near] - points[i]) < spacing * spacing
        expect[i] = not np.any(close & (normals[near] @ normals[i] > 0.0))
    assert np.array_equal(kept, expect)
    assert np.array_equal(owner[kept], np.flatnonzero(kept))
    dropped = np.flatnonzero(~kept)
    assert kept[owner[dropped]].all()
    d2 = np.einsum("ij,ij->i", points[owner[dropped]] - points[dropped], points[owner[dropped]] - points[dropped])
    assert (d2 < spacing * spacing).all()
    assert (np.einsum("ij,ij->i", normals[owner[dropped]], normals[dropped]) > 0).all()
