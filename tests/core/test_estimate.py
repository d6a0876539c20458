"""The size guard's estimate: what a plan will build, before building it."""

from __future__ import annotations

import time

import numpy as np
import pytest
import trimesh

from viewplan.config import PlanConfig
from viewplan.errors import InputError
from viewplan.estimate import (
    PlanTooLargeError,
    check_plan_size,
    estimate_plan_for_mesh,
    estimate_refined_faces,
)
from viewplan.geometry.refine import refine_mesh


def sphere(radius_mm: float, subdivisions: int = 3) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius_mm)


#: the study's coverage rule with the refinement it needs (faces smaller than the footprint)
FACES = PlanConfig().updated(coverage={"unit": "faces"}, mesh={"max_edge_mm": "auto"})


def test_the_18_m_sphere_is_refused_in_a_second_with_the_estimate_and_the_remedy():
    mesh = sphere(9000.0)  # 1,280 faces, 18 m across: under the implausible-size limit of 1,000 scan distances
    assert len(mesh.faces) == 1280
    t0 = time.perf_counter()
    with pytest.raises(PlanTooLargeError) as info:
        check_plan_size(mesh, PlanConfig())
    assert time.perf_counter() - t0 < 1.0
    text = str(info.value)
    assert isinstance(info.value, InputError) and "\n" not in text
    for phrase in ("1,280 faces", "M coverage samples", "candidates", "rays", "GiB", "execution.memory_gb = 6",
                   "coverage.sample_spacing_mm", "spacing", "footprint"):
        assert phrase in text, (phrase, text)
    assert "mesh.max_edge_mm" not in text  # no refinement by default: nothing to coarsen there


def test_the_18_m_sphere_under_the_faces_rule_names_the_refinement():
    with pytest.raises(PlanTooLargeError) as info:
        check_plan_size(sphere(9000.0), FACES)
    text = str(info.value)
    for phrase in ("1,280 faces", "M faces", "mesh.max_edge_mm", "footprint"):
        assert phrase in text, (phrase, text)


def test_a_small_part_is_within_the_default_budget():
    estimate = check_plan_size(sphere(30.0), PlanConfig())
    assert estimate.refusal() is None
    assert 0.5 < estimate.peak_gib < PlanConfig().execution.memory_gb
    assert estimate.describe().startswith("estimate: ") and "\n" not in estimate.describe()


def test_the_work_limit_refuses_on_its_own():
    config = PlanConfig().updated(execution={"max_rays": 1000, "memory_gb": 4096})
    with pytest.raises(PlanTooLargeError, match="execution.max_rays"):
        check_plan_size(sphere(30.0), config)
    unlimited = PlanConfig().updated(execution={"max_rays": None})
    assert check_plan_size(sphere(30.0), unlimited).max_rays is None


def test_estimate_scales_with_area():
    """Twice the radius (4x the area): about 4x the refined faces, candidates, rays and per-face memory."""
    small, big = (estimate_plan_for_mesh(sphere(r), FACES) for r in (200.0, 400.0))
    assert small.refined_faces > len(sphere(200.0).faces)  # refined: the faces are longer than 2.4 mm
    for name in ("refined_faces", "candidates", "rays"):
        ratio = getattr(big, name) / getattr(small, name)
        assert 3.5 < ratio < 4.5, (name, ratio)
    assert big.peak_gib > small.peak_gib


def test_estimate_scales_with_spacing():
    """Half the curved spacing: 4x the candidates and rays; a coarser refinement: fewer faces."""
    base = FACES
    fine = base.updated(sampling={"curved_spacing_fraction": base.sampling.curved_spacing_fraction / 2})
    mesh = sphere(200.0)
    a, b = estimate_plan_for_mesh(mesh, base), estimate_plan_for_mesh(mesh, fine)
    assert b.candidates / a.candidates == pytest.approx(4.0, rel=0.01)
    assert b.rays / a.rays == pytest.approx(4.0, rel=0.01)
    coarse = estimate_plan_for_mesh(mesh, base.updated(mesh={"max_edge_mm": 4.8}))
    assert coarse.refined_faces / a.refined_faces == pytest.approx(0.25, rel=0.15)
    off = estimate_plan_for_mesh(mesh, base.updated(mesh={"max_edge_mm": "off"}))
    assert off.refined_faces == len(mesh.faces) and off.max_edge_mm is None


def test_the_study_rule_takes_its_seed_fraction_of_the_faces():
    config = PlanConfig().updated(sampling={"rule": "faces"}, mesh={"max_edge_mm": "off"})
    mesh = sphere(30.0)
    assert estimate_plan_for_mesh(mesh, config).candidates == int(np.ceil(0.1 * len(mesh.faces)))


@pytest.mark.parametrize("radius_mm, max_edge_mm", [(30.0, 2.4), (60.0, 2.4), (30.0, 1.2)])
def test_refined_faces_within_the_calibrated_band(radius_mm, max_edge_mm):
    """The estimate against `refine_mesh` itself: 0.85-1.34 of it on the reference parts; here 0.8-1.6."""
    mesh = sphere(radius_mm, subdivisions=2)
    tri = mesh.triangles
    longest = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2).max(axis=1)
    estimated = estimate_refined_faces(mesh.area_faces, longest, max_edge_mm)
    measured = len(refine_mesh(mesh, max_edge_mm=max_edge_mm)[0].faces)
    assert 0.8 <= estimated / measured <= 1.6, (estimated, measured)


def test_faces_shorter_than_the_limit_are_left_alone():
    mesh = sphere(30.0, subdivisions=4)  # longest edges 2.4-2.5 mm
    tri = mesh.triangles
    longest = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2).max(axis=1)
    assert estimate_refined_faces(mesh.area_faces, longest, 2.6) == len(mesh.faces)
    assert estimate_refined_faces(mesh.area_faces, longest, 2.4) > len(mesh.faces)
    assert estimate_refined_faces(mesh.area_faces, longest, None) == len(mesh.faces)
    with pytest.raises(ValueError, match="must be \\(f,\\)"):
        estimate_refined_faces(mesh.area_faces, longest[:-1], 2.4)
