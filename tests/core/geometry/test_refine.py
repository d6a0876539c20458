"""Refinement keeps the surface: closed, same area and volume, every edge under the limit."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from viewplan.config import CameraConfig
from viewplan.geometry.mesh import load_part, mesh_content_hash
from viewplan.geometry.refine import REFINE_METHOD, default_max_edge_for, default_max_edge_mm, refine_mesh


def edge_lengths(mesh: trimesh.Trimesh) -> np.ndarray:
    return np.linalg.norm(mesh.vertices[mesh.edges_unique[:, 0]] - mesh.vertices[mesh.edges_unique[:, 1]], axis=1)


def sliver_box() -> trimesh.Trimesh:
    """A 40 x 4 x 4 mm bar: 12 long thin triangles, like a CAD export."""
    m = trimesh.creation.box(extents=(40.0, 4.0, 4.0))
    return trimesh.Trimesh(m.vertices, m.faces, process=False)


def assert_same_surface(before: trimesh.Trimesh, after: trimesh.Trimesh, max_edge: float) -> None:
    assert after.is_watertight and after.is_winding_consistent
    assert edge_lengths(after).max() <= max_edge * (1 + 1e-12)
    assert after.area == pytest.approx(before.area, rel=1e-3)
    assert after.volume == pytest.approx(before.volume, rel=1e-3)
    # much tighter in fact: no vertex moves
    assert abs(after.area / before.area - 1) < 1e-9 and abs(after.volume / before.volume - 1) < 1e-9
    assert (after.area_faces > 0).all()


@pytest.mark.parametrize("max_edge", [5.0, 1.0, 0.37])
def test_box_refined(max_edge):
    m = sliver_box()
    out, info = refine_mesh(m, max_edge_mm=max_edge)
    assert_same_surface(m, out, max_edge)
    assert info["method"] == REFINE_METHOD
    assert info["faces_before"] == 12 and info["faces_after"] == len(out.faces) > 12
    assert info["max_edge_after_mm"] <= max_edge
    assert abs(info["area_change_rel"]) < 1e-3 and abs(info["volume_change_rel"]) < 1e-3


def test_curved_surface_refined():
    s = trimesh.creation.icosphere(subdivisions=2, radius=20.0)
    out, _ = refine_mesh(s, max_edge_mm=2.0)
    assert_same_surface(s, out, 2.0)


def test_several_bodies_refined():
    a = sliver_box()
    b = trimesh.creation.icosphere(subdivisions=1, radius=5.0)
    b.apply_translation((50.0, 0, 0))
    m = trimesh.util.concatenate([a, b])
    out, _ = refine_mesh(m, max_edge_mm=1.5)
    assert_same_surface(m, out, 1.5)
    assert out.body_count == 2


def test_fine_mesh_untouched_and_deterministic():
    s = trimesh.creation.icosphere(subdivisions=3, radius=5.0)
    out, info = refine_mesh(s, max_edge_mm=10.0)
    assert info["faces_after"] == info["faces_before"] and info["passes"] == 0
    one, _ = refine_mesh(sliver_box(), max_edge_mm=0.8)
    two, _ = refine_mesh(sliver_box(), max_edge_mm=0.8)
    assert mesh_content_hash(one.vertices, one.faces) == mesh_content_hash(two.vertices, two.faces)


def test_flips_make_fewer_faces_on_slivers():
    m = sliver_box()
    with_flips, _ = refine_mesh(m, max_edge_mm=1.0)
    without, _ = refine_mesh(m, max_edge_mm=1.0, flip=False)
    assert_same_surface(m, without, 1.0)
    assert len(with_flips.faces) < len(without.faces)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_limit_rejected(bad):
    with pytest.raises(ValueError, match="max_edge_mm"):
        refine_mesh(sliver_box(), max_edge_mm=bad)


def test_default_max_edge_from_the_camera():
    # the study's camera: 0.6 x the 4 mm depth of view
    assert default_max_edge_mm() == pytest.approx(2.4)
    assert default_max_edge_for(CameraConfig()) == pytest.approx(2.4)
    # a zero-wide depth of view falls back on the footprint (3.5 % of 2 d tan 60 deg)
    assert default_max_edge_mm(dov_min_mm=20.0, dov_max_mm=20.0) == pytest.approx(0.035 * 40 * np.tan(np.radians(60)))
    # scales with the camera
    assert default_max_edge_mm(scan_distance_mm=40, dov_min_mm=36, dov_max_mm=44) == pytest.approx(4.8)
    with pytest.raises(ValueError, match="dov_min_mm"):
        default_max_edge_mm(dov_min_mm=30.0, dov_max_mm=20.0)


@pytest.mark.shared
def test_nist_block_refined(shared_parts):
    part = load_part(shared_parts / "nist_ftc06_block.stl")
    limit = default_max_edge_mm()
    out, info = refine_mesh(part.mesh, max_edge_mm=limit)
    assert_same_surface(part.mesh, out, limit)
    assert info["faces_before"] == 69194 and info["faces_after"] > 3 * info["faces_before"]
