"""Per-stage recording segments, live streaming, progress and summary artifacts.

Every run is ``viewplan plan`` in its own process against the session's real
Prefect server on 127.0.0.1 (`tests.flows.prefect_server.session_server`); the
part is the small box of the operations tests.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import threading
import time
import warnings
from collections import Counter
from pathlib import Path

import pytest
from rerun.chunk import RrdReader

from flows.audit import audit_run
from rerun_blueprints.paths import Paths
from tasks.segments import check_segments, run_recording_id, segment_docs
from tests.flows.conftest import SMALL_PLAN, plan_toml
from tests.flows.prefect_server import cli, lineage_hashes, run_cli_against, session_server, write_block

pytestmark = pytest.mark.slow

#: viewpoints per visibility chunk of these plans
CHUNK_VIEWPOINTS = 16

#: the stages a plan has finished once its ``visibility`` artifact exists
BEFORE_VISIBILITY = ("part", "samples", "seeds", "poses", "validity", "visibility_chunk", "visibility")


@pytest.fixture(scope="module")
def server(request):
    return session_server(request.config)


@pytest.fixture(scope="module")
def part_and_config(tmp_path_factory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("live-part")
    cfg = d / "plan.toml"
    # the small plan's density, the visibility stage in several chunks
    cfg.write_text(plan_toml(SMALL_PLAN, {"visibility": {"chunk_viewpoints": CHUNK_VIEWPOINTS}}))
    return write_block(d / "block.stl"), cfg


def _plan(part: Path, cfg: Path, out: Path, *extra: str) -> list[str]:
    return ["plan", str(part), "--config", str(cfg), "--out", str(out), *extra]


def _run_dir(out: Path) -> Path:
    (run_dir,) = [p for p in out.iterdir() if not p.name.startswith(".") and p.is_dir()]
    return run_dir


def _entities(path: Path) -> Counter:
    """Entity path -> rows of a recording (the per-artifact documents only by their stage folder)."""
    rows: Counter = Counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a live file has no footer yet
        for chunk in RrdReader(str(path)).stream():
            rows[chunk.entity_path] += chunk.num_rows
    return rows


def _counted(description: str, unit: str) -> tuple[int, int]:
    """(done, total) of a progress artifact's description ``what: done/total unit``."""
    import re

    m = re.search(rf"([\d,]+)/([\d,]+) {unit}", description)
    assert m, description
    return int(m.group(1).replace(",", "")), int(m.group(2).replace(",", ""))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def streamed_run(server, part_and_config, tmp_path_factory) -> dict:
    """An uninterrupted run, streamed live to a viewer while it plans.

    The same run is checked as a run (`first_run`: its segments, recording, progress lines, audit)
    and as a stream: one plan for both. The viewer is a headless gRPC sink on 127.0.0.1 that saves
    what it receives; what it held while the plan still ran is kept too (``first``, ``running``).
    """
    import sys

    part, cfg = part_and_config
    tmp = tmp_path_factory.mktemp("live-first")
    out, live = tmp / "runs", tmp / "live.rrd"
    port = _free_port()
    rerun_exe = Path(sys.executable).with_name("rerun")
    sink = subprocess.Popen([str(rerun_exe), "--port", str(port), "--bind", "127.0.0.1", "--save", str(live)],
                            cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.1)
        proc = cli(_plan(part, cfg, out, "--viewer", str(port)), server.api_url)
        output: list[str] = []  # read as it comes: a full pipe would stall the plan (it is not --quiet)
        reader = threading.Thread(target=lambda: output.append(proc.stdout.read()), daemon=True)
        reader.start()
        first: set[str] = set()
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            if live.is_file() and live.stat().st_size:
                try:
                    first = set(_entities(live))
                except Exception:  # noqa: BLE001 (a message being written)
                    first = set()
                if "/" + Paths.PART in first:
                    break
            time.sleep(0.05)
        running = proc.poll() is None
        proc.wait(timeout=300)
        reader.join(timeout=60)
        log = "".join(output)
        assert proc.returncode == 0, log[-3000:]
        time.sleep(1.0)
        received = _entities(live)
    finally:
        os.killpg(sink.pid, signal.SIGTERM)  # the `rerun` script and the viewer binary it starts (a child of its own)
        sink.wait(timeout=30)
    return {"out": out, "run_dir": _run_dir(out), "log": log, "first": first, "running": running,
            "received": received, "live": live}


@pytest.fixture(scope="module")
def first_run(streamed_run) -> tuple[Path, Path, str]:
    """The uninterrupted run: (out folder, run folder, its log)."""
    return streamed_run["out"], streamed_run["run_dir"], streamed_run["log"]


