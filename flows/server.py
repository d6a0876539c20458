"""Operations: a Prefect server of one's own, started without importing Prefect.

    start_server(db_dir, wait=...)   ``prefect server start`` on 127.0.0.1 in the background,
                                     database, home and log in ``db_dir``; a `ServerHandle`
    run_server(db_dir, port)         ``viewplan server``: the same in the foreground, its web UI on
                                     by default (``--no-ui`` turns it off)
    PLAN_SERVER_SETTINGS             the services a private server of one plan can do without

A plan started from the command line with no ``PREFECT_API_URL`` gets a private
server, started by `flows.cli` *before* it parses the mesh and imports the
pipeline, so that the server's start (8-17 s of its own process here) overlaps
the command line's own 5-7 s instead of following them, as Prefect's ephemeral
server does.  A new database is copied from a schema template (`SCHEMA_ENV`,
default ``~/.cache/viewplan``) made by the first server of this Prefect version
on the machine: migrating an empty SQLite database costs 6-9 s more.

This module imports no Prefect, so the command line can use it before it
decides to import Prefect at all.
"""

from __future__ import annotations

import os
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
import urllib.request
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = [
    "DEFAULT_PORT",
    "PLAN_SERVER_SETTINGS",
    "SCHEMA_ENV",
    "ServerHandle",
    "api_url",
    "free_port",
    "run_server",
    "schema_template_path",
    "server_command",
    "server_environment",
    "server_healthy",
    "start_server",
]

#: the port ``viewplan server`` takes by default (Prefect's)
DEFAULT_PORT = 4200

#: the folder of the schema template (default ``$XDG_CACHE_HOME/viewplan`` or ``~/.cache/viewplan``)
SCHEMA_ENV = "VIEWPLAN_CACHE_DIR"

#: services a server that only records one plan's flow and task runs does not need
#: (deployment scheduling, late-run marking, work-pool health, automations, vacuuming);
#: the event persister and the task-run recorder stay on, so the UI shows every run
PLAN_SERVER_SETTINGS: dict[str, str] = {
    **{f"PREFECT_SERVER_SERVICES_{name}_ENABLED": "false" for name in (
        "SCHEDULER", "LATE_RUNS", "FOREMAN", "REPOSSESSOR", "PAUSE_EXPIRATIONS",
        "CANCELLATION_CLEANUP", "TRIGGERS", "CLEANUP_RECONCILER", "DB_VACUUM",
    )},
    "PREFECT_SERVER_REGISTER_BLOCKS_ON_START": "false",
}


def server_environment(
    db_dir: str | Path, *, port: int = DEFAULT_PORT, ui: bool = False, base: dict[str, str] | None = None,
) -> dict[str, str]:
    """The environment of a ``prefect server start`` on ``port`` whose state lives in ``db_dir``.

    ``PREFECT_HOME`` is ``db_dir/home``, the SQLite database ``db_dir/prefect.db``;
    analytics and telemetry are off.  Other ``PREFECT_*`` variables of ``base``
    (default: this process's environment) are dropped, so a client's settings
    (an API URL, a profile) cannot leak into the server.

    ``PREFECT_SERVER_UI_API_URL`` is the server's own API on ``port``: the URL its
    ``/ui-settings`` hands the web UI.  Without it Prefect derives that URL from
    ``PREFECT_SERVER_API_PORT`` (4200), not from ``--port``, and a UI served on
    another port calls a server that is not there ("Oops. Something went wrong.").
    """
    db = Path(db_dir).expanduser().resolve()
    (db / "home").mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in (os.environ if base is None else base).items() if not k.startswith("PREFECT_")}
    env.update(
        PREFECT_HOME=str(db / "home"),
        PREFECT_API_DATABASE_CONNECTION_URL=f"sqlite+aiosqlite:///{db / 'prefect.db'}",
        PREFECT_SERVER_ANALYTICS_ENABLED="false",
        PREFECT_UI_ENABLED="true" if ui else "false",
        PREFECT_SERVER_UI_ENABLED="true" if ui else "false",
        PREFECT_SERVER_UI_API_URL=api_url(port),
        PREFECT_LOGGING_LEVEL=os.environ.get("PREFECT_LOGGING_LEVEL", "WARNING"),
        DO_NOT_TRACK="1",
    )
    return env


