"""The plan's process at run time: everything around a flow run started from the command line.

    configure_environment(out)   Prefect's state, results and logging in the run's --out, offline
    PlanRuntime(out)             the private Prefect server's lifecycle (started before the mesh is
                                 read, killed on a refusal, stopped at the end), Ctrl-C, the
                                 kernels' warm-up and the server watchdog, for one flow run
    on_interrupt(server)         Ctrl-C and SIGTERM: one line at once, the private server stopped
                                 by the plan itself, exit 130 (143) within seconds
    server_watchdog(api_url)     a lost Prefect server ends the plan in one line, not minutes of retries
    warm_kernels_in_background   the default plan's numba kernels compiled beside the server's start
    environment_failure(exc)     the one line for a full disk or a lost server

The command line (`flows.cli`) parses and dispatches; this module runs the machinery a
plan needs around its flow.  Nothing heavy is imported at module level: Prefect only
inside the functions that need it, once the input has been accepted.

Interrupts.  A plan is interrupted as a user expects of a long command: at once a line
saying it stops and keeps what finished, no traceback and no ERROR line from the engine,
the private Prefect server stopped by the plan, and the exit status a shell gives a
command ended by the signal (128 + its number).  The work already done is safe: every
stage writes its artifact and its result before it ends, so a process ended at any
point resumes from them (the same guarantee a SIGKILL relies on).  The signal is read
from Python's wake-up file descriptor by a thread of its own: the C-level handler
writes the signal's number there the moment it arrives, while the Python-level handler
would wait for the main thread to come back from the stage it runs (a solver, a ray
cast).  The terminal's Ctrl-C signals the whole foreground process group: the private
server runs in a session of its own (`flows.kept_server`, or `flows.server.start_server`
with ``own_session``), so only the plan gets it and the plan stops the server (unless
another plan uses it), whichever process would have got the signal first.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import logging
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterator

__all__ = [
    "EXIT_FAILED", "INTERRUPT_LINE", "SERVER_GRACE_S", "SERVER_STOP_S", "WARM_LINE", "PlanRuntime",
    "configure_environment", "environment_failure", "exit_without_teardown", "live_options", "on_interrupt",
    "prefect_api", "quit_now", "server_lost", "server_watchdog", "warm_kernels_in_background",
]

#: exit status of a plan that failed for a reason of the machine (a full disk, a lost server) or a bug
EXIT_FAILED = 1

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
            getattr(server, "stop_now", server.stop)(timeout_s=SERVER_STOP_S)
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


def configure_environment(out_dir: str | Path) -> None:
    """Point Prefect's state and results into the output folder and keep it offline.

    Must run before Prefect is imported.  Values the user set are kept.
    """
    out = Path(out_dir).expanduser().resolve()
    cache = out / ".viewplan"
    cache.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("PREFECT_HOME", str(cache / "prefect-home"))
    os.environ.setdefault("PREFECT_LOCAL_STORAGE_PATH", str(cache / "results"))
    os.environ.setdefault("PREFECT_RESULTS_PERSIST_BY_DEFAULT", "true")
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "180")
    os.environ.setdefault("PREFECT_LOGGING_LEVEL", "INFO")  # the UI's logs; the console's level: live_options
    os.environ.setdefault("PREFECT_UI_ENABLED", "false")
    os.environ.setdefault("DO_NOT_TRACK", "1")
    if "PREFECT_LOGGING_SETTINGS_PATH" not in os.environ:
        # Prefect's logs of a task that failed on bad input: the one line, in every process started from here
        from flows.log_filter import write_logging_config

        os.environ["PREFECT_LOGGING_SETTINGS_PATH"] = str(write_logging_config(cache / "logging.yml"))
    # Prefect creates its home without parents, and its SQLite database fails without a folder
    for var in ("PREFECT_HOME", "PREFECT_LOCAL_STORAGE_PATH"):
        Path(os.environ[var]).expanduser().mkdir(parents=True, exist_ok=True)



#: the level of Prefect's console handler (its API handler, the UI's logs, keeps every record)
CONSOLE_LEVEL_ENV = "PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL"


def console_level(*, quiet: bool, verbose: bool, environ: dict | None = None) -> str | None:
    """The level of Prefect's console lines: WARNING with ``--quiet`` and by default (the console is
    the plan's own lines), INFO with ``--verbose``; None leaves it as the environment says (a user
    or a script that set ``PREFECT_LOGGING_LEVEL`` or the console level gets Prefect's lines)."""
    env = os.environ if environ is None else environ
    if quiet:
        return "WARNING"
    if verbose:
        return "INFO"
    if "PREFECT_LOGGING_LEVEL" in env or CONSOLE_LEVEL_ENV in env:
        return None
    return "WARNING"


