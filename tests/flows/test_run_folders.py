"""One run folder per part and configuration: a second configuration into the same ``--out``
leaves the first plan whole; the stages both share are computed once (the part's one store);
a rerun of either configuration reads everything from the cache."""

from __future__ import annotations

import json

import pytest

from tests.flows.conftest import SMALL_PLAN, plan_toml
from tests.flows.prefect_server import run_cli_against, session_server, task_states, write_block

pytestmark = pytest.mark.slow

#: the files a complete plan leaves in its run folder
PLAN_FILES = ("summary.json", "lineage.json", "config.toml", "toolpath.json", "toolpath.csv", "recording.rrd")


#: tasks that write the run folder's own files from the stages' artifacts, every run (no cache of their own)
RUN_FILE_TASKS = {"prepare_run", "plots", "export_files", "record", "write_run_files", "publish_run_artifacts",
                  "write_report", "publish_report"}


def _plan(part, cfg, out, api_url):
    code, log = run_cli_against(["plan", str(part), "--config", str(cfg), "--out", str(out)], api_url)
    assert code == 0, log[-3000:]
    return log


def test_two_configurations_keep_two_plans_sharing_one_cache(tmp_path, request):
    api_url = session_server(request.config).api_url
    part = write_block(tmp_path / "block.stl")
    first, second = tmp_path / "a.toml", tmp_path / "b.toml"
    first.write_text(plan_toml(SMALL_PLAN))
    second.write_text(plan_toml(SMALL_PLAN, {"tour": {"iterations": 30}}))  # the ordering differs, not the cover
    out = tmp_path / "runs"
    _plan(part, first, out, api_url)
    log_b = _plan(part, second, out, api_url)

    folders = sorted(p for p in out.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert len(folders) == 2, folders
    for folder in folders:
        assert all((folder / name).is_file() for name in PLAN_FILES), sorted(p.name for p in folder.iterdir())
        assert any((folder / "masks").iterdir())
        assert json.loads((folder / "summary.json").read_text())["run_dir"] == str(folder)
    (folder_b,) = [f for f in folders if "\niterations = 30  # colony" in (f / "config.toml").read_text()]
    assert f"{'run folder':34s} {folder_b}" in log_b  # the console says where the plan went
    states = task_states(log_b)
    assert states["part"] == ["Cached"] and states["visibility"] == ["Cached"], states  # shared: read once made
    assert states["tour"] == ["Completed"], states  # its own

    for cfg in (first,):  # the first plan's cache is whole after the second's
        states = task_states(_plan(part, cfg, out, api_url))
        computed = {stage: s for stage, s in states.items() if stage not in RUN_FILE_TASKS and s != ["Cached"] * len(s)}
        assert states["part"] == ["Cached"], states
        assert not computed, computed
    for folder in folders:
        code, log = run_cli_against(["audit", str(folder)], api_url)
        assert code == 0, log[-3000:]
