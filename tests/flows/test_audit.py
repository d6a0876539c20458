"""``viewplan audit`` / ``replay`` without a plan run: lineage checks, recording coverage, exit codes.

The end-to-end audits of real runs (a truncated and an edited artifact) are in `test_resume`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import rerun as rr
from rerun.chunk import RrdReader

from flows.audit import audit_run, replay, run_audit
from tasks import segments, store
from flows.audit_ops import RecordingIndex, check_recording, read_recording, summary_from_recording


def _run_folder(tmp_path: Path) -> tuple[Path, dict]:
    run = tmp_path / "part-0123456789ab"
    ref = store.write_artifact(run, "part", "k1", {"faces": np.arange(6).reshape(2, 3), "vertices": np.eye(6, 3)},
                               params={}, inputs={"file": "f"})
    lineage = {"part_sha256": "f", "artifacts": [
        {"artifact": "part", "task": "part", "key": "k1", "path": str(Path(ref["path"]).relative_to(run)),
         "content_hash": ref["hash"]},
    ]}
    (run / "lineage.json").write_text(json.dumps(lineage))
    (run / "part.json").write_text(json.dumps({"sha256": "f"}))
    segments.write_segment(ref, {})  # the stage's recording segment, as a run writes it
    return run, ref


def _record(run: Path, hashes: dict[str, str], *, faces: int = 2) -> None:
    rec = rr.RecordingStream("viewplan-test")
    rec.save(run / "recording.rrd")
    rec.log("world/part", rr.Mesh3D(vertex_positions=np.zeros((3 * faces, 3), np.float32),
                                    triangle_indices=np.arange(3 * faces).reshape(-1, 3)), static=True)
    doc = {"artifacts": {k: [{"key": "k1", "hash": h}] for k, h in hashes.items()}, "counts": {"part": {"faces": faces}}}
    rec.log("meta/summary", rr.TextDocument(json.dumps(doc)), static=True)
    for seg in sorted((run / "artifacts").glob("*.rrd")):  # recording.rrd holds every segment once
        rec.send_chunks(RrdReader(str(seg)).stream())
    rec.flush()
    rec.disconnect()


def test_an_intact_run_passes_and_its_summary_comes_from_the_recording(tmp_path, capsys):
    run, ref = _run_folder(tmp_path)
    _record(run, {"part": ref["hash"]})
    report = audit_run(run)
    assert report["ok"], report["problems"]
    assert report["from_recording"]["faces"] == 2 and report["from_recording"]["facts"]["part"]["faces"] == 2
    assert run_audit(run) == 0 and "OK:" in capsys.readouterr().out


def test_a_stale_recording_a_missing_stage_and_an_escaping_path_are_mismatches(tmp_path):
    run, ref = _run_folder(tmp_path)
    _record(run, {"part": "0" * 64})  # recorded from other artifacts
    lineage = json.loads((run / "lineage.json").read_text())
    lineage["artifacts"].append({"artifact": "seeds", "task": "seeds", "key": "k2", "path": "../../outside.zarr",
                                 "content_hash": "1" * 64})
    (run / "lineage.json").write_text(json.dumps(lineage))
    report = audit_run(run)
    assert not report["ok"]
    text = "\n".join(report["problems"])
    assert "not the one recorded" in text
    assert "stage seeds: none of world/seeds" in text
    assert "path leaves the run folder" in text
    assert run_audit(run) == 1


def test_a_broken_recording_and_a_non_run_folder(tmp_path, capsys):
    run, ref = _run_folder(tmp_path)
    (run / "recording.rrd").write_bytes(b"RRF2garbage")
    report = audit_run(run)
    assert not report["ok"] and any("recording" in p for p in report["problems"]), report["problems"]
    assert run_audit(tmp_path / "nothing") == 2 and "lineage.json" in capsys.readouterr().err


def test_coverage_rules():
    index = RecordingIndex(static_sizes={"world/selected/greedy/poses": {}, "world/coverage/greedy": {}},
                           rows={"world/selected/greedy/poses": {"selection_step": 7}}, meta=None)
    lineage = {"artifacts": [{"artifact": "select_greedy", "content_hash": "a"},
                             {"artifact": "visibility", "content_hash": "b"},
                             {"artifact": "new_stage", "content_hash": "c"}]}
    problems = check_recording(lineage, index)
    assert any("new_stage" in p for p in problems) and any("no meta/summary" in p for p in problems)
    assert not any("select_greedy" in p or "visibility" in p for p in problems)
    assert summary_from_recording(index)["selected"] == {"greedy": 7}


def test_replay_prints_the_command_without_a_display(tmp_path, monkeypatch, capsys):
    run, ref = _run_folder(tmp_path)
    _record(run, {"part": ref["hash"]})
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert replay(run) == 0
    out = capsys.readouterr().out
    assert "no display" in out and str(run / "recording.rrd") in out and "rerun" in out
    assert replay(tmp_path / "nothing") == 2
    assert read_recording(run / "recording.rrd").meta is not None


def test_with_an_arm_the_recordings_valid_candidates_are_the_ones_reach_checked():
    """summary.json's valid_viewpoints are the reachable ones with an arm; the recording shows every valid candidate."""
    from flows.audit_ops import compare_summaries

    recorded = {"faces": 336, "seed_faces": 946, "valid_viewpoints": 845}
    plain = {"faces": 336, "seed_faces": 946, "valid_viewpoints": 845}
    arm = {**plain, "valid_viewpoints": 33, "robot": {"candidates_checked": 845, "reachable_viewpoints": 33}}
    assert compare_summaries(recorded, plain) == [] and compare_summaries(recorded, arm) == []
    assert compare_summaries(recorded, {**arm, "robot": {"candidates_checked": 800}}) == [
        "robot.candidates_checked: recording 845, summary.json 800"]
    assert compare_summaries(recorded, {**plain, "valid_viewpoints": 33}) == ["valid_viewpoints: recording 845, summary.json 33"]
