"""Why faces are not covered: analytic parts built to fail each criterion.

Each part is planned with the study's camera (d 20 mm, DoV [18, 22] mm, 120 deg
fields of view, glance 60 deg, sphere 4 mm): every face a seed where the test is
about the geometry (narrow hole, roof), only chosen seeds where it is about the
camera (a pocket floor beyond the depth of view, box sides seen edge-on, the far
end of a bar), and the visibility stage decides which faces are measurable.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from viewplan.constants import (
    DIAGNOSIS_COLLISION,
    DIAGNOSIS_COVERED,
    DIAGNOSIS_DOV,
    DIAGNOSIS_FRUSTUM,
    DIAGNOSIS_GLANCE,
    DIAGNOSIS_NAMES,
    DIAGNOSIS_OCCLUDED,
    DIAGNOSIS_SLUGS,
)
from viewplan.diagnosis import OWN_POSE, diagnose_uncovered, summarise_diagnosis, what_would_help
from viewplan.geometry.raycast import PartScene
from viewplan.geometry.refine import refine_mesh
from viewplan.coverage.viewpoints import check_pose_validity, compute_poses
from viewplan.coverage.visibility import ViewCriteria, build_face_blocks, cast_visibility_chunk

D_MM, R_MM = 20.0, 4.0
CRIT = ViewCriteria(fov_h_deg=120, fov_v_deg=120, dov_min_mm=18, dov_max_mm=22, glance_max_deg=60)


def _box(extents, centre) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(centre))


def _part(mesh: trimesh.Trimesh, max_edge_mm: float) -> trimesh.Trimesh:
    mesh, _ = refine_mesh(mesh, max_edge_mm=max_edge_mm)
    assert mesh.is_watertight
    return mesh


def _plan(mesh: trimesh.Trimesh, seed_index: np.ndarray | None = None, criteria: ViewCriteria = CRIT):
    """Candidates, validity, measurability and the diagnosis, as the pipeline computes them."""
    scene = PartScene(mesh)
    seeds = np.arange(len(mesh.faces)) if seed_index is None else np.asarray(seed_index, dtype=np.int64)
    poses = compute_poses(mesh, seeds, scan_distance_mm=D_MM)
    reason = check_pose_validity(scene, mesh, poses, seeds, sphere_radius_mm=R_MM)
    blocks = build_face_blocks(mesh.triangles_center, mesh.face_normals)
    _, indices, _ = cast_visibility_chunk(scene, poses[reason == 0], blocks, criteria)
    measurable = np.zeros(len(mesh.faces), dtype=bool)
    measurable[indices] = True
    diag, detail = diagnose_uncovered(mesh, scene, poses, reason, seeds, measurable, criteria,
                                      sphere_radius_mm=R_MM, scan_distance_mm=D_MM)
    return {"scene": scene, "seeds": seeds, "poses": poses, "reason": reason, "measurable": measurable,
            "diag": diag, "detail": detail}


def _faces(mesh, *, normal, where) -> np.ndarray:
    """Faces whose unit normal is ``normal`` and whose centroids satisfy ``where``."""
    n = np.asarray(mesh.face_normals)
    c = np.asarray(mesh.triangles_center)
    sel = (n @ np.asarray(normal, dtype=float) > 0.999) & where(c)
    idx = np.flatnonzero(sel)
    assert idx.size > 0, "the test part has no such faces"
    return idx


@pytest.fixture(scope="module")
def narrow_hole():
    """A 40 mm cube with a 5 mm wide hole 30 mm deep: the camera sphere (4 mm) cannot go down it."""
    block = _box((40, 40, 40), (0, 0, 0))
    hole = trimesh.creation.cylinder(radius=2.5, height=40, sections=24,
                                     transform=trimesh.transformations.translation_matrix((0, 0, 10.0)))
    mesh = _part(block.difference(hole, engine="manifold"), 4.0)
    return mesh, _plan(mesh)


def test_bottom_of_a_deep_narrow_hole_is_reachable_only_by_colliding_poses(narrow_hole):
    mesh, plan = narrow_hole
    bottom = _faces(mesh, normal=(0, 0, 1), where=lambda c: np.abs(c[:, 2] + 10.0) < 1e-6)
    assert not plan["measurable"][bottom].any()
    assert (plan["diag"][bottom] == DIAGNOSIS_COLLISION).all()
    # covered faces are 0, every uncovered face has a reason
    assert (plan["diag"][plan["measurable"]] == DIAGNOSIS_COVERED).all()
    assert (plan["diag"][~plan["measurable"]] > 0).all()


def test_smaller_sphere_would_cover_the_hole_bottom(narrow_hole):
    mesh, plan = narrow_hole
    bottom = _faces(mesh, normal=(0, 0, 1), where=lambda c: np.abs(c[:, 2] + 10.0) < 1e-6)
    helps = what_would_help(mesh, plan["scene"], plan["poses"], plan["reason"], plan["seeds"], plan["detail"], CRIT,
                            sphere_radius_mm=R_MM, sphere_factors=(0.5, 0.125))
    by_radius = {h["value"]: h for h in helps if h["change"] == "camera.sphere_radius_mm"}
    assert set(by_radius) == {2.0, 0.5}
    # the bottom is a fan of 24 faces whose centroids lie 1.65 mm off the axis of the 2.5 mm hole:
    # their poses 20 mm above have 0.83 mm of clearance, so a 2 mm sphere still collides ...
    assert by_radius[2.0]["area_mm2"] < 0.01 * mesh.area_faces[bottom].sum()
    # ... and a 0.5 mm sphere does not: those poses become valid and see the whole bottom
    assert by_radius[0.5]["area_mm2"] >= 0.99 * mesh.area_faces[bottom].sum()
    assert "a camera sphere radius of 0.5 mm would cover" in by_radius[0.5]["sentence"]
    # the gain is real: re-plan with the smaller sphere and the bottom is measurable
    seeds = plan["seeds"]
    reason2 = check_pose_validity(plan["scene"], mesh, plan["poses"], seeds, sphere_radius_mm=0.5)
    blocks = build_face_blocks(mesh.triangles_center, mesh.face_normals)
    _, idx, _ = cast_visibility_chunk(plan["scene"], plan["poses"][reason2 == 0], blocks, CRIT)
    assert np.isin(bottom, idx).all()


@pytest.fixture(scope="module")
def roof():
    """A slab with a 40 mm square roof plate 4 mm above it on a pillar: the floor under the roof is hidden.

    The floor's own poses (20 mm up) are free, 14 mm above the roof, but look through
    it; cameras beside the roof see under its edge only within 7 mm of it.
    """
    base = _box((60, 60, 10), (0, 0, 5))  # floor at z = 10
    pillar = _box((10, 10, 5), (0, 0, 12))
    plate = _box((40, 40, 2), (0, 0, 15))  # z from 14 to 16
    solid = base.union(pillar, engine="manifold").union(plate, engine="manifold")
    mesh = _part(solid, 4.0)
    return mesh, _plan(mesh)


def test_floor_under_a_roof_is_occluded(roof):
    mesh, plan = roof
    ring = lambda c: (np.abs(c[:, 2] - 10.0) < 1e-6) & (np.maximum(np.abs(c[:, 0]), np.abs(c[:, 1])) < 11)
    floor = _faces(mesh, normal=(0, 0, 1), where=ring)
    assert not plan["measurable"][floor].any()
    assert (plan["diag"][floor] == DIAGNOSIS_OCCLUDED).all()
    # the floor's own would-be pose is free (8 mm above the roof) but its ray is blocked
    slot = np.searchsorted(plan["detail"]["uncovered_index"], floor)
    assert not plan["detail"]["own_pose_sees"][slot].any()


@pytest.fixture(scope="module")
def pocket():
    """An 80 x 80 x 30 block with a 40 x 40 pocket 4 mm deep, seeded only on the top around the pocket.

    The pocket is wide enough for the camera, but no seed lies in it: every camera
    that sees the floor is 24 mm above it, beyond the 22 mm end of the depth of view.
    """
    block = _box((80, 80, 30), (0, 0, -15))
    cut = _box((40, 40, 10), (0, 0, 1))  # z from -4 to 6
    mesh = _part(block.difference(cut, engine="manifold"), 3.0)
    c, n = np.asarray(mesh.triangles_center), np.asarray(mesh.face_normals)
    top = np.flatnonzero((n[:, 2] > 0.999) & (np.abs(c[:, 2]) < 1e-6))
    return mesh, _plan(mesh, top)


def test_pocket_floor_beyond_every_depth_of_view(pocket):
    mesh, plan = pocket
    floor = _faces(mesh, normal=(0, 0, 1), where=lambda c: np.abs(c[:, 2] + 4.0) < 1e-6)
    assert not plan["measurable"][floor].any()
    assert (plan["diag"][floor] == DIAGNOSIS_DOV).all()
    # their own poses (16 mm above the floor ... inside the wide pocket) are free and would see them
    slot = np.searchsorted(plan["detail"]["uncovered_index"], floor)
    assert plan["detail"]["own_pose_sees"][slot].all()


def test_wider_depth_of_view_covers_the_pocket_floor(pocket):
    mesh, plan = pocket
    floor = _faces(mesh, normal=(0, 0, 1), where=lambda c: np.abs(c[:, 2] + 4.0) < 1e-6)
    helps = what_would_help(mesh, plan["scene"], plan["poses"], plan["reason"], plan["seeds"], plan["detail"], CRIT,
                            sphere_radius_mm=R_MM)
    dov = next(h for h in helps if h["change"] == "camera.dov_min_mm/dov_max_mm")
    assert dov["value"] == [15.0, 25.0]
    assert dov["sentence"].startswith("a depth of view of [15, 25] mm would cover")
    # a floor face whose centroid is within the field of view of a top camera, 24 mm below it, is gained
    wide = ViewCriteria(120, 120, 15, 25, 60)
    blocks = build_face_blocks(mesh.triangles_center, mesh.face_normals)
    valid = plan["poses"][plan["reason"] == 0]
    _, idx, _ = cast_visibility_chunk(plan["scene"], valid, blocks, wide)
    really = np.setdiff1d(np.intersect1d(idx, np.flatnonzero(~plan["measurable"])), [])
    assert np.isin(floor, really).mean() > 0.9
    # what_would_help counts only pairs it examined: never more than the real gain
    assert dov["area_mm2"] <= mesh.area_faces[really].sum() + 1e-9
    assert dov["area_mm2"] >= 0.9 * mesh.area_faces[floor].sum()


@pytest.fixture(scope="module")
def box_seen_from_top():
    """A 60 x 60 x 20 box seeded only on its top face."""
    mesh = _part(_box((60, 60, 20), (0, 0, -10)), 2.0)
    c, n = np.asarray(mesh.triangles_center), np.asarray(mesh.face_normals)
    top = np.flatnonzero(n[:, 2] > 0.999)
    return mesh, _plan(mesh, top)


def test_side_faces_near_the_top_are_seen_only_edge_on(box_seen_from_top):
    mesh, plan = box_seen_from_top
    # side faces whose centroids are within 1.5 mm below the top edge: in every top camera's
    # frustum and depth of view (20-21.5 mm below it) but facing away from it
    band = _faces(mesh, normal=(1, 0, 0), where=lambda c: c[:, 2] > -1.5)
    assert not plan["measurable"][band].any()
    assert (plan["diag"][band] == DIAGNOSIS_GLANCE).all()
    # lower on the side they are beyond the depth of view too, which comes first
    low = _faces(mesh, normal=(1, 0, 0), where=lambda c: (c[:, 2] < -3.0) & (c[:, 2] > -8.0))
    assert (plan["diag"][low] == DIAGNOSIS_DOV).all()


def test_far_end_of_a_bar_is_outside_every_frustum():
    bar = _part(_box((200, 20, 20), (0, 0, 0)), 4.0)
    c, n = np.asarray(bar.triangles_center), np.asarray(bar.face_normals)
    seeds = np.flatnonzero((n[:, 2] > 0.999) & (c[:, 0] < -60))
    plan = _plan(bar, seeds)
    far = np.flatnonzero(c[:, 0] > 60)
    assert (plan["diag"][far] == DIAGNOSIS_FRUSTUM).all()
    # their own poses would see them: the faces are uncovered only for want of nearby seeds
    slot = np.searchsorted(plan["detail"]["uncovered_index"], far)
    assert plan["detail"]["own_pose_sees"][slot].all()
    seed_help = next(h for h in what_would_help(bar, plan["scene"], plan["poses"], plan["reason"], seeds,
                                                plan["detail"], CRIT, sphere_radius_mm=R_MM)
                     if h["change"] == "sampling.seed_fraction")
    assert seed_help["bound"] == "upper" and seed_help["area_mm2"] >= bar.area_faces[far].sum()


def test_scanning_distance_outside_the_depth_of_view_is_named():
    mesh = _part(_box((30, 30, 30), (0, 0, 0)), 5.0)
    crit = ViewCriteria(120, 120, 25, 30, 60)  # d = 20 mm is nearer than the DoV
    plan = _plan(mesh, criteria=crit)
    assert not plan["measurable"].any()
    assert (plan["diag"] == DIAGNOSIS_DOV).all()
    assert (plan["detail"]["best_candidate"] >= 0).any() or (plan["detail"]["best_candidate"] == OWN_POSE).any()


def test_fully_covered_part_has_no_reasons():
    mesh = _part(trimesh.creation.icosphere(subdivisions=3, radius=30.0), 6.0)
    plan = _plan(mesh)
    assert plan["measurable"].all()
    assert (plan["diag"] == 0).all() and plan["diag"].dtype == np.uint8
    assert summarise_diagnosis(plan["diag"], mesh.area_faces, mesh.triangles_center) == []
    assert what_would_help(mesh, plan["scene"], plan["poses"], plan["reason"], plan["seeds"], plan["detail"], CRIT,
                           sphere_radius_mm=R_MM) == []


def test_summary_adds_up_and_says_where(narrow_hole):
    mesh, plan = narrow_hole
    area = mesh.area_faces
    rows = summarise_diagnosis(plan["diag"], area, mesh.triangles_center)
    assert rows, "the narrow hole leaves faces uncovered"
    uncovered_pct = 100 * area[plan["diag"] > 0].sum() / area.sum()
    assert sum(r["area_pct"] for r in rows) == pytest.approx(uncovered_pct)
    assert [r["area_mm2"] for r in rows] == sorted((r["area_mm2"] for r in rows), reverse=True)
    top = rows[0]
    assert top["code"] == DIAGNOSIS_COLLISION and top["slug"] == DIAGNOSIS_SLUGS[DIAGNOSIS_COLLISION]
    # the hole is on the z axis: the colliding faces lie near it
    assert np.hypot(*top["near_mm"][:2]) < 5.0
    pct, rest = top["sentence"].split(" % of the surface is ", 1)
    assert float(pct) == pytest.approx(top["area_pct"], abs=0.05)
    assert rest.startswith(DIAGNOSIS_NAMES[DIAGNOSIS_COLLISION]) and " mm (" in rest
    with_labels = summarise_diagnosis(plan["diag"], area, mesh.triangles_center, labels=np.zeros(len(area), int))
    assert with_labels[0]["label"] == "body 0" and with_labels[0]["label_share"] == pytest.approx(1.0)


def test_bad_shapes_are_named(narrow_hole):
    mesh, plan = narrow_hole
    args = (mesh, plan["scene"], plan["poses"], plan["reason"], plan["seeds"], plan["measurable"], CRIT)
    kw = {"sphere_radius_mm": R_MM, "scan_distance_mm": D_MM}
    with pytest.raises(ValueError, match="candidate_poses"):
        diagnose_uncovered(mesh, plan["scene"], plan["poses"][:, :3], *args[3:], **kw)
    with pytest.raises(ValueError, match="candidate_reason"):
        diagnose_uncovered(*args[:3], plan["reason"][:-1], *args[4:], **kw)
    with pytest.raises(ValueError, match="seed_index"):
        diagnose_uncovered(*args[:4], plan["seeds"][:-1], *args[5:], **kw)
    with pytest.raises(ValueError, match="measurable_face"):
        diagnose_uncovered(*args[:5], plan["measurable"][:-1], CRIT, **kw)
    with pytest.raises(ValueError, match="labels"):
        summarise_diagnosis(plan["diag"], mesh.area_faces, mesh.triangles_center, labels=np.zeros(3, int))
