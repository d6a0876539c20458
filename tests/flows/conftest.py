"""Flow tests: one real Prefect server per worker for the session, state kept in a temp folder."""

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


#: a small but real plan, for the flow tests that are not about the default settings' density: every
#: stage runs as with the defaults, on coarser coverage samples (2 mm apart everywhere instead of 0.87,
#: 0.43 where the surface turns), half as dense candidates where the surface turns, a coarser
#: occupancy grid, fewer ant-colony iterations and small masks (the demo part: ~140 candidates and
#: ~500 samples instead of ~3,500 and ~10,600; no floor on the candidates, `sampling.min_candidates`)
SMALL_PLAN = {
    "coverage": {"sample_spacing_mm": 2.0, "curved_ratio": 1.0},
    "sampling": {"curved_spacing_fraction": 0.07, "min_candidates": 0},
    "grid": {"points_per_axis": 64},
    "tour": {"iterations": 40},
    "masks": {"width_px": 64, "height_px": 48},
}

def plan_toml(*sections: dict) -> str:
    """A configuration file's text from ``{section: {field: value}}`` dicts, later ones winning."""
    merged: dict[str, dict] = {}
    for part in sections:
        for name, fields in part.items():
            merged.setdefault(name, {}).update(fields)

    def value(v) -> str:
        return ("true" if v else "false") if isinstance(v, bool) else repr(v)

    return "".join(f"[{name}]\n" + "".join(f"{k} = {value(v)}\n" for k, v in fields.items())
                   for name, fields in merged.items())


@pytest.fixture(scope="session")
def prefect_harness(request):
    """Flows called in this process talk to the session's real Prefect server (`prefect_server`).

    Prefect's own ``prefect_test_harness`` would start a second server per worker (25-45 s);
    the flows need only an API, and every check reads its own flow run's states.
    """
    import prefect.context
    from prefect.settings import PREFECT_API_URL, temporary_settings

    from tests.flows.prefect_server import session_server

    api_url = session_server(request.config).api_url
    with temporary_settings(updates={PREFECT_API_URL: api_url}), \
            prefect.context._temporary_global_settings_context(prefect.context.get_settings_context()):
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
