"""A finished plan's record (`tasks.plan_record`): served only while everything it names is unchanged.

A run folder made here by hand (artifacts written by the store, their segments, a lineage, a
summary, output files) stands for a finished plan: the record is found while nothing changed,
and any change the cache would see (the part's bytes, a setting, the units stated, a cell file,
the code) gives another key, while any change to what the plan left (an artifact edited or
removed, a segment, an output file edited, deleted or added, the store's link) leaves the plan
to its flow.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from tasks import store
from tasks.plan_record import (code_digest, discard_plan_record, find_cached_plan, plan_key, record_path,
                               write_plan_record)
from viewplan.config import PlanConfig, load_config

LINES = ["estimate: 336 faces, ...", "warning: part is 2.0 mm across: --units in?"]


def _finished_plan(tmp_path: Path) -> tuple[Path, Path, dict]:
    """(out, run folder, summary) of a plan of two stages, as its flow leaves them."""
    out = tmp_path / "runs"
    shared = out / ".viewplan" / "artifacts" / "part-0123456789ab"
    run_dir = out / "part-0123456789ab-cafe0123"
    shared.mkdir(parents=True)
    run_dir.mkdir(parents=True)
    (run_dir / "artifacts").symlink_to(os.path.relpath(shared, run_dir), target_is_directory=True)
    lineage = []
    for stage, key, n in (("part", "k1", 10), ("tour", "k2", 2000)):
        ref = store.write_artifact(run_dir, stage, key, {"a": np.arange(n)}, attrs={"finished": 1.0})
        Path(ref["path"]).with_suffix(".rrd").write_bytes(b"segment " + stage.encode())
        lineage.append({"artifact": stage, "path": f"artifacts/{Path(ref['path']).name}", "task": stage, "key": key,
                        "content_hash": ref["hash"], "finished": 1.0})
    (run_dir / "lineage.json").write_text(json.dumps({"artifacts": lineage}, indent=2))
    (run_dir / "toolpath.json").write_text("{}\n")
    (run_dir / "masks").mkdir()
    (run_dir / "masks" / "stop0001_vp000001.png").write_bytes(b"png")
    summary = {"run_dir": str(run_dir), "part_sha256": "ab" * 32, "stage_seconds": {"part": 0.5, "tour": 1.5},
               "cached_stages": [], "report": str(run_dir / "report.html"), "wall_seconds": 9.0}
    on_disk = {k: v for k, v in summary.items() if k not in ("report", "wall_seconds")}
    (run_dir / "summary.json").write_text(json.dumps({**on_disk, "method1_count": 3}, indent=2) + "\n")
    return out, run_dir, summary


@pytest.fixture
def recorded(tmp_path):
    out, run_dir, summary = _finished_plan(tmp_path)
    assert write_plan_record(out, "k" * 32, summary, LINES) == record_path(out, "k" * 32)
    return out, run_dir, summary


def _found(out: Path):
    return find_cached_plan(out, "k" * 32)


def test_a_recorded_plan_is_found_with_its_lines_and_the_summary_of_a_fully_cached_run(recorded):
    out, run_dir, summary = recorded
    plan = _found(out)
    assert plan is not None and plan.run_dir == run_dir and plan.console == LINES
    assert plan.summary == {**{k: v for k, v in summary.items() if k != "wall_seconds"},
                            "cached_stages": ["part", "tour"]}
    plan.restore_summary()  # summary.json as a fully cached flow run writes it: every stage cached, the rest as it was
    written = json.loads((run_dir / "summary.json").read_text())
    assert written["cached_stages"] == ["part", "tour"] and written["method1_count"] == 3
    assert list(written) == ["run_dir", "part_sha256", "stage_seconds", "cached_stages", "method1_count"]
    before = (run_dir / "summary.json").stat().st_mtime_ns
    _found(out).restore_summary()  # already that text: not written again
    assert (run_dir / "summary.json").stat().st_mtime_ns == before
    (run_dir / "summary.json").write_text("{}")  # an edited summary is the one file put back by content
    _found(out).restore_summary()
    assert json.loads((run_dir / "summary.json").read_text()) == written


@pytest.mark.parametrize("change", [
    "artifact bytes", "artifact touched", "artifact removed", "segment removed", "segment edited",
    "output edited", "output deleted", "output added", "lineage edited", "store link moved", "record corrupt",
])
def test_anything_the_plan_left_that_changed_leaves_the_plan_to_its_flow(recorded, change):
    out, run_dir, _ = recorded
    tour = next((run_dir / "artifacts").glob("tour-*.zarr"))
    if change == "artifact bytes":
        chunk = next(p for p in sorted(tour.rglob("*")) if p.is_file() and p.name != "zarr.json")
        chunk.write_bytes(bytes(b ^ 1 for b in chunk.read_bytes()))
    elif change == "artifact touched":
        os.utime(tour / "zarr.json", ns=(1, 1))
    elif change == "artifact removed":
        shutil.rmtree(tour)
    elif change == "segment removed":
        tour.with_suffix(".rrd").unlink()
    elif change == "segment edited":
        tour.with_suffix(".rrd").write_bytes(b"another segment")
    elif change == "output edited":
        (run_dir / "toolpath.json").write_text('{"stops": []}\n')
    elif change == "output deleted":
        (run_dir / "masks" / "stop0001_vp000001.png").unlink()
    elif change == "output added":
        (run_dir / "masks" / "stop0002_vp000002.png").write_bytes(b"png")
    elif change == "lineage edited":
        (run_dir / "lineage.json").write_text((run_dir / "lineage.json").read_text() + "\n")
    elif change == "store link moved":
        other = out / ".viewplan" / "artifacts" / "other"
        shutil.copytree((run_dir / "artifacts").resolve(), other, symlinks=True)
        (run_dir / "artifacts").unlink()
        (run_dir / "artifacts").symlink_to(os.path.relpath(other, run_dir), target_is_directory=True)
    else:
        record_path(out, "k" * 32).write_text("{not json")
    assert _found(out) is None


def test_no_record_for_another_key_or_after_a_discard(recorded):
    out, _, _ = recorded
    assert find_cached_plan(out, "j" * 32) is None
    discard_plan_record(out, "k" * 32)
    assert _found(out) is None
    discard_plan_record(out, "k" * 32)  # nothing there: no error


def test_a_plan_whose_artifact_changed_before_it_was_recorded_is_not_recorded(tmp_path):
    out, run_dir, summary = _finished_plan(tmp_path)
    os.utime(next((run_dir / "artifacts").glob("part-*.zarr")) / "zarr.json", ns=(1, 1))  # not as verified
    assert write_plan_record(out, "k" * 32, summary, LINES) is None
    assert not record_path(out, "k" * 32).exists()


def test_a_new_record_of_a_run_folder_replaces_that_folders_others(recorded):
    out, run_dir, summary = recorded
    assert write_plan_record(out, "n" * 32, summary, LINES) is not None
    assert sorted(p.name for p in record_path(out, "n").parent.iterdir()) == ["n" * 32 + ".json"]


def test_the_key_is_the_part_its_settings_the_units_stated_the_cell_files_the_code_and_the_out_folder(tmp_path):
    part = tmp_path / "p.stl"
    trimesh.creation.box((10, 10, 10)).export(part)
    config = PlanConfig()
    key = plan_key(part, "a" * 64, config, tmp_path / "runs", code="c1")
    assert plan_key(part, "a" * 64, PlanConfig(), tmp_path / "runs", code="c1") == key
    toml = tmp_path / "mm.toml"
    toml.write_text('[mesh]\nunits = "mm"\n')  # the default's value, stated: the part stage's inch hint differs
    stated = load_config(toml)
    assert stated.mesh.units == config.mesh.units
    plate = tmp_path / "plate.stl"
    trimesh.creation.box((50, 50, 5)).export(plate)
    cell = config.updated(robot={"model": "ur5e", "objects": [{"name": "plate", "mesh": str(plate), "frame": "part"}]})
    cell_key = plan_key(part, "a" * 64, cell, tmp_path / "runs", code="c1")
    others = [
        plan_key(tmp_path / "q.stl", "a" * 64, config, tmp_path / "runs", code="c1"),
        plan_key(part, "b" * 64, config, tmp_path / "runs", code="c1"),
        plan_key(part, "a" * 64, config.updated(seed=config.seed + 1), tmp_path / "runs", code="c1"),
        plan_key(part, "a" * 64, config.updated(execution={"memory_gb": 5.0}), tmp_path / "runs", code="c1"),
        plan_key(part, "a" * 64, stated, tmp_path / "runs", code="c1"),
        plan_key(part, "a" * 64, config, tmp_path / "other", code="c1"),
        plan_key(part, "a" * 64, config, tmp_path / "runs", code="c2"),
        cell_key,
    ]
    assert len({key, *others}) == len(others) + 1
    trimesh.creation.box((60, 50, 5)).export(plate)  # the fixture edited in place
    assert plan_key(part, "a" * 64, cell, tmp_path / "runs", code="c1") != cell_key


def test_the_code_digest_sees_every_source_and_data_file_but_the_caches(tmp_path):
    for folder in ("viewplan", "tasks", "flows", "rerun_blueprints"):
        (tmp_path / folder / "__pycache__").mkdir(parents=True)
        (tmp_path / folder / "a.py").write_text("x = 1\n")
    (tmp_path / "rerun_blueprints" / "plan.rbl").write_bytes(b"layout")
    digest = code_digest(tmp_path)
    (tmp_path / "viewplan" / "__pycache__" / "a.nbi").write_bytes(b"numba's cache")
    assert code_digest(tmp_path) == digest
    for path, data in (("flows/a.py", "x = 2\n"), ("rerun_blueprints/plan.rbl", "other"), ("tasks/b.py", "")):
        (tmp_path / path).write_text(data)
        assert code_digest(tmp_path) != digest
        digest = code_digest(tmp_path)
    assert code_digest() != code_digest(tmp_path)  # the project's own
