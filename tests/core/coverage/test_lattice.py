"""Dense points tied to space, not to the faces: a jittered lattice projected on the surface."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from viewplan.coverage.lattice import lattice_points, lattice_spacing_mm
from viewplan.coverage.samples import sample_coverage
from viewplan.coverage.candidate_points import SurfaceSpacing, sample_candidate_points
from viewplan.geometry.refine import refine_mesh


def _refined(mesh: trimesh.Trimesh, factor: float = 10.0) -> trimesh.Trimesh:
    fine, _ = refine_mesh(mesh, max_edge_mm=float(np.sqrt(mesh.area / len(mesh.faces) / factor) * 1.6))
    assert len(fine.faces) >= 0.8 * factor * len(mesh.faces)
    return fine


def test_points_are_area_uniform_on_the_surface():
    box = trimesh.creation.box(extents=(10.0, 20.0, 30.0))
    points, face, visit = lattice_points(box, 50_000, seed=1)
    assert points.shape[0] == pytest.approx(50_000, rel=0.02)
    # every face gets its share of the points by area (12 faces, ~4,000 points each)
    share = np.bincount(face, minlength=len(box.faces)) / (box.area_faces / box.area * points.shape[0])
    assert np.abs(share - 1.0).max() < 0.05
    # each point lies on its face
    tri = box.triangles[face]
    off = np.einsum("ij,ij->i", points - tri[:, 0], box.face_normals[face])
    assert np.abs(off).max() < 1e-9
    assert np.array_equal(np.sort(visit), np.arange(points.shape[0]))


@pytest.mark.parametrize("make", [lambda: trimesh.creation.box(extents=(60.0, 40.0, 20.0)),
                                  lambda: trimesh.creation.icosphere(subdivisions=2, radius=30.0)])
def test_the_same_surface_refined_gets_the_same_points(make):
    """Refining moves no surface: the same points (to rounding), the same order, on other faces."""
    mesh = make()
    fine = _refined(mesh)
    a, fa, va = lattice_points(mesh, 20_000, seed=4)
    b, fb, vb = lattice_points(fine, 20_000, seed=4)
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, atol=1e-9)
    assert np.array_equal(va, vb)
    assert not np.array_equal(fa, fb)  # other faces, the same points


def test_samples_and_candidates_do_not_follow_the_tessellation():
    """What the thinning keeps is the same on the refined surface: samples, their areas, the candidates."""
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
    fine = _refined(mesh)
    a, b = sample_coverage(mesh, 2.0, curved_spacing_mm=1.0, seed=2), sample_coverage(fine, 2.0, curved_spacing_mm=1.0,
                                                                                     seed=2)
    assert a.count == b.count
    np.testing.assert_allclose(a.point, b.point, atol=1e-9)
    assert a.area.sum() == pytest.approx(b.area.sum(), rel=1e-12)
    spacing = SurfaceSpacing(6.0, 2.0, 45.0, min_count=400)
    pa, _, ia = sample_candidate_points(mesh, spacing, seed=2)
    pb, _, ib = sample_candidate_points(fine, spacing, seed=2)
    assert pa.shape == pb.shape and ia["filled"] == ib["filled"]
    np.testing.assert_allclose(pa, pb, atol=1e-9)


def test_seeded_byte_for_byte_and_other_seeds_other_points():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
    a, b = lattice_points(mesh, 5_000, seed=9), lattice_points(mesh, 5_000, seed=9)
    for x, y in zip(a, b):
        assert x.tobytes() == y.tobytes()
    c = lattice_points(mesh, 5_000, seed=10)
    assert c[0].shape != a[0].shape or c[0].tobytes() != a[0].tobytes()
    d = lattice_points(mesh, 5_000, seed=9, stream=1)
    assert d[0].shape != a[0].shape or d[0].tobytes() != a[0].tobytes()


def test_both_sides_of_a_wall_thinner_than_the_band_keep_their_density():
    count = 20_000
    slab = trimesh.creation.box(extents=(40.0, 40.0, 0.05))
    h = lattice_spacing_mm(slab.area, count)
    assert 0.05 < h / 2  # the two faces are inside one band
    points, face, _ = lattice_points(slab, count, seed=0)
    top = slab.face_normals[face][:, 2] > 0.9
    bottom = slab.face_normals[face][:, 2] < -0.9
    # each face keeps its whole band but the wall's inside, which goes to the nearer face: h - t/2 of it
    expected = 40.0 * 40.0 * (h - 0.05 / 2) / h**3
    assert top.sum() == pytest.approx(expected, rel=0.03)
    assert bottom.sum() == pytest.approx(expected, rel=0.03)


def test_a_part_too_far_from_its_origin_is_refused():
    far = trimesh.creation.box(extents=(10.0, 10.0, 10.0))
    far.apply_translation((1e7, 0.0, 0.0))
    with pytest.raises(ValueError, match="lattice cells"):
        lattice_points(far, 10_000, seed=0)


@pytest.mark.parametrize("case", range(8))
def test_density_holds_in_any_pose(case):
    """Turned and moved in the lattice (random poses), a box still gets count / area points per mm^2 per side."""
    rng = np.random.default_rng(case)
    box = trimesh.creation.box(extents=(30.0, 20.0, 10.0))
    axis = rng.normal(size=3)
    t = trimesh.transformations.rotation_matrix(rng.uniform(0.0, 2 * np.pi), axis / np.linalg.norm(axis))
    t[:3, 3] = rng.uniform(-50.0, 50.0, size=3)
    box.apply_transform(t)
    points, face, _ = lattice_points(box, 30_000, seed=3)
    assert points.shape[0] == pytest.approx(30_000, rel=0.03)
    local = np.round(box.face_normals @ t[:3, :3], 6)  # the faces' normals back in the box's frame: six sides
    for k in range(3):
        for sign in (-1, 1):
            side = np.flatnonzero(np.abs(local[:, k] - sign) < 1e-4)
            got = np.isin(face, side).sum()
            assert got == pytest.approx(box.area_faces[side].sum() / box.area * points.shape[0], rel=0.06)


def test_the_samplings_write_their_share_of_work_from_the_band_on_without_changing_a_point():
    import threading

    mesh = trimesh.creation.icosphere(subdivisions=5, radius=30.0)
    share = np.zeros(1)
    seen: list[float] = []
    stop = threading.Event()

    def watch() -> None:
        while not stop.wait(0.0005):
            seen.append(float(share[0]))

    thread = threading.Thread(target=watch)
    thread.start()
    told = lattice_points(mesh, 400_000, seed=3, share=share, share_range=(0.2, 0.6))
    stop.set()
    thread.join()
    quiet = lattice_points(mesh, 400_000, seed=3)
    assert all(np.array_equal(a, b) for a, b in zip(told, quiet))  # reported, never acted on
    assert share[0] == 0.6 and seen == sorted(seen) and all(0.0 <= s <= 0.6 for s in seen)
    assert any(0.2 < s < 0.6 for s in seen)  # the band moves the share face by face, before the call returns
    for sample in (lambda sh: sample_coverage(mesh, 2.0, seed=1, share=sh),
                   lambda sh: sample_candidate_points(mesh, SurfaceSpacing(4.0, 2.0, 45.0), seed=1, share=sh)):
        sh = np.zeros(1)
        sample(sh)
        assert sh[0] == 1.0  # the whole estimated work, at the end


@pytest.mark.parametrize("shape", ["sphere", "walls"])
def test_the_band_found_on_two_threads_gives_the_one_threads_points(shape, monkeypatch):
    import viewplan.coverage.lattice as lattice_module

    if shape == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=20.0)
    else:  # two walls thinner than the band, the split plane between and through them
        mesh = trimesh.util.concatenate([trimesh.creation.box(extents=(0.05, 30.0, 20.0)),
                                         trimesh.creation.box(extents=(40.0, 0.05, 20.0))])
    monkeypatch.setattr(lattice_module, "BAND_SPLIT_MIN_COUNT", 10**12)
    one = lattice_points(mesh, 30_000, seed=4)
    monkeypatch.setattr(lattice_module, "BAND_SPLIT_MIN_COUNT", 0)
    monkeypatch.setattr(lattice_module, "_HALF_SHARE", 0.05)  # the halves' tables grow as they fill
    two = lattice_points(mesh, 30_000, seed=4)
    assert len(one[0]) > 20_000
    for a, b in zip(one, two):
        assert np.array_equal(a, b)