def server_command(port: int, *, ui: bool = False) -> list[str]:
    """``prefect server start`` bound to 127.0.0.1 (the ``prefect`` beside this Python, else ``-m prefect``)."""
    exe = Path(sys.executable).with_name("prefect")
    head = [str(exe)] if exe.is_file() else [sys.executable, "-m", "prefect"]
    return [*head, "server", "start", "--host", "127.0.0.1", "--port", str(int(port)),
            "--analytics-off", "--ui" if ui else "--no-ui"]


def api_url(port: int) -> str:
    """The API URL of a server of this module on ``port`` (loopback)."""
    return f"http://127.0.0.1:{int(port)}/api"


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def server_healthy(api_url: str, timeout_s: float = 2.0) -> bool:
    """Whether the Prefect server at ``api_url`` answers ``/health`` within ``timeout_s``."""
    try:
        with urllib.request.urlopen(f"{api_url}/health", timeout=timeout_s) as r:  # noqa: S310 (loopback)
            return r.status == 200
    except OSError:
        return False


def schema_template_path() -> Path | None:
    """Where the migrated empty database of this Prefect version is kept (None: Prefect not installed)."""
    try:
        version = metadata.version("prefect")
    except metadata.PackageNotFoundError:
        return None
    root = os.environ.get(SCHEMA_ENV) or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "viewplan"
    return Path(root).expanduser() / f"prefect-{version}-schema.db"


def _seed_database(db: Path) -> bool:
    """Copy the schema template into a folder that has no database yet; whether it did."""
    template = schema_template_path()
    target = db / "prefect.db"
    if template is None or target.exists() or not template.is_file():
        return False
    try:
        part = target.with_name(f".{target.name}.{os.getpid()}")
        part.write_bytes(template.read_bytes())
        part.replace(target)  # the server opens a whole database or none
        return True
    except OSError:
        return False


def _save_template(db: Path) -> None:
    """Keep the freshly migrated database (before any run is recorded) as the schema template.

    SQLite's backup API gives a consistent copy while the server has it open; the
    template appears atomically, so a concurrent reader never sees half a file.
    """
    template = schema_template_path()
    if template is None or template.exists():
        return
    try:
        template.parent.mkdir(parents=True, exist_ok=True)
        part = template.with_name(f".{template.name}.{os.getpid()}")
        src, dst = sqlite3.connect(db / "prefect.db"), sqlite3.connect(part)
        try:
            src.backup(dst)
        finally:
            dst.close()
            src.close()
        part.replace(template)
    except (OSError, sqlite3.Error):
        pass  # a cache: without it the next new database is migrated again


