"""The private server kept between the plans into one folder (`flows.kept_server`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flows.kept_server import KEEP_ENV, STATE_NAME, acquire_server, keep_seconds, stop_kept_server
from flows.server import server_healthy
from tests.flows.conftest import SMALL_PLAN, plan_toml

ROOT = Path(__file__).resolve().parents[2]


def _gone(pid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            pass
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


def test_the_keep_time_is_read_and_a_bad_one_refused_by_name():
    from viewplan.errors import InputError

    assert keep_seconds({}) == 600.0 and keep_seconds({KEEP_ENV: "0"}) == 0.0 and keep_seconds({KEEP_ENV: " 2.5 "}) == 2.5
    for bad in ("-1", "ten", "nan", "inf"):
        with pytest.raises(InputError, match=KEEP_ENV):
            keep_seconds({KEEP_ENV: bad})


@pytest.mark.slow
def test_a_kept_server_is_shared_outlives_its_plan_and_stops_when_idle(tmp_path):
    db = tmp_path / "server"
    db.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (db / STATE_NAME).write_text(json.dumps({"keeper_pid": dead.pid, "port": 9, "api_url": "http://127.0.0.1:9/api",
                                             "prefect": "x"}))  # a keeper that is gone: ignored
    first = acquire_server(db, keep_s=1.0)
    assert not first.reused and first.keeper_pid != dead.pid
    first.wait_ready(timeout_s=240)
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        (db / "leases" / str(other.pid)).touch()  # another plan holds it
        first.stop_now()  # interrupted: the server stays for the other plan
        time.sleep(2.0)
        assert server_healthy(first.api_url)
        again = acquire_server(db, keep_s=1.0)
        assert again.reused and again.api_url == first.api_url and again.keeper_pid == first.keeper_pid
        again.stop()
        assert server_healthy(first.api_url)
    finally:
        other.kill()
        other.wait()
    # the last plan gone: the keeper stops the server after its keep time and leaves no state behind
    assert _gone(first.keeper_pid, 60), "the keeper did not stop once idle"
    assert not (db / STATE_NAME).exists() and not server_healthy(first.api_url)


@pytest.mark.slow
def test_plans_into_one_folder_share_its_server_and_a_stop_ends_it(tmp_path, demo_part):
    config = tmp_path / "small.toml"
    config.write_text(plan_toml(SMALL_PLAN))
    out = tmp_path / "runs"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update({KEEP_ENV: "60", "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "DO_NOT_TRACK": "1"})
    command = [sys.executable, "-m", "flows.cli", "plan", str(demo_part), "--config", str(config), "--out", str(out),
               "--quiet"]
    db = out / ".viewplan" / "server"
    try:
        first = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
        assert first.returncode == 0, first.stdout[-2000:] + first.stderr[-2000:]
        state = json.loads((db / STATE_NAME).read_text())
        assert server_healthy(state["api_url"])  # the plan ended, its server did not
        # another plan of the part (the same command would be answered from its record, with no flow run)
        other = tmp_path / "other.toml"
        other.write_text(plan_toml(SMALL_PLAN, {"tour": {"iterations": 41}}))
        second = subprocess.run([*command[:command.index("--config") + 1], str(other), *command[command.index("--out"):]],
                                cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
        assert second.returncode == 0, second.stdout[-2000:] + second.stderr[-2000:]
        assert json.loads((db / STATE_NAME).read_text()) == state  # the same keeper and port
        assert not list((db / "leases").iterdir())  # both plans let it go
    finally:
        assert stop_kept_server(db)
    assert not server_healthy(state["api_url"]) and not (db / STATE_NAME).exists()
