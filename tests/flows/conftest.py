"""Flow tests: one Prefect test harness for the session, state kept in a temp folder."""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pytest

_STATE = Path(tempfile.mkdtemp(prefix="viewplan-prefect-"))
os.environ.setdefault("PREFECT_HOME", str(_STATE / "home"))
os.environ.setdefault("PREFECT_LOCAL_STORAGE_PATH", str(_STATE / "results"))
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "180")
os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def prefect_harness():
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=180):
        yield


@pytest.fixture(scope="session")
def demo_part(tmp_path_factory) -> Path:
    from viewplan.demo import write_demo_part

    path = tmp_path_factory.mktemp("demo") / "demo_part.stl"
    write_demo_part(path)
    return path


@pytest.fixture(scope="session")
def prefect_server(request) -> str:
    """The session's real ``prefect server start`` on 127.0.0.1 (shared with the operations tests); its API URL."""
    from tests.flows.prefect_server import session_server

    return session_server(request.config).api_url


def run_cli(args: list[str], env_dir: Path, *, log_level: str = "INFO", api_url: str | None = None, **popen):
    """Run ``viewplan`` in a new process with its Prefect results in ``env_dir``.

    With ``api_url`` it talks to that server (start-up of a few seconds);
    without, it starts Prefect's ephemeral server (slower).
    """
    import subprocess

    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(
        PREFECT_HOME=str(env_dir / "home"),
        PREFECT_LOCAL_STORAGE_PATH=str(env_dir / "results"),
        PREFECT_SERVER_ANALYTICS_ENABLED="false",
        PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS="180",
        PREFECT_LOGGING_LEVEL=log_level,
    )
    if api_url:
        env["PREFECT_API_URL"] = api_url
    return subprocess.run(
        [sys.executable, "-m", "flows.cli", *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900, **popen
    )