@dataclass
class ServerHandle:
    """A ``prefect server start`` this process started: its process, API URL and log file."""

    process: subprocess.Popen
    api_url: str
    log_path: Path
    db_dir: Path
    seeded: bool = False
    _log: Any = field(default=None, repr=False)

    def wait_ready(self, timeout_s: float = 240.0) -> "ServerHandle":
        """Block until ``/api/health`` answers; keeps the schema template of a database it migrated.

        Raises
        ------
        RuntimeError
            The server exited or did not answer in time (the message holds its log's tail).
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                break
            if server_healthy(self.api_url):
                if not self.seeded:
                    threading.Thread(target=_save_template, args=(self.db_dir,), daemon=True).start()
                return self
            time.sleep(0.1)
        code = self.process.poll()
        self.stop()
        tail = self.log_path.read_text(encoding="utf-8", errors="replace")[-2000:]
        raise RuntimeError(f"prefect server at {self.api_url} did not start (exit {code}):\n{tail}")

    def stop(self, timeout_s: float = 30.0) -> int:
        """Stop the server (SIGINT, then SIGKILL after ``timeout_s``) and return its exit code."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(10)
        if self._log is not None:
            self._log.close()
        return int(self.process.returncode)

    def kill(self) -> None:
        """Stop at once (a refused input: its database is thrown away)."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(10)
        if self._log is not None:
            self._log.close()

    def __enter__(self) -> "ServerHandle":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()


def _end_with_parent() -> None:
    """In the server's child process before exec: SIGTERM when its parent dies (Linux ``PR_SET_PDEATHSIG``)."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def start_server(
    db_dir: str | Path, *, port: int | None = None, ui: bool = False, timeout_s: float = 240.0,
    settings: dict[str, str] | None = None, wait: bool = True, own_session: bool = False,
) -> ServerHandle:
    """Start ``prefect server start`` on 127.0.0.1 in the background.

    Parameters
    ----------
    db_dir : folder of its database, home and log (``server.log``)
    port : TCP port; None takes a free one
    ui : serve the web UI too
    timeout_s : how long to wait for ``/api/health``
    settings : further ``PREFECT_*`` settings of the server (e.g. `PLAN_SERVER_SETTINGS`)
    wait : wait until it answers; False returns at once (call `ServerHandle.wait_ready`)
    own_session : run it in a session (and process group) of its own, ended with this process:
        a terminal's Ctrl-C, which signals the foreground process group, reaches only this
        process, which stops the server itself (`flows.runtime.on_interrupt`); on Linux the
        server also gets SIGTERM when this process dies, so it is never left behind

    Raises
    ------
    RuntimeError
        With ``wait``: the server exited or did not answer in time.
    """
    db = Path(db_dir).expanduser().resolve()
    db.mkdir(parents=True, exist_ok=True)
    seeded = _seed_database(db)
    port = free_port() if port is None else int(port)
    log_path = db / "server.log"
    log = open(log_path, "ab")  # noqa: SIM115 (closed by ServerHandle.stop)
    env = {**server_environment(db, port=port, ui=ui), **(settings or {})}
    proc = subprocess.Popen(server_command(port, ui=ui), env=env, cwd=db,
                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=own_session, preexec_fn=_end_with_parent if own_session else None)
    handle = ServerHandle(proc, api_url(port), log_path, db, seeded, log)
    return handle.wait_ready(timeout_s) if wait else handle


def run_server(db_dir: str | Path, *, port: int = DEFAULT_PORT, ui: bool = True) -> int:
    """Run a Prefect server in the foreground until interrupted (``viewplan server``); returns its exit code.

    With ``ui`` (the default) it also serves Prefect's web UI at ``http://127.0.0.1:<port>``,
    which calls this server's API whatever the port.
    """
    db = Path(db_dir).expanduser().resolve()
    db.mkdir(parents=True, exist_ok=True)
    _seed_database(db)  # a new database from the schema template, as `start_server` does
    proc = subprocess.Popen(server_command(port, ui=ui), env=server_environment(db, port=port, ui=ui), cwd=db)
    print(f"Prefect server on http://127.0.0.1:{port} (database {db / 'prefect.db'})", flush=True)
    if ui:
        print(f"web UI: http://127.0.0.1:{port} (turn it off with --no-ui)", flush=True)
    print(f"point clients at it with: export PREFECT_API_URL={api_url(port)}", flush=True)
    # SIGTERM (a service manager, `kill`) stops the server as Ctrl-C does, never leaving it orphaned
    previous = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        return int(proc.wait())
    except KeyboardInterrupt:
        proc.send_signal(signal.SIGINT)
        try:
            return int(proc.wait(30))
        except subprocess.TimeoutExpired:
            proc.kill()
            return int(proc.wait())
    finally:
        signal.signal(signal.SIGTERM, previous)
