"""The plan's process at run time: what surrounds a flow run started from the command line.

    on_interrupt(server)     Ctrl-C and SIGTERM: one line at once, the private server stopped
                             by the plan itself, exit 130 (143) within seconds

A plan is interrupted as a user expects of a long command: at once a line saying it
stops and keeps what finished, no traceback and no ERROR line from the engine, the
private Prefect server stopped by the plan, and the exit status a shell gives a
command ended by the signal (128 + its number).  The work already done is safe: every
stage writes its artifact and its result before it ends, so a process ended at any
point resumes from them (the same guarantee a SIGKILL relies on).

The signal is read from Python's wake-up file descriptor by a thread of its own: the
C-level handler writes the signal's number there the moment it arrives, in whichever
thread, while the Python-level handler would wait for the main thread to come back
from the stage it runs (a solver, a ray cast).  The terminal's Ctrl-C signals the
whole foreground process group: the private server runs in a session of its own
(`flows.server.start_server` with ``own_session``), so only the plan gets it and the
plan stops the server, whichever process would have got the signal first.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
from typing import Any, Iterator

__all__ = ["INTERRUPT_LINE", "on_interrupt", "SERVER_STOP_S"]

#: the line a plan prints when interrupted (stderr)
INTERRUPT_LINE = ("interrupted: the plan stops now; every stage it finished is kept, and the same command "
                  "resumes from them")

#: longest wait for the private server's own shutdown before it is killed, s
SERVER_STOP_S = 5.0

_HANDLED = (signal.SIGINT, signal.SIGTERM)


def _stop_now(signum: int, server: Any) -> None:
    """The line, the private server stopped, then the process ends with 128 + ``signum``."""
    try:
        logging.disable(logging.CRITICAL)  # the line is the last one: no engine log after it
        print(INTERRUPT_LINE, file=sys.stderr, flush=True)
        sys.stdout.flush()
        _silence_console()  # nor a progress line of a stage still running while the server stops
        if server is not None:
            server.stop(timeout_s=SERVER_STOP_S)
    finally:
        os._exit(128 + signum)  # Prefect's exit handlers would report a crash and retry a stopped server


def _silence_console() -> None:
    """Point the process's stdout and stderr at the null device (the line above is the last one)."""
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.dup2(null, 2)
        os.close(null)
    except OSError:
        pass


@contextlib.contextmanager
def on_interrupt(server: Any = None) -> Iterator[None]:
    """While the block runs, SIGINT or SIGTERM ends the plan at once with `INTERRUPT_LINE`.

    Parameters
    ----------
    server : flows.server.ServerHandle or None
        The plan's private Prefect server, stopped before the process ends.

    Only the main thread can install signal handlers; elsewhere this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    previous_fd = signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    previous = {s: signal.signal(s, lambda *_: None) for s in _HANDLED}  # the watcher acts; the main thread goes on
    done = threading.Event()

    def watch() -> None:
        while not done.is_set():
            try:
                data = os.read(read_fd, 64)
            except OSError:
                return
            for signum in data:
                if signum in _HANDLED and not done.is_set():
                    _stop_now(signum, server)

    thread = threading.Thread(target=watch, name="viewplan-interrupt", daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        signal.set_wakeup_fd(previous_fd)
        for s, handler in previous.items():
            signal.signal(s, handler)
        os.close(write_fd)  # ends the watcher's read
        os.close(read_fd)
