"""Ctrl-C through the real command line: SIGINT to the plan alone and to its whole process
group (a terminal's Ctrl-C).  Its line at once, exit 130 within 10 s, no ERROR line, the
plan's private Prefect server stopped by the plan, and the rerun resumes.

Each plan starts its own private server (no ``PREFECT_API_URL``), as a user's does, so that
the process-group case reaches the server's group if it shared the plan's."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flows.runtime import INTERRUPT_LINE
from tests.flows.conftest import ROOT, SMALL_PLAN, plan_toml

pytestmark = pytest.mark.slow

#: how long the test waits for the exit the plan promises "within seconds" (a hang guard, not a timed assertion of speed)
EXIT_WITHIN_S = 10.0


def _env(tmp_path: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env["VIEWPLAN_CACHE_DIR"] = os.environ.get("VIEWPLAN_CACHE_DIR", str(tmp_path / "cache"))
    return env


def _start(part: Path, cfg: Path, out: Path, env: dict) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "flows.cli", "plan", str(part), "--config", str(cfg),
                             "--out", str(out)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _finished_stages(out: Path) -> set[Path]:
    return {p for p in out.glob("*/artifacts/*.zarr") if (p / "zarr.json").is_file()}


def _server_processes(out: Path) -> list[int]:
    """Processes whose working folder is the plan's private server folder."""
    server_dir = str((out / ".viewplan" / "server").resolve())
    found = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                if os.readlink(proc / "cwd") == server_dir:
                    found.append(int(proc.name))
            except OSError:
                continue
    return found


@pytest.fixture(scope="module")
def part_and_config(tmp_path_factory):
    from viewplan.demo import write_demo_part

    d = tmp_path_factory.mktemp("interrupt")
    part = d / "demo_part.stl"
    write_demo_part(part)
    cfg = d / "plan.toml"
    cfg.write_text(plan_toml(SMALL_PLAN, {"visibility": {"chunk_viewpoints": 16}}))
    return part, cfg


@pytest.mark.skipif(not Path("/proc/self/cwd").exists(), reason="needs Linux's /proc to find the server process")
@pytest.mark.parametrize("to", ["plan", "group"])
def test_sigint_stops_at_once_with_one_line_and_the_rerun_resumes(part_and_config, tmp_path, to, request):
    from tests.flows.prefect_server import session_server

    part, cfg = part_and_config
    api_url = session_server(request.config).api_url if to == "group" else None
    out = tmp_path / "runs"
    env = _env(tmp_path)
    if to == "group":
        env.pop("VIEWPLAN_SERVER_KEEP_S", None)  # a user's default: the server kept for the next plan, by a keeper
    proc = _start(part, cfg, out, env)
    deadline = time.monotonic() + 300
    while not any(p.name.startswith("visibility_chunk") for p in _finished_stages(out)):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.1)
    assert _server_processes(out), "the plan has a private server of its own"
    kept = _finished_stages(out)
    if to == "group":
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
    else:
        proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=EXIT_WITHIN_S)
    assert proc.returncode == 130, err[-3000:]
    assert INTERRUPT_LINE in err.splitlines(), err[-3000:]
    assert err.rstrip().splitlines()[-1] == INTERRUPT_LINE, err[-3000:]
    assert "ERROR" not in err and "Traceback" not in err, err[-3000:]
    assert " | INFO " not in err and "View at http" not in err, err[-3000:]  # the default console: the plan's own lines
    assert not _server_processes(out), "the plan stopped its server"

    if to == "plan":
        return  # the rerun after the harder case below
    mtimes = {p: (p / "zarr.json").stat().st_mtime_ns for p in kept}
    # against the session's server (no server start of its own): the results are in the run's --out
    again = subprocess.run([sys.executable, "-m", "flows.cli", "plan", str(part), "--config", str(cfg),
                            "--out", str(out), "--quiet"], cwd=ROOT, env={**env, "PREFECT_API_URL": api_url},
                           capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert {p: (p / "zarr.json").stat().st_mtime_ns for p in kept} == mtimes, "finished stages are read, not redone"
    assert list(out.glob("*/summary.json"))