def test_every_artifact_has_its_segment_and_the_recording_holds_each_once(first_run):
    _, run_dir, log = first_run
    lineage = json.loads((run_dir / "lineage.json").read_text())
    assert check_segments(run_dir, lineage) == []
    for a in lineage["artifacts"]:
        seg = (run_dir / a["path"]).with_suffix(".rrd")
        (doc,) = segment_docs(seg)
        assert (doc["stage"], doc["key"], doc["hash"]) == (a["task"], a["key"], a["content_hash"])
    reader = RrdReader(str(run_dir / "recording.rrd"))
    (entry,) = reader.recordings()
    assert (entry.application_id, entry.recording_id) == ("viewplan", run_recording_id(run_dir))
    assert reader.blueprints()
    docs = Counter((d["stage"], d["key"]) for d in segment_docs(run_dir / "recording.rrd"))
    assert set(docs) == {(a["task"], a["key"]) for a in lineage["artifacts"]} and set(docs.values()) == {1}
    assert audit_run(run_dir)["ok"]
    # progress lines of the long stages (the plan was not --quiet)
    for what in ("visibility chunks", "distance rows", "tour iterations", "masks"):
        assert any(line.startswith(what) and "done" in line for line in log.splitlines()), what


def test_audit_reports_a_missing_or_foreign_segment(first_run, tmp_path):
    import shutil

    _, run_dir, _ = first_run
    copy = tmp_path / run_dir.name
    shutil.copytree(run_dir, copy, ignore=shutil.ignore_patterns(".*"))
    lineage = json.loads((copy / "lineage.json").read_text())
    grid = next(a for a in lineage["artifacts"] if a["task"] == "grid")
    tour = next(a for a in lineage["artifacts"] if a["task"] == "tour")
    (copy / grid["path"]).with_suffix(".rrd").unlink()
    shutil.copy((copy / tour["path"]).with_suffix(".rrd"), (copy / next(
        a for a in lineage["artifacts"] if a["task"] == "distances")["path"]).with_suffix(".rrd"))
    report = audit_run(copy)
    assert not report["ok"]
    problems = report["segment_problems"]
    assert any(p.startswith("grid") and "no recording segment" in p for p in problems), problems
    assert any(p.startswith("distances") and "0 documents of its artifact" in p for p in problems), problems


def test_cached_rerun_gives_the_same_recording(server, part_and_config, first_run):
    part, cfg = part_and_config
    out, run_dir, _ = first_run
    before = _entities(run_dir / "recording.rrd")
    stamp = {p.name: p.stat().st_mtime_ns for p in (run_dir / "artifacts").glob("*.rrd")}
    code, log = run_cli_against(_plan(part, cfg, out, "--quiet"), server.api_url)
    assert code == 0, log[-3000:]
    assert "Completed()" not in "".join(l for l in log.splitlines() if "visibility_chunk" in l)
    after = _entities(run_dir / "recording.rrd")
    assert after == before and len(before) > 30
    # nothing recomputed: no segment was written again
    assert {p.name: p.stat().st_mtime_ns for p in (run_dir / "artifacts").glob("*.rrd")} == stamp
    assert not any(line.startswith("visibility chunks ") for line in log.splitlines())  # --quiet


def test_a_killed_run_keeps_the_segments_of_its_finished_stages(server, part_and_config, first_run, tmp_path):
    part, cfg = part_and_config
    out = tmp_path / "runs"
    proc = cli(_plan(part, cfg, out, "--quiet"), server.api_url)
    artifacts = out / first_run[1].name / "artifacts"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None and not list(artifacts.glob("visibility-*.rrd")):
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before it could be killed:\n" + proc.communicate()[0][-3000:]
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert not (artifacts.parent / "recording.rrd").exists()

    finished = {p.name.removesuffix(".zarr") for p in artifacts.glob("*.zarr") if (p / "zarr.json").is_file()}
    for stage in BEFORE_VISIBILITY:
        names = sorted(n for n in finished if n.rsplit("-", 1)[0] == stage)
        assert names, stage
        for name in names:
            seg = artifacts / f"{name}.rrd"
            assert seg.is_file(), f"no segment for the finished {name}"
            (doc,) = segment_docs(seg)
            assert f"{doc['stage']}-{doc['key']}" == name
            assert any(c.entity_path.startswith("/" + Paths.stage_meta(doc["stage"], "")) for c in RrdReader(str(seg)).stream())
    part_segment = artifacts / (next(n for n in finished if n.startswith("part-")) + ".rrd")
    assert _entities(part_segment)["/" + Paths.PART] >= 1

    code, log = run_cli_against(_plan(part, cfg, out, "--quiet"), server.api_url)
    assert code == 0, log[-3000:]
    run_dir = _run_dir(out)
    lineage = json.loads((run_dir / "lineage.json").read_text())
    assert check_segments(run_dir, lineage) == []  # every stage in recording.rrd exactly once
    assert _entities(run_dir / "recording.rrd") == _entities(first_run[1] / "recording.rrd")
    assert lineage_hashes(run_dir) == lineage_hashes(first_run[1])


