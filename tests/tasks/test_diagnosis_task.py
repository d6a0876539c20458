"""The diagnosis task on a tmp run folder, through ``.fn`` (no Prefect engine)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import trimesh

from tasks import store
from tasks.recording import diagnosis as recording
from tasks.diagnosis import diagnose_task
from tasks.part import load_part_task
from tasks.viewpoints import check_validity_task, compute_poses_task, sample_surface_task, select_seeds_task
from tasks.visibility import assemble_visibility_task, cast_visibility_chunk_task, visibility_chunks
from viewplan.config import PlanConfig
from viewplan.constants import DIAGNOSIS_COLLISION, DIAGNOSIS_SLUGS
from viewplan.coverage.visibility import ViewCriteria


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict:
    """A 40 mm cube with a narrow 30 mm deep hole, planned stage by stage through ``.fn``."""
    tmp = tmp_path_factory.mktemp("diagnosis")
    block = trimesh.creation.box(extents=(40, 40, 40))
    hole = trimesh.creation.cylinder(radius=2.5, height=40, sections=24,
                                     transform=trimesh.transformations.translation_matrix((0, 0, 10.0)))
    path = tmp / "holed_cube.stl"
    block.difference(hole, engine="manifold").export(path)
    cfg = PlanConfig().updated(sampling={"rule": "faces", "seed_fraction": 1.0, "topup": False}, mesh={"max_edge_mm": 4.0})
    cam = cfg.camera
    run_dir = str(tmp / "run")
    mesh_opts = {**cfg.mesh.model_dump(), "max_edge_mm_resolved": cfg.mesh.max_edge_mm}
    part = load_part_task.fn(run_dir, str(path), store.hash_file(path), mesh_opts, cam.scan_distance_mm)
    samples = sample_surface_task.fn(run_dir, part, cfg.sampling.rule, cfg.sampling.seed_fraction,
                                     cfg.candidate_spacing(), cfg.seed)
    seeds = select_seeds_task.fn(run_dir, part, samples, cfg.sampling.rule)
    poses = compute_poses_task.fn(run_dir, part, seeds, cam.scan_distance_mm)
    validity = check_validity_task.fn(run_dir, part, seeds, poses, cam.sphere_radius_mm)
    criteria = ViewCriteria.from_camera(cam).__dict__
    chunks = [cast_visibility_chunk_task.fn(run_dir, part, poses, validity, span, criteria)
              for span in visibility_chunks(validity["meta"]["valid"], cfg.visibility.chunk_viewpoints)]
    visibility = assemble_visibility_task.fn(run_dir, part, validity, chunks)
    args = (run_dir, part, seeds, poses, validity, visibility, cam.model_dump())
    return {"tmp": tmp, "args": args, "part": part, "visibility": visibility, "diagnosis": diagnose_task.fn(*args)}


def test_reason_per_face_beside_the_matrix(run):
    ref = run["diagnosis"]
    assert ref["stage"] == "diagnosis" and Path(ref["path"]).parent == Path(run["visibility"]["path"]).parent
    a = store.read_artifact(ref)
    measurable = store.read_artifact(run["visibility"], ["measurable_face"])["measurable_face"]
    assert a["reason"].dtype == np.uint8 and a["reason"].shape == measurable.shape
    assert (a["reason"][measurable] == 0).all() and (a["reason"][~measurable] > 0).all()
    assert (a["best_candidate"][measurable] == -1).all()
    assert store.verify_artifact(ref, deep=True)


def test_attributes_summarise_and_suggest(run):
    attrs = store.read_attrs(run["diagnosis"])
    lineage, info = attrs["lineage"], attrs["attrs"]
    assert set(lineage["inputs"]) == {"part", "seeds", "poses", "validity", "visibility"}
    reason = store.read_artifact(run["diagnosis"], ["reason"])["reason"]
    area = store.read_artifact(run["part"], ["face_area"])["face_area"]
    assert info["uncovered_area_pct"] == pytest.approx(100 * area[reason > 0].sum() / area.sum())
    assert sum(r["area_pct"] for r in info["summary"]) == pytest.approx(info["uncovered_area_pct"])
    slugs = {r["slug"] for r in info["summary"]}
    assert DIAGNOSIS_SLUGS[DIAGNOSIS_COLLISION] in slugs  # the hole's bottom: the sphere does not fit
    assert all(r["sentence"] for r in info["summary"])
    changes = {h["change"] for h in info["what_would_help"]}
    assert {"camera.dov_min_mm/dov_max_mm", "camera.glance_max_deg", "camera.sphere_radius_mm"} <= changes
    assert all("would cover" in h["sentence"] for h in info["what_would_help"])
    assert run["diagnosis"]["meta"]["uncovered_area_pct"] == pytest.approx(info["uncovered_area_pct"])


def test_same_inputs_same_artifact(run):
    again = diagnose_task.fn(*run["args"])
    assert (again["key"], again["hash"]) == (run["diagnosis"]["key"], run["diagnosis"]["hash"])
    other_camera = {**run["args"][-1], "glance_max_deg": 70.0}
    other = diagnose_task.fn(*run["args"][:-1], other_camera)
    assert other["key"] != run["diagnosis"]["key"]


def test_recording_shows_a_layer_per_reason(run):
    rec = rr.RecordingStream("viewplan-test-diagnosis")
    out = run["tmp"] / "diagnosis.rrd"
    rec.save(str(out))
    recording.log_diagnosis(rec, run["part"], run["diagnosis"])
    rec.flush()
    assert out.stat().st_size > 0
    assert recording.DIAGNOSIS_SLUGS is DIAGNOSIS_SLUGS


def test_the_matrix_stage_shows_its_work_known_from_its_start(run):
    from tasks.progress import read_records

    recs = [r for r in read_records(run["args"][0]) if r["what"] == "visibility matrix"]
    assert recs and recs[0]["total"] > 0 and recs[-1]["final"]
    assert {r["total"] for r in recs} == {recs[0]["total"]}  # the estimate made before the first chunk holds
    assert recs[-1]["done"] == recs[-1]["total"] and [r["done"] for r in recs] == sorted(r["done"] for r in recs)
