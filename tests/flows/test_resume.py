"""Resume after SIGKILL, recompute of a damaged artifact: against a real server.

Every run is ``viewplan plan`` in its own process (its Prefect state in its
``--out`` folder) against one ``prefect server start`` on 127.0.0.1.  The part
is a small box; the visibility stage is cut into chunks of 8 viewpoints so
that a kill lands between chunks of one stage.
"""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import zarr

from flows.audit import audit_run
from tests.flows.conftest import SMALL_PLAN, plan_toml
from tests.flows.prefect_server import (
    cli,
    comparable_summary,
    lineage_hashes,
    run_cli_against,
    session_server,
    task_states,
    write_block,
)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(request):
    return session_server(request.config)


@pytest.fixture(scope="module")
def part_and_config(tmp_path_factory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("part")
    cfg = d / "plan.toml"
    # the small plan's density, the visibility stage in a dozen chunks
    cfg.write_text(plan_toml(SMALL_PLAN, {"visibility": {"chunk_viewpoints": 8}}))
    return write_block(d / "block.stl"), cfg


def _plan(part: Path, cfg: Path, out: Path) -> list[str]:
    return ["plan", str(part), "--config", str(cfg), "--out", str(out)]


def _run_dir(out: Path) -> Path:
    (run_dir,) = [p for p in out.iterdir() if not p.name.startswith(".") and p.is_dir()]
    return run_dir


@pytest.fixture(scope="module")
def reference(server, part_and_config, tmp_path_factory) -> Path:
    """An uninterrupted run: the outputs every other run must reproduce."""
    part, cfg = part_and_config
    out = tmp_path_factory.mktemp("reference")
    code, log = run_cli_against(_plan(part, cfg, out), server.api_url)
    assert code == 0, log[-3000:]
    return _run_dir(out)


def _complete(artifacts: Path, stage: str) -> list[Path]:
    return [p for p in artifacts.glob(f"{stage}-*.zarr") if (p / "zarr.json").is_file()]


def _recorded(out: Path, artifacts: Path, stage: str) -> set[str]:
    """Artifacts of a stage that are complete *and* whose task result Prefect has persisted."""
    results = out / ".viewplan" / "results"
    # a task result is keyed by the artifact's name and its run folder (tasks._prefect.ArtifactCachePolicy)
    return {p.name for p in _complete(artifacts, stage) if any(results.glob(p.name.removesuffix(".zarr") + "-*"))}


def test_kill_in_the_middle_of_visibility_then_resume(server, part_and_config, reference, tmp_path):
    part, cfg = part_and_config
    out = tmp_path / "runs"
    proc = cli(_plan(part, cfg, out), server.api_url)
    artifacts = out / f"{reference.name}" / "artifacts"
    deadline = time.monotonic() + 300
    # a first chunk of visibility is finished (artifact and task result): the stage has begun and is not over
    while time.monotonic() < deadline and proc.poll() is None and not _recorded(out, artifacts, "visibility_chunk"):
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before it could be killed:\n" + proc.communicate()[0][-3000:]
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    done_chunks = _recorded(out, artifacts, "visibility_chunk")
    total_chunks = sum(1 for a in json.loads((reference / "lineage.json").read_text())["artifacts"]
                       if a["artifact"] == "visibility_chunk")
    assert 1 <= len(done_chunks) < total_chunks, (done_chunks, total_chunks)
    assert not _complete(artifacts, "visibility") and not (artifacts.parent / "summary.json").exists()

    code, log = run_cli_against(_plan(part, cfg, out), server.api_url)
    assert code == 0, log[-3000:]
    states = task_states(log)
    for stage in ("part", "samples", "seeds", "poses", "validity"):
        assert states.get(stage) == ["Cached"], (stage, states)
    # the chunks finished before the kill are reused, the others computed now
    assert states["visibility_chunk"].count("Cached") == len(done_chunks), states
    assert states["visibility_chunk"].count("Completed") == total_chunks - len(done_chunks), states
    assert states["visibility"] == ["Completed"] and states["select_greedy"] == ["Completed"]

    run_dir = _run_dir(out)
    assert comparable_summary(run_dir) == comparable_summary(reference)
    assert lineage_hashes(run_dir) == lineage_hashes(reference)
    assert audit_run(run_dir)["ok"]


def test_damaged_artifacts_are_caught_by_audit_and_recomputed(server, part_and_config, reference, tmp_path):
    import shutil

    part, cfg = part_and_config
    out = tmp_path / "runs"
    # a run of our own to damage (the reference stays intact)
    code, log = run_cli_against(_plan(part, cfg, out), server.api_url)
    assert code == 0, log[-3000:]
    run_dir = _run_dir(out)
    assert audit_run(run_dir)["ok"]

    # truncate a chunk of the visibility matrix, and edit the greedy selection (a valid file, other numbers)
    vis = _complete(run_dir / "artifacts", "visibility")[0]
    chunk = max((p for p in (vis / "element_indices").rglob("*") if p.is_file() and p.name != "zarr.json"),
                key=lambda p: p.stat().st_size)
    chunk.write_bytes(chunk.read_bytes()[: chunk.stat().st_size // 2])
    greedy = _complete(run_dir / "artifacts", "select_greedy")[0]
    arr = zarr.open_array(str(greedy / "selected_index"), mode="r+")
    arr[0] = int(np.asarray(arr[0])) + 1

    report = audit_run(run_dir)
    assert not report["ok"]
    bad = {a["task"] for a in report["artifacts"] if not a["ok"]}
    assert bad == {"visibility", "select_greedy"}, report["problems"]
    assert any("select_greedy" in p and "content changed" in p for p in report["problems"]), report["problems"]

    # the command line says so too, with a non-zero status
    from flows.audit import run_audit

    assert run_audit(run_dir) == 1

    code, log = run_cli_against(_plan(part, cfg, out), server.api_url)
    assert code == 0, log[-3000:]
    states = task_states(log)
    assert states["visibility"] == ["Completed"] and states["select_greedy"] == ["Completed"], states
    for stage in ("part", "samples", "seeds", "poses", "validity"):
        assert states.get(stage) == ["Cached"], (stage, states)
    assert set(states["visibility_chunk"]) == {"Cached"}, states
    assert audit_run(run_dir)["ok"]
    assert lineage_hashes(run_dir) == lineage_hashes(reference)
    assert comparable_summary(run_dir) == comparable_summary(reference)

    # a damaged input of a later stage on a *deleted* artifact: the same
    shutil.rmtree(vis)
    report = audit_run(run_dir)
    assert any("missing" in p for p in report["problems"]), report["problems"]



# Two concurrent runs of one part into one folder: `test_faults.test_two_plans_of_one_part_into_one_folder`
# (the same pair, checked against an uninterrupted run's hashes, by the audit, and for leftovers).