def live_options(args: argparse.Namespace, environ: dict | None = None) -> None:
    """``--quiet``, ``--verbose`` and ``--viewer``: the environment `tasks.progress`, `tasks.segments`
    and Prefect's logging read (in this process, and in Dask workers started with the same
    environment).  Before Prefect is imported; ``environ``: the environment as the user gave it
    (before `configure_environment` filled in Prefect's settings), default this process's."""
    level = console_level(quiet=getattr(args, "quiet", False), verbose=getattr(args, "verbose", False),
                          environ=environ)
    if level is not None:
        os.environ[CONSOLE_LEVEL_ENV] = level
    if getattr(args, "quiet", False):
        os.environ["VIEWPLAN_QUIET"] = "1"  # tasks.progress.QUIET_ENV
    if getattr(args, "viewer", None) is not None:
        from tasks.live import VIEWER_ENV, live_viewer_url

        os.environ[VIEWER_ENV] = live_viewer_url(args.viewer or None)



#: what the console says while a first run compiles (`viewplan.warmup`)
WARM_LINE = ("compiling viewplan's numba kernels in the background (once after an install or an update; "
             "later runs load them from numba's cache)")



#: longest wait at exit for the kernel being compiled in the background, s
WARM_JOIN_S = 300.0



def warm_kernels_in_background(*, quiet: bool = False, robot: bool = False, urdf: bool = False, numeric_ik: bool = False,
                               cover_search: bool = True):
    """Compile the default plan's numba kernels in a daemon thread (`viewplan.warmup`); the thread.

    It overlaps the Prefect server's start, Prefect's imports and the first stages;
    the plan finds its kernels compiled (or waits on numba's compiler lock for the
    one being compiled).  A thread rather than a child process: on two cores (tried
    here once) a child made the flow 19 s faster and the server's start 23 s slower.  Tried
    again with the list split, the thread from its first kernel and a child process from its
    last into numba's on-disk cache (loaded here, milliseconds each, where they met), against
    this thread with all 30 kernels: on the demo with an empty cache the child took 11-13 of
    its 26 kernels and the plan's process spent 30-36 CPU s less, but the wall time did not
    improve (at loads of 3-6: 96 against 104 s, then 86 against 78 s, the server's start
    slower by what the flow gained).  Holding numba's compiler lock while waiting for the child
    blocks calls of kernels already compiled, and a child at nice 10 starved on a busy machine.  When a kernel is
    not in numba's cache, `WARM_LINE` goes to stderr once, unless ``quiet``.  With ``robot``
    (a plan with an arm) the arm's kernels (`viewplan.warmup.ROBOT_KERNELS`) are warmed where their stages run,
    with ``urdf`` and ``numeric_ik`` those of an arm from its URDF and of the numerical IK; without
    ``cover_search``, not the lower bound's and the exact cover's search (`viewplan.warmup.COVER_SEARCH_KERNELS`).
    Warming runs nothing, so it changes no result; a failure of it costs only the
    time it would have saved.  None: nothing to warm.
    """
    import threading

    from viewplan.warmup import load_kernels, plan_kernels, warm_kernels

    try:
        # imported here: the flow imports these modules anyway, and one thread imports at a time
        kernels = load_kernels(plan_kernels(robot=robot, urdf=urdf, numeric_ik=numeric_ik, cover_search=cover_search))
    except (ImportError, AttributeError):
        return None

    def say() -> None:
        if not quiet:
            print(WARM_LINE, file=sys.stderr, flush=True)

    stopping = threading.Event()

    def warm() -> None:
        try:
            warm_kernels(kernels, on_compile=say, stop=stopping.is_set)
        except Exception:  # noqa: BLE001 (the plan compiles what is left itself)
            pass

    def finish() -> None:
        # at exit (a plan that failed early, too): no new kernel, and the one compiling finishes before the
        # interpreter shuts down (LLVM compiling through the shutdown aborts the process, exit -6)
        stopping.set()
        thread.join(WARM_JOIN_S)

    thread = threading.Thread(target=warm, name="viewplan-warm-kernels", daemon=True)
    thread.start()
    atexit.register(finish)
    return thread



