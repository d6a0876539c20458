"""A plan's private Prefect server, kept between the plans into one output folder.

A plan from the command line with no ``PREFECT_API_URL`` needs a Prefect server.  Starting
one costs 8-17 s of its own process, and stopping it 1.5-2.5 s; for a fully cached rerun,
which computes nothing, that is most of its time.  So the first plan into an output folder
starts the server under a small keeper process (``python -m flows.kept_server``), and
the plans after it into the same folder use it: the keeper stops the server once no plan
has used it for `keep_seconds` (``VIEWPLAN_SERVER_KEEP_S``, default 600 s; 0: every plan
starts and stops a server of its own, `flows.server.start_server`).

Files in the server's folder (``<out>/.viewplan/server``):

    server.json        the keeper's pid, the server's port and API URL, Prefect's version
    server.lock        held while a plan looks for the server or the keeper decides to stop
    leases/<pid>       one per plan using the server, removed when it ends (a dead plan's
                       lease is stale: its pid is gone)

The keeper runs in a session of its own, so a terminal's Ctrl-C reaches the plan and not the
server; the plan, interrupted, stops the server itself when no other plan holds a lease
(`KeptServer.stop_now`).  The server gets SIGTERM when its keeper dies (Linux), so a killed
keeper leaves no server behind; a state file whose keeper is gone is ignored.

Like `flows.server`, this module imports no Prefect.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Iterator

from flows.server import (PLAN_SERVER_SETTINGS, ServerHandle, _end_with_parent, _save_template, _seed_database, api_url,
                          free_port, server_command, server_environment, server_healthy)

__all__ = ["KEEP_ENV", "DEFAULT_KEEP_S", "KeptServer", "keep_seconds", "acquire_server", "stop_kept_server", "main"]

#: environment variable: seconds a private server stays up after the last plan that used it
KEEP_ENV = "VIEWPLAN_SERVER_KEEP_S"
#: its default
DEFAULT_KEEP_S = 600.0

STATE_NAME = "server.json"
LOCK_NAME = "server.lock"
LEASES = "leases"
#: how often the keeper looks at the leases and the server, s
POLL_S = 0.5


def keep_seconds(environ: dict[str, str] | None = None) -> float:
    """`KEEP_ENV` as seconds (>= 0); the default when unset.

    Raises
    ------
    viewplan.errors.InputError
        A value that is not a non-negative number (the message names the variable).
    """
    from viewplan.errors import InputError

    raw = (os.environ if environ is None else environ).get(KEEP_ENV, "").strip()
    if not raw:
        return DEFAULT_KEEP_S
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not value >= 0.0 or value == float("inf"):
        raise InputError(f"{KEEP_ENV}={raw!r} is not a number of seconds >= 0 (0: the server stops with the plan)")
    return value


def _alive(pid: int) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _prefect_version() -> str:
    try:
        return metadata.version("prefect")
    except metadata.PackageNotFoundError:
        return ""


@contextlib.contextmanager
def _locked(db: Path) -> Iterator[None]:
    with open(db / LOCK_NAME, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _read_state(db: Path) -> dict | None:
    try:
        state = json.loads((db / STATE_NAME).read_text(encoding="utf-8"))
        return state if isinstance(state, dict) and "keeper_pid" in state and "port" in state else None
    except (OSError, ValueError):
        return None


def _write_state(db: Path, state: dict) -> None:
    part = db / f".{STATE_NAME}.{os.getpid()}"
    part.write_text(json.dumps(state, indent=2) + "\n", encoding="utf-8")
    part.replace(db / STATE_NAME)


def _forget(db: Path, keeper_pid: int) -> None:
    """Remove the state file if it names this keeper (no plan finds the server from here on)."""
    state = _read_state(db)
    if state is not None and int(state["keeper_pid"]) == int(keeper_pid):
        (db / STATE_NAME).unlink(missing_ok=True)


def _live_leases(db: Path) -> list[int]:
    """The pids of the plans holding a lease (stale leases removed)."""
    live = []
    for lease in (db / LEASES).glob("*"):
        try:
            pid = int(lease.name)
        except ValueError:
            continue
        if _alive(pid):
            live.append(pid)
        else:
            lease.unlink(missing_ok=True)
    return live


@dataclass
class KeptServer:
    """A plan's lease on the kept server of its output folder (the interface of `flows.server.ServerHandle`
    that `flows.runtime` uses: ``api_url``, ``wait_ready``, ``stop``, ``stop_now``, ``kill``).

    Attributes
    ----------
    api_url : the server's API
    db_dir : its folder
    keeper_pid : the keeper's process id
    reused : the server was up before this plan (False: this plan started it)
    """

    api_url: str
    db_dir: Path
    keeper_pid: int
    reused: bool
    _lease: Path | None = None

    def wait_ready(self, timeout_s: float = 240.0) -> "KeptServer":
        """Block until the server answers.

        Raises
        ------
        RuntimeError
            The keeper ended or the server did not answer in time (the message holds the log's tail).
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if server_healthy(self.api_url, timeout_s=1.0):
                return self
            if not _alive(self.keeper_pid):
                break
            time.sleep(0.1)
        log = self.db_dir / "server.log"
        tail = log.read_text(encoding="utf-8", errors="replace")[-2000:] if log.is_file() else ""
        self.kill()
        raise RuntimeError(f"prefect server at {self.api_url} did not start:\n{tail}")

    def release(self) -> None:
        """Give the lease back (the keeper stops the server once no plan has held one for its keep time)."""
        if self._lease is not None:
            self._lease.unlink(missing_ok=True)
            self._lease = None

    def stop(self, timeout_s: float = 30.0) -> int:
        """The plan is done with the server: the lease goes, the server stays for the next plan."""
        self.release()
        return 0

    def stop_now(self, timeout_s: float = 5.0) -> int:
        """An interrupted plan: the lease goes, and the server stops now unless another plan holds it."""
        self.release()
        with _locked(self.db_dir):
            if _live_leases(self.db_dir):
                return 0
            _forget(self.db_dir, self.keeper_pid)
        return _end_keeper(self.keeper_pid, timeout_s)

    def kill(self) -> None:
        """A refused input: the lease goes; a server this plan started stops at once (its folder may go)."""
        if self.reused:
            self.release()
        else:
            self.stop_now(timeout_s=5.0)


def _end_keeper(pid: int, timeout_s: float) -> int:
    """SIGTERM the keeper (it stops the server) and wait up to ``timeout_s``; SIGKILL after."""
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and _alive(pid):
        time.sleep(0.05)
        with contextlib.suppress(ChildProcessError, OSError):
            os.waitpid(pid, os.WNOHANG)  # a keeper this process started is its child: reap it
    if _alive(pid):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(pid, signal.SIGKILL)  # the keeper leads its own session: its server goes with it
    return 0


def acquire_server(db_dir: str | Path, keep_s: float) -> KeptServer:
    """A lease on the kept server in ``db_dir``, started (under a keeper) when there is none.

    Returns at once; `KeptServer.wait_ready` waits for the server to answer.
    """
    db = Path(db_dir).expanduser().resolve()
    (db / LEASES).mkdir(parents=True, exist_ok=True)
    lease = db / LEASES / str(os.getpid())
    with _locked(db):
        lease.touch()
        state = _read_state(db)
        if state is not None and _alive(int(state["keeper_pid"])):
            if state.get("prefect") == _prefect_version():
                return KeptServer(str(state["api_url"]), db, int(state["keeper_pid"]), True, lease)
            _end_keeper(int(state["keeper_pid"]), 30.0)  # Prefect was updated: one server per database
        port = free_port()
        log = open(db / "server.log", "ab")  # noqa: SIM115 (the keeper's stdout: the child keeps it open)
        try:
            keeper = subprocess.Popen(
                [sys.executable, "-m", "flows.kept_server", str(db), str(port), repr(float(keep_s))],
                cwd=Path(__file__).resolve().parents[1], stdout=log, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, start_new_session=True)
        finally:
            log.close()
        # written by the plan under the lock, so that the next plan finds the keeper before it has started
        _write_state(db, {"keeper_pid": keeper.pid, "port": port, "api_url": api_url(port),
                          "prefect": _prefect_version()})
    return KeptServer(api_url(port), db, keeper.pid, False, lease)


def stop_kept_server(db_dir: str | Path, timeout_s: float = 30.0) -> bool:
    """Stop the kept server of ``db_dir`` now, whoever holds it; whether there was one."""
    db = Path(db_dir).expanduser().resolve()
    if not db.is_dir():
        return False
    with _locked(db):
        state = _read_state(db)
        (db / STATE_NAME).unlink(missing_ok=True)
    if state is None or not _alive(int(state["keeper_pid"])):
        return False
    _end_keeper(int(state["keeper_pid"]), timeout_s)
    return True


def main(argv: list[str] | None = None) -> int:
    """The keeper: run the server, stop it once no plan has held a lease for the keep time."""
    parser = argparse.ArgumentParser(prog="python -m flows.kept_server", description=__doc__.split("\n\n")[0])
    parser.add_argument("db_dir")
    parser.add_argument("port", type=int)
    parser.add_argument("keep_s", type=float)
    args = parser.parse_args(argv)
    db = Path(args.db_dir)
    stop = threading.Event()
    for s in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(s, lambda *_: stop.set())
    seeded = _seed_database(db)
    env = {**server_environment(db, port=args.port), **PLAN_SERVER_SETTINGS}
    server = subprocess.Popen(server_command(args.port), env=env, cwd=db, stdin=subprocess.DEVNULL,
                              preexec_fn=_end_with_parent)
    healthy = False
    idle_since: float | None = None
    while not stop.is_set() and server.poll() is None:
        if not healthy and server_healthy(api_url(args.port), timeout_s=1.0):
            healthy = True
            if not seeded:
                _save_template(db)
        if not (db / LEASES).is_dir():
            break  # the output folder was removed
        if _live_leases(db):
            idle_since = None
        else:
            idle_since = time.monotonic() if idle_since is None else idle_since
            if time.monotonic() - idle_since >= args.keep_s:
                with _locked(db):
                    if not _live_leases(db):  # no plan took a lease meanwhile: none will find this server
                        _forget(db, os.getpid())
                        break
        stop.wait(POLL_S)
    ServerHandle(server, api_url(args.port), db / "server.log", db).stop(timeout_s=30.0)
    with contextlib.suppress(OSError):
        with _locked(db):
            _forget(db, os.getpid())
    return 0


if __name__ == "__main__":
    sys.exit(main())
