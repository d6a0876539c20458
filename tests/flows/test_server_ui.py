"""The Prefect UI of ``viewplan server`` on any port, on by default.

Prefect's UI asks its server's ``/ui-settings`` which API to call.  Unless told
(``PREFECT_SERVER_UI_API_URL``), the server answers with the URL of its default
port, 4200, whatever ``--port`` it was started with, and a UI on another port
opens on "Oops. Something went wrong.".  The end-to-end test starts the real
command line, ``viewplan server --db DIR --port P`` with no UI flag, on a free
loopback port other than 4200, and reads ``/ui-settings`` from it.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from flows.cli import build_parser
from flows.server import DEFAULT_PORT, api_url, free_port, server_environment

ROOT = Path(__file__).resolve().parents[2]

#: how long the server may take to answer (a cold start here: 15-50 s)
START_TIMEOUT_S = 240.0


def _other_port() -> int:
    """A free loopback port that is not Prefect's default."""
    while (port := free_port()) == DEFAULT_PORT:
        pass
    return port


def _get(url: str, timeout_s: float = 5.0) -> tuple[int, bytes]:
    with urllib.request.urlopen(url, timeout=timeout_s) as r:  # noqa: S310 (loopback)
        return r.status, r.read()


def test_server_environment_points_the_ui_at_its_own_port(tmp_path):
    env = server_environment(tmp_path, port=4321, ui=True, base={"PREFECT_SERVER_UI_API_URL": "http://elsewhere/api"})
    assert env["PREFECT_SERVER_UI_API_URL"] == "http://127.0.0.1:4321/api" == api_url(4321)
    assert env["PREFECT_SERVER_UI_ENABLED"] == "true"


def test_server_serves_the_ui_unless_told_not_to():
    parser = build_parser()
    assert parser.parse_args(["server", "--db", "d"]).ui is True
    assert parser.parse_args(["server", "--db", "d", "--ui"]).ui is True  # still accepted
    assert parser.parse_args(["server", "--db", "d", "--no-ui"]).ui is False


def _wait_healthy(proc: subprocess.Popen, url: str, log: Path) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"viewplan server exited ({proc.returncode}):\n{log.read_text()[-2000:]}"
        try:
            if _get(f"{url}/health", timeout_s=2.0)[0] == 200:
                return
        except OSError:
            pass
        time.sleep(0.2)
    pytest.fail(f"viewplan server did not answer {url}/health in {START_TIMEOUT_S:.0f} s:\n{log.read_text()[-2000:]}")


@pytest.mark.slow
def test_ui_settings_give_the_servers_own_api_url(tmp_path):
    port = _other_port()
    log = tmp_path / "server.out"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "flows.cli", "server", "--db", str(tmp_path / "db"), "--port", str(port)],
            cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        )
    try:
        _wait_healthy(proc, api_url(port), log)
        status, body = _get(f"http://127.0.0.1:{port}/ui-settings")
        assert status == 200
        assert json.loads(body)["api_url"] == f"http://127.0.0.1:{port}/api"
        status, page = _get(f"http://127.0.0.1:{port}/")
        assert status == 200 and b"<html" in page.lower()  # the UI itself is served
    finally:
        proc.send_signal(signal.SIGTERM)  # `viewplan server` stops its server as on Ctrl-C
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    assert "web UI: http://127.0.0.1:" in log.read_text()