def drain_prefect_clients(timeout_s: float = 10.0) -> None:
    """Send Prefect's queued logs and events while the server is up, and close their connections
    (an open events websocket holds a server's graceful shutdown, and a worker left to exit
    retries a stopped server)."""
    from prefect.events.worker import EventsWorker
    from prefect.logging.handlers import APILogWorker

    for worker in (APILogWorker, EventsWorker):
        try:
            worker.drain_all(timeout=timeout_s)
        except Exception:  # noqa: BLE001 (best effort: what is lost is a log line in the UI)
            pass



@contextlib.contextmanager
def prefect_api(server) -> Iterator[None]:
    """Point this process (and processes it starts) at ``server`` once it answers; no-op for None."""
    if server is None:
        yield
        return
    from prefect.settings import PREFECT_API_URL, temporary_settings

    server.wait_ready()
    previous = os.environ.get("PREFECT_API_URL")
    os.environ["PREFECT_API_URL"] = server.api_url
    try:
        with temporary_settings(updates={PREFECT_API_URL: server.api_url}):
            try:
                yield
            finally:
                drain_prefect_clients()
    finally:
        if previous is None:
            os.environ.pop("PREFECT_API_URL", None)
        else:
            os.environ["PREFECT_API_URL"] = previous



#: seconds the Prefect server may stop answering before a plan gives up (env VIEWPLAN_SERVER_GRACE_S)
SERVER_GRACE_S = 60.0



def server_lost(api_url: str | None) -> str:
    return (f"error: the Prefect server at {api_url or 'PREFECT_API_URL'} stopped answering: the plan stops here, and "
            "every stage it finished is kept; start the server again (or unset PREFECT_API_URL for a private one) "
            "and run the same command")