def test_stages_stream_live_to_a_viewer_before_the_plan_ends(streamed_run):
    run_dir, first, running = streamed_run["run_dir"], streamed_run["first"], streamed_run["running"]
    assert "/" + Paths.PART in first and running, ("the part did not reach the viewer before the plan ended", first)
    # everything the run recorded reached the viewer, as one recording
    assert set(_entities(run_dir / "recording.rrd")) - {"/" + Paths.META_SUMMARY} <= set(streamed_run["received"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert {r.recording_id for r in RrdReader(str(streamed_run["live"])).recordings()} == {run_recording_id(run_dir)}


def test_prefect_ui_gets_progress_and_summary_artifacts(server, first_run):
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import ArtifactFilter, ArtifactFilterKey, FlowRunFilter, FlowRunFilterId

    from tasks.run_artifacts import artifact_keys

    _, run_dir, _ = first_run
    summary = json.loads((run_dir / "summary.json").read_text())
    keys = artifact_keys(run_dir)
    from prefect.settings import PREFECT_API_URL, temporary_settings

    with temporary_settings({PREFECT_API_URL: server.api_url}), get_client(sync_client=True) as client:
        # the same part may have been planned by other tests of the session: this run's names its folder
        # (the first of them: the cached rerun of this folder comes later)
        md = min((a for a in client.read_artifacts(
            artifact_filter=ArtifactFilter(key=ArtifactFilterKey(any_=[keys["summary"]])), limit=200)
            if f"`{run_dir}`" in a.data), key=lambda a: a.created)
        assert md.type == "markdown"
        assert f"| faces | {summary['faces']:,} |" in md.data
        assert f"{summary['tour_length_mm']:,.1f} mm" in md.data
        assert f"{100 * summary['uncovered_area_fraction']:.2f} %" in md.data
        assert "| visibility_chunk |" in md.data
        (table,) = [a for a in client.read_artifacts(
            artifact_filter=ArtifactFilter(key=ArtifactFilterKey(any_=[keys["selection"]])), limit=200)
            if a.flow_run_id == md.flow_run_id]
        rows = json.loads(table.data) if isinstance(table.data, str) else table.data
        chosen = [r for r in rows if r["chosen"]]
        assert len(chosen) == 1 and chosen[0]["count"] == summary["selected_count"]
        assert any(r["method"].startswith("greedy") and r["count"] == summary["greedy_count"] for r in rows)
        run_arts = client.read_artifacts(
            flow_run_filter=FlowRunFilter(id=FlowRunFilterId(any_=[md.flow_run_id])), limit=100)
        progress = {a.description.split(":")[0]: a for a in run_arts if a.type == "progress"}
        for what in ("visibility chunks", "distance rows", "tour iterations", "masks"):
            assert what in progress, sorted(progress)
            assert float(progress[what].data) == 100.0
        # first-round chunks (cast for the validity artifact) and the top-up's (cast for the topup artifact)
        arts = json.loads((run_dir / "lineage.json").read_text())["artifacts"]
        first = next(a["content_hash"] for a in arts if a["task"] == "validity")
        chunks = [a for a in arts if a["task"] == "visibility_chunk"]
        vis_chunks = sum(1 for a in chunks if first in a["inputs"].values())
        # the lines count viewpoints: all of the chunks' (CHUNK_VIEWPOINTS a chunk, the last one fewer), ended at
        # their total
        per_chunk = CHUNK_VIEWPOINTS
        done, total = _counted(progress["visibility chunks"].description, "viewpoints")
        assert done == total and (vis_chunks - 1) * per_chunk < total <= vis_chunks * per_chunk, (total, vis_chunks)
        extra = len(chunks) - vis_chunks
        if extra:
            done, total = _counted(progress["top-up visibility chunks"].description, "viewpoints")
            assert done == total and (extra - 1) * per_chunk < total <= extra * per_chunk, (total, extra)
