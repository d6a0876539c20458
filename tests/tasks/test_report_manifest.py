"""The report task writes nothing on a rerun made from the same inputs, and writes again when any changes."""

from __future__ import annotations

import json

from tasks import report_html
from viewplan.config import PlanConfig


def _run(tmp_path):
    run_dir = tmp_path / "part-0123"
    run_dir.mkdir()
    (run_dir / "lineage.json").write_text(json.dumps({"code_version": "x", "artifacts": []}))
    return {"run_dir": str(run_dir), "part_path": str(tmp_path / "part.stl"), "file_hash": "ab" * 32}


def test_the_report_is_written_once_for_the_same_inputs(tmp_path, monkeypatch):
    written = []

    def fake_write_report(run, config, summary, refs):
        written.append(summary["selected_count"])
        path = tmp_path / "part-0123" / report_html.REPORT_NAME
        path.write_text(f"<html>{summary['selected_count']}</html>")
        return str(path)

    monkeypatch.setattr(report_html, "write_report", fake_write_report)
    run, config, refs = _run(tmp_path), PlanConfig(), {"part": {"stage": "part", "hash": "cd" * 32}}
    write = report_html.write_report_task.fn
    # every run has its own start time, the first the folders it created, a rerun the stages it found
    # cached: the report shows none of them
    for started, created, cached in ((1.0, [run["run_dir"]], []), (2.0, [], ["part"])):
        write({**run, "started": started, "created": created}, config, {"selected_count": 12, "cached_stages": cached},
              refs)
    assert written == [12]  # the rerun found the report made from the same inputs
    write(run, config, {"selected_count": 13}, refs)  # a figure changed
    write(run, config.model_copy(update={"seed": 1}), {"selected_count": 13}, refs)  # a setting changed
    write(run, config, {"selected_count": 13}, {"part": {"stage": "part", "hash": "ef" * 32}})  # an artifact
    assert written == [12, 13, 13, 13]
    (tmp_path / "part-0123" / report_html.REPORT_NAME).unlink()  # the document itself is gone
    write(run, config, {"selected_count": 13}, {"part": {"stage": "part", "hash": "ef" * 32}})
    assert written == [12, 13, 13, 13, 13]