def quit_now(message: str, code: int) -> None:
    """Print the one line and end the process at once: Prefect's exit handlers would retry every queued
    log and event against a server that is gone (minutes), and nothing of the plan is left unwritten
    (artifacts and results are written before a stage ends; a kill at any point resumes)."""
    print(message, file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(code)


def exit_without_teardown(code: int) -> None:
    """End the process with ``code`` once everything it started is finished, without the interpreter's teardown.

    What a normal exit does first is done here in its order: the threading module's own shutdown
    (thread pools told to stop, every non-daemon thread joined: CPython's ``threading._shutdown``),
    then the exit handlers (Prefect's log and event workers drain, Rerun flushes its streams,
    logging closes its files).  What is skipped is the teardown after them, every module's and
    extension's objects freed one by one: 1.3-1.4 s after a plan, for nothing, since the process
    ends.  Every file the command writes is closed (atomic writes) before its function returns.
    """
    import atexit
    import threading

    threading._shutdown()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more can reach it
            pass
    os._exit(code)



@contextlib.contextmanager
def server_watchdog(api_url: str | None, poll_s: float = 2.0) -> Iterator[None]:
    """While the block runs, check ``<api_url>/health``; after `SERVER_GRACE_S` without an answer
    end the plan with one line (exit 1) instead of letting Prefect's clients retry for many minutes.

    A server that comes back within the grace period costs nothing."""
    import threading
    import urllib.request

    if not api_url:
        yield
        return
    grace_s = float(os.environ.get("VIEWPLAN_SERVER_GRACE_S", SERVER_GRACE_S))
    stop = threading.Event()

    def watch() -> None:
        last_ok = time.monotonic()
        while not stop.wait(poll_s):
            try:
                with urllib.request.urlopen(f"{api_url}/health", timeout=min(5.0, grace_s)) as r:  # noqa: S310
                    if r.status == 200:
                        last_ok = time.monotonic()
                        continue
            except OSError:
                pass
            if time.monotonic() - last_ok >= grace_s and not stop.is_set():
                quit_now(server_lost(api_url), EXIT_FAILED)

    thread = threading.Thread(target=watch, name="viewplan-server-watchdog", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()



def environment_failure(exc: BaseException, args: argparse.Namespace) -> tuple[str, bool] | None:
    """The one line for a failure of the machine rather than of the input or the code (a full disk,
    a lost Prefect server) and whether to end at once; None for any other exception."""
    import errno

    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
            out = Path(getattr(args, "out", None) or ".").expanduser().resolve()
            while not out.exists() and out != out.parent:
                out = out.parent
            try:
                st = os.statvfs(out)
                free = f"{st.f_bavail * st.f_frsize / 1e6:.1f} MB free"
            except OSError:
                free = "free space unknown"
            return (f"error: no space left on device: the file system holding {out} is full ({free}); free some "
                    "space and run the same command again: every stage already finished is kept"), False
        if type(exc).__module__.startswith(("httpx", "httpcore")) and "Connect" in type(exc).__name__:
            return server_lost(os.environ.get("PREFECT_API_URL")), True
        exc = exc.__cause__ or exc.__context__
    return None



class DeadLinkFilter(logging.Filter):
    """Drops the flow engine's ``View at <UI URL>`` record for a server at ``api_url``."""

    def __init__(self, api_url: str) -> None:
        super().__init__()
        self.base = api_url.removesuffix("/api")

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.getMessage()).startswith(f"View at {self.base}")


class PlanRuntime:
    """The machinery around one flow run of the command line, as a context manager.

    On entry: with no ``PREFECT_API_URL``, the private Prefect server of the output folder
    (its database in ``<out>/.viewplan/server``, a session of its own): the one an earlier
    plan into the folder left running (`flows.kept_server`), else one started without
    waiting, so that its start overlaps the mesh check and the imports; and Ctrl-C ends
    the plan in one line (`on_interrupt`).  `warm` compiles the kernels beside it;
    `flow_run` points Prefect at the server once it answers and watches it while the
    flow runs.  On exit the plan lets the server go (it stays `flows.kept_server.keep_seconds`
    for the next plan; with 0 it is stopped); interrupted, the plan stops it unless another
    plan uses it; on a refusal before the flow started a server this plan started is
    killed, and an output folder this run created goes with it (no run folder is left for
    a refused input).

    Parameters
    ----------
    out_dir : the ``--out`` folder
    quiet : no warm-up line (``--quiet``)
    """

    def __init__(self, out_dir: str | Path, *, quiet: bool = False) -> None:
        self.out = Path(out_dir).expanduser().resolve()
        self.quiet = quiet
        self.environ = dict(os.environ)  # as the user gave it, before Prefect's settings are filled in
        self.server: Any = None
        self.flow_started = False
        self._out_existed = self.out.exists()
        self._stack = contextlib.ExitStack()

    def __enter__(self) -> "PlanRuntime":
        if not os.environ.get("PREFECT_API_URL"):
            from flows.kept_server import acquire_server, keep_seconds

            db = self.out / ".viewplan" / "server"
            keep_s = keep_seconds()
            if keep_s > 0:
                self.server = acquire_server(db, keep_s)  # the folder's kept server, or a new one
            else:
                from flows.server import PLAN_SERVER_SETTINGS, start_server

                self.server = start_server(db, settings=PLAN_SERVER_SETTINGS, wait=False, own_session=True)
        self._stack.enter_context(on_interrupt(self.server))
        return self

    def warm(self, *, robot: bool = False, urdf: bool = False, numeric_ik: bool = False, cover_search: bool = True) -> None:
        """The input is accepted: compile the plan's kernels beside the server's start."""
        warm_kernels_in_background(quiet=self.quiet, robot=robot, urdf=urdf, numeric_ik=numeric_ik,
                                   cover_search=cover_search)

    @contextlib.contextmanager
    def flow_run(self) -> Iterator[None]:
        """Prefect pointed at the server (waiting for it to answer), watched while the block runs."""
        with prefect_api(self.server), server_watchdog(os.environ.get("PREFECT_API_URL")), self._no_dead_links():
            self.flow_started = True
            yield

    @contextlib.contextmanager
    def _no_dead_links(self) -> Iterator[None]:
        """No ``View at http://...`` line for a private server: it serves no web UI, and it stops with the plan or
        once idle, and the link with it."""
        if self.server is None:
            yield
            return
        dead = DeadLinkFilter(self.server.api_url)
        logger = logging.getLogger("prefect.flow_runs")
        logger.addFilter(dead)
        try:
            yield
        finally:
            logger.removeFilter(dead)

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> bool:
        try:
            if exc_type is not None and self.server is not None and not self.flow_started:
                self.server.kill()  # refused before planning: its database goes with the folder
                self.server = None
                if not self._out_existed:
                    shutil.rmtree(self.out, ignore_errors=True)
            if self.server is not None:
                self.server.stop()
        finally:
            self._stack.close()
        return False
