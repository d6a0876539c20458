"""Helpers of the operations tests: one real Prefect server for the session, CLI runs against it.

Starting ``prefect server start`` costs 15-50 s on this machine, so the tests of
`test_resume` and `test_inbox` share one: `session_server` starts it on
127.0.0.1 (free port, database in a temp folder) the first time it is asked for
and registers its stop with pytest's end of session.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[2]
_SERVER = None

#: the plan's cached stages as they appear in task-run log lines
STAGES = ["part", "samples", "seeds", "poses", "validity", "visibility_chunk", "visibility", "select_greedy"]


def session_server(config):
    """The session's Prefect server (`flows.server.ServerHandle`), started on first use."""
    global _SERVER
    if _SERVER is None or _SERVER.process.poll() is not None:
        from flows.server import start_server

        db = Path(tempfile.mkdtemp(prefix="viewplan-server-"))
        # the scheduler creates a new deployment's runs within seconds, not within its default minute
        _SERVER = start_server(db, timeout_s=300, settings={"PREFECT_SERVER_SERVICES_SCHEDULER_LOOP_SECONDS": "2"})
        config.add_cleanup(_SERVER.stop)
    return _SERVER


def client_env(api_url: str, *, log_level: str = "INFO", extra: dict | None = None) -> dict[str, str]:
    """Environment of a client process of the server: no other PREFECT_* leaks in; state goes under ``--out``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(PREFECT_API_URL=api_url, PREFECT_LOGGING_LEVEL=log_level, PREFECT_SERVER_ANALYTICS_ENABLED="false",
               DO_NOT_TRACK="1", **(extra or {}))
    return env


def cli(args: list[str], api_url: str, **popen) -> subprocess.Popen:
    """``python -m flows.cli ARGS`` in a new process against the server (not waited for)."""
    return subprocess.Popen([sys.executable, "-m", "flows.cli", *args], cwd=ROOT, env=client_env(api_url),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **popen)


def run_cli_against(args: list[str], api_url: str, timeout_s: float = 300) -> tuple[int, str]:
    """Run the CLI to its end; (exit code, combined output)."""
    proc = cli(args, api_url)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise
    return proc.returncode, out


def task_states(log: str) -> dict[str, list[str]]:
    """Stage -> the final states of its task runs, from a run's log."""
    out: dict[str, list[str]] = {}
    for name, state in re.findall(r"Task run '([a-z_]+)-[0-9a-z]+' - Finished in state (\w+)\(", log):
        out.setdefault(name, []).append(state)
    return out


def write_block(path: Path, size=(20.0, 14.0, 8.0)) -> Path:
    """A small closed box part (about 1,200 faces once refined), fast to plan."""
    trimesh.creation.box(size).export(path)
    return path


def write_open_mesh(path: Path) -> Path:
    """An icosphere with one face removed: one hole, three boundary edges."""
    m = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    m.update_faces(np.arange(len(m.faces)) != 0)
    m.export(path)
    return path


#: artifacts whose bytes embed the run folder's path (the toolpath's provenance holds ``run_dir``),
#: so that two run folders in different places differ there and only there; reported to the lead
LOCATION_DEPENDENT: frozenset[str] = frozenset()  # no artifact depends on where its run folder is


def lineage_hashes(run_dir: Path, *, skip: frozenset[str] = LOCATION_DEPENDENT) -> list[tuple[str, str, str]]:
    """(artifact, key, content hash) of every artifact of a run's lineage, sorted (``skip``: by artifact name)."""
    import json

    lineage = json.loads((run_dir / "lineage.json").read_text())
    return sorted((a["artifact"], a["key"], a["content_hash"]) for a in lineage["artifacts"] if a["artifact"] not in skip)


def comparable_summary(run_dir: Path) -> dict:
    """summary.json without what differs between equal runs: timings, the stages this run read from the
    cache, and the run folder's own path."""
    import json

    def strip(v):
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items() if not k.endswith("seconds") and k not in ("recording", "part", "cached_stages")}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v

    text = (run_dir / "summary.json").read_text().replace(str(run_dir), "<run_dir>")
    return strip(json.loads(text))
