"""Faults at any point, through the real command line on the demo part.

Three seeded kill points (early, middle, late), a full disk, a Prefect server that dies,
two plans into one folder at once, and torn artifacts: each ends in a defined way, and
nothing corrupt is ever read back as valid.  The harness is `bench.faults` (its benchmark
section tries more kill points); every plan is ``python -m flows.cli plan`` in a child.
"""

from __future__ import annotations

import fcntl
import json
import pickle
import shutil
import tomllib

import pytest

from bench import faults
from tasks import store
from tests.flows.conftest import SMALL_PLAN, plan_toml
from tests.flows.prefect_server import STAGES, session_server

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(request):
    return session_server(request.config)


@pytest.fixture(scope="module")
def case(tmp_path_factory) -> faults.Case:
    """The campaign's case (every mapped stage in several chunks) on the small plan's density."""
    config = plan_toml(SMALL_PLAN, tomllib.loads(faults.CAMPAIGN_CONFIG))
    return faults.demo_case(tmp_path_factory.mktemp("faults-case"), config)


@pytest.fixture(scope="module")
def reference(server, case, run_shared_tmp) -> faults.Reference:
    """The uninterrupted run, made once per session and shared by the xdist workers (a file lock)."""
    shared = run_shared_tmp / "faults-reference"
    shared.mkdir(exist_ok=True)
    with open(shared / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        saved = shared / "reference.pickle"
        if saved.is_file():
            return pickle.loads(saved.read_bytes())
        ref = faults.reference_run(case, shared / "runs", server.api_url)
        saved.write_bytes(pickle.dumps(ref))
        return ref


def test_three_kill_points_resume_identically(server, case, reference, tmp_path):
    """SIGKILL early, in the middle and late (one run killed, resumed, killed again ...), then resume."""
    points = faults.spread_kill_points(reference.events, 3, seed=20)
    assert len({p.stage for p in points}) == 3, points
    out = tmp_path / "runs"
    run_dir = faults.run_dir_of(case, out)
    for point in points:
        killed, at_s, on, res = faults.kill_at(case, out, server.api_url, point, reference.events)
        assert killed, (point, res.code, res.log[-2000:])
        on_disk = faults.scan_artifacts(run_dir)
        # a kill leaves at most half-written .tmp-* folders, never an artifact under its name that is not whole
        assert not on_disk["rejected"], (point, on, on_disk)
    res = faults.run_plan(case, out, server.api_url)
    assert res.code == 0, res.log[-3000:]
    states = faults.task_states(res.log)
    assert states["part"] == ["Cached"], states  # finished before the first kill: reused
    assert not faults.fingerprint(run_dir).differences(reference.fingerprint)
    assert faults.audit(run_dir).code == 0


def test_full_disk_fails_cleanly_and_a_rerun_completes(server, case, reference, tmp_path):
    disk = faults.full_disk(case, tmp_path, server.api_url, reference)
    if disk is None:
        pytest.skip("no small file system could be mounted here (needs root and tmpfs or a loop device)")
    assert disk.failed.code == 1, disk.failed.log[-3000:]
    assert disk.error_line.startswith("error: no space left on device"), disk.error_line
    assert "Traceback" not in disk.failed.log, disk.failed.log[-3000:]
    assert not disk.on_disk["rejected"], disk.on_disk  # nothing corrupt under an artifact's name
    assert disk.on_disk["valid"], "the disk filled before the first artifact: the case tested nothing"
    # what was finished before the disk filled comes back from the cache, the rest is computed
    assert disk.rerun is not None and disk.rerun.code == 0, disk.rerun.log[-3000:]
    assert "Cached" in disk.states["part"], disk.states
    assert not disk.differences, disk.differences
    assert disk.audit_ok


def test_a_server_that_dies_mid_run_fails_cleanly_and_resumes(server, case, reference, tmp_path):
    dies = faults.server_dies(case, tmp_path, reference, grace_s=8.0, rerun_api_url=server.api_url)
    assert dies.killed_on is not None
    assert dies.failed.code == 1, (dies.failed.code, dies.failed.log[-3000:])
    assert dies.failed.wall_s < 240, dies.failed.wall_s  # ends; Prefect's own retries would take many minutes
    assert "Prefect server" in dies.error_line and "stopped answering" in dies.error_line, dies.error_line
    assert not dies.on_disk["rejected"], dies.on_disk
    assert dies.rerun is not None and dies.rerun.code == 0, dies.rerun.log[-3000:]
    assert dies.states["part"] == ["Cached"], dies.states
    assert not dies.differences, dies.differences
    assert dies.audit_ok


@pytest.fixture(scope="module")
def pair(server, case, reference, tmp_path_factory):
    out = tmp_path_factory.mktemp("faults-pair") / "runs"
    return out, faults.concurrent_pair(case, out, server.api_url, reference)


def test_two_plans_of_one_part_into_one_folder(pair):
    out, result = pair
    for run in result.runs:
        assert run.code == 0, run.log[-3000:]
        assert set(faults.task_states(run.log)) >= set(STAGES), faults.task_states(run.log)  # each ran the flow
    assert not result.on_disk["rejected"] and not result.on_disk["leftovers"], result.on_disk
    assert not result.differences, result.differences
    assert result.audit_ok


def _artifact(run_dir, stage: str, index: int = 0):
    lineage = json.loads((run_dir / "lineage.json").read_text())
    paths = sorted(run_dir / a["path"] for a in lineage["artifacts"] if a["artifact"] == stage)
    return paths[index]


def _edit_group_attrs(artifact, edit) -> None:
    meta = artifact / "zarr.json"
    doc = json.loads(meta.read_text())
    edit(doc["attributes"])
    meta.write_text(json.dumps(doc))


def test_torn_artifacts_are_absent_to_the_cache_and_reported_by_the_audit(server, case, pair):
    out, result = pair
    assert result.ok
    run_dir = faults.run_dir_of(case, out)
    before = faults.fingerprint(run_dir)
    chunk = _artifact(run_dir, "visibility_chunk", 1)
    biggest = max((p for p in chunk.rglob("c/*") if p.is_file()), key=lambda p: p.stat().st_size)
    biggest.write_bytes(biggest.read_bytes()[: biggest.stat().st_size // 2])  # a truncated chunk file
    greedy = _artifact(run_dir, "select_greedy")
    _edit_group_attrs(greedy, lambda a: a.pop("viewplan_complete"))  # the completion marker missing
    tour = _artifact(run_dir, "tour")
    _edit_group_attrs(tour, lambda a: a["attrs"].update(seconds=0.0))  # an attribute edited, the arrays intact
    distances = _artifact(run_dir, "distances")
    meta = distances / "matrix" / "zarr.json"
    meta.write_bytes(meta.read_bytes()[:40])  # an array's metadata torn
    damaged = {"visibility_chunk": chunk, "select_greedy": greedy, "tour": tour, "distances": distances}
    # a torn Prefect result record (its artifact intact) is no cached result either
    (record,) = (out / ".viewplan" / "results").glob(_artifact(run_dir, "masks").name.removesuffix(".zarr") + "-*")
    record.write_bytes(record.read_bytes()[:25])

    on_disk = faults.scan_artifacts(run_dir)
    assert set(on_disk["rejected"]) == {p.name for p in damaged.values()}, on_disk
    report = faults.audit(run_dir)
    assert report.code == 1, report.log[-3000:]
    for stage, path in damaged.items():
        assert f"artifact {path.relative_to(run_dir).as_posix()} ({stage})" in report.log, (stage, report.log[-3000:])
    assert "attributes edited" in report.log and "incomplete (no completion marker)" in report.log

    res = faults.run_plan(case, out, server.api_url)
    assert res.code == 0, res.log[-3000:]
    states = faults.task_states(res.log)
    for stage in ("select_greedy", "tour", "distances", "masks"):
        assert states[stage] == ["Completed"], (stage, states)  # recomputed, not taken from the cache
    chunk_states = sorted(states["visibility_chunk"])
    assert chunk_states.count("Completed") == 1 and set(chunk_states) == {"Cached", "Completed"}, states
    for stage in ("part", "samples", "visibility", "grid", "toolpath"):
        assert states[stage] == ["Cached"], (stage, states)
    assert not faults.fingerprint(run_dir).differences(before)
    assert faults.audit(run_dir).code == 0
    assert all(store.verify_artifact({"path": str(p), "hash": store.read_attrs({"path": str(p)})["lineage"]["content_hash"]})
               for p in damaged.values())
    shutil.rmtree(out, ignore_errors=True)
