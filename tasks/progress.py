"""Progress of long stages: one terminal line each, a Prefect progress artifact, live plots.

    with Progress("tour iterations", total=200, unit="iterations") as bar:
        order_tour_aco(..., on_iteration=bar.on_iteration)     # a solver's callback
    results = gather(futures, "visibility chunks")             # mapped tasks, in the flow

`Progress` prints one line per stage to stderr (rewritten in place on a
terminal, else repeated at most every ``log_interval_s`` and once at the end)
with what, how far and the estimated time left, and keeps a Prefect progress
artifact of the run (`prefect.artifacts.create_progress_artifact`) up to date
at most every ``artifact_interval_s``.  ``VIEWPLAN_QUIET=1`` (``viewplan plan
--quiet``) silences the terminal lines; the artifacts stay.  `Progress.on_iteration`
has the signature of the core solvers' ``on_iteration(i, values)`` callbacks; with
``series`` it also streams those values to the live viewer (``plots/<stage>/<name>``
on the stage's iteration timeline), so a solver's cost is seen as it goes.

The ETA is the work left at the rate measured since the first update that
counted work (`estimate_eta_s`): a stage's one-off start (reading its inputs,
compiling a kernel, the first chunk of a pool) is left out of the rate, and
until a second such update the line says ``ETA ?`` rather than a guess.  A
stage whose end is not known in advance (a search ended by a stall) updates its
total as it goes (``update(done, total=...)``).  A kernel that runs for long
without returning counts its work into an array that `Progress.polling` reads
from a thread of its own.  With a run folder every line is also kept as a
record (`RECORD_NAME`, JSON lines: time, done, total, ETA), never part of an
artifact or its hash, so that the benchmark can compare the ETA shown at a
tenth of a stage with the time the stage took.

Nothing here may change a result: progress is reported, never acted on.
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import logging
import math
import os
import re
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

__all__ = ["QUIET_ENV", "RECORD_NAME", "POLL_INTERVAL_S", "Progress", "chunk_reporter", "gather", "format_line", "estimate_eta_s",
           "progress_artifacts_enabled", "read_records"]

#: set to "1" to silence the terminal progress lines (``viewplan plan --quiet``)
QUIET_ENV = "VIEWPLAN_QUIET"

#: the progress records of a run folder, relative to it (JSON lines, appended)
RECORD_NAME = ".viewplan/progress.jsonl"

#: seconds between two records of one stage (the first counted update and the last are always kept)
RECORD_INTERVAL_S = 0.1

_log = logging.getLogger("viewplan.progress")
_PRINT_LOCK = threading.Lock()


def _fmt_seconds(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    if s < 60:
        return f"{s:.1f} s"
    m, s = divmod(int(round(s)), 60)
    return f"{m}:{s:02d} min" if m < 60 else f"{m // 60}:{m % 60:02d} h"


def estimate_eta_s(reference: tuple[float, float] | None, elapsed_s: float, done: float, total: float) -> float:
    """Seconds left: the work left at the rate measured since ``reference``; NaN while it cannot be known.

    Parameters
    ----------
    reference : (elapsed_s, done) of the first update that counted work (done > 0), or None
    elapsed_s : seconds since the stage began, now
    done, total : work done and work in all, in the stage's unit

    Returns
    -------
    float
        s; 0 once ``done >= total``; NaN without a reference or before any work after it (the
        rate of the stage's start, which includes its one-off costs, is never used).
    """
    if total <= 0 or done >= total:
        return 0.0
    if reference is None:
        return float("nan")
    t1, d1 = reference
    if done <= d1 or elapsed_s <= t1:
        return float("nan")
    return (total - done) * (elapsed_s - t1) / (done - d1)


def format_line(what: str, done: float, total: float, elapsed_s: float, unit: str = "", note: str = "",
                *, over: bool = False, eta_s: float = float("nan")) -> str:
    """``what  done/total unit  pct  elapsed  ETA`` (``eta_s`` NaN: "ETA ?"; ``over``: "done")."""
    if total <= 0 and done <= 0:  # a stage that had nothing of its unit to do (a search that was not needed)
        tail = (f"no {unit} needed" if unit else "nothing to count") + f"  {_fmt_seconds(elapsed_s)} elapsed  done"
        return f"{what:<22s} {tail}" + (f"  {note}" if note else "")
    frac = min(1.0, done / total) if total > 0 else 1.0
    eta = eta_s
    head = f"{what:<22s} {int(done):>7,}/{int(total):,}" + (f" {unit}" if unit else "")
    tail = f"{100 * frac:5.1f} %  {_fmt_seconds(elapsed_s)} elapsed"
    tail += "  done" if frac >= 1.0 or over else f"  ETA {_fmt_seconds(eta)}"
    return f"{head}  {tail}" + (f"  {note}" if note else "")


def progress_artifacts_enabled() -> bool:
    """Whether a Prefect run (flow or task) is active here, so that an artifact can be linked to it."""
    try:
        from prefect.context import FlowRunContext, TaskRunContext

        return FlowRunContext.get() is not None or TaskRunContext.get() is not None
    except Exception:  # noqa: BLE001
        return False


def _artifact_key(what: str) -> str:
    return re.sub(r"[^a-z0-9-]+", "-", what.lower()).strip("-")[:60] or "progress"


_RECORD_LOCK = threading.Lock()


def read_records(run_dir: str | Path) -> list[dict]:
    """The progress records of a run folder (`RECORD_NAME`), in the order written; [] if none.

    Each: ``id`` (one per progress line), ``what``, ``stage``, ``unit``, ``t_s`` (s since the
    stage's line began), ``done``, ``total``, ``eta_s`` (s, None while unknown), ``final``.
    """
    path = Path(run_dir) / RECORD_NAME
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:  # a line cut by a killed run
            continue
    return out


class Progress:
    """Progress of one long stage: terminal line, Prefect progress artifact, live plots, records.

    Parameters
    ----------
    what : what is counted, for people ("visibility chunks", "tour iterations")
    total : how many there are (0 is allowed: done at once); `update` may change it
    unit : the unit of ``total`` (printed after the count)
    stage : the stage name (entity paths of the live plots; default ``what``)
    series : names of the callback's values to stream to the live viewer (``on_iteration``)
    timeline : the live plots' timeline (default ``<stage>_iteration``)
    log_interval_s : on a non-terminal stream, seconds between repeated lines
    artifact_interval_s : seconds between updates of the Prefect artifact
    stream : where the lines go (default stderr)
    run_dir : the run folder (names the live recording, holds the records; without it neither)
    since_start : measure the rate from the line's start, not from its first update: for a stage
        counted in shares of its estimated work (its phases weighed beforehand), which has no
        one-off start of its own in the count
    """

    def __init__(self, what: str, total: int, *, unit: str = "", stage: str | None = None,
                 series: Sequence[str] = (), timeline: str | None = None, log_interval_s: float = 5.0,
                 artifact_interval_s: float = 2.0, stream=None, run_dir: str | None = None,
                 since_start: bool = False) -> None:
        self.what, self.total, self.unit = what, max(0, int(total)), unit
        self.stage = stage or _artifact_key(what).replace("-", "_")
        self.series = tuple(series)
        self.timeline = timeline or f"{self.stage}_iteration"
        self.done = 0.0
        self.reference: tuple[float, float] | None = None
        self._stream = stream if stream is not None else sys.stderr
        self._quiet = os.environ.get(QUIET_ENV, "") not in ("", "0")
        self._tty = bool(getattr(self._stream, "isatty", lambda: False)())
        self._log_interval = log_interval_s
        self._artifact_interval = artifact_interval_s
        self._last_print = self._last_artifact = self._last_live = self._last_record = -math.inf
        self._artifact_id = None
        self._artifact_failed = False
        self._closed = False
        self._held, self._note = False, ""
        self._live = None
        self._run_dir = run_dir
        self._record_path = Path(run_dir) / RECORD_NAME if run_dir else None
        self._id = f"{self.stage}:{time.time():.6f}:{id(self):x}"
        self._artifact(force=True)
        self.t0 = time.perf_counter()  # after the artifact's creation: the clock is the stage's
        if since_start:
            self.reference = (0.0, 0.0)
        self._record(force=True)

    def on_share(self, share: float) -> None:
        """A core function's ``on_progress(share)`` callback: ``share`` (0 .. 1) of its estimated work is done
        (the line ends with `finish`, not here)."""
        self.update(min(int(share * self.total), max(self.total - 1, 0)))

    def finish(self, *, note: str = "") -> None:
        """All the work is done: the line ends at its total."""
        self.update(self.total, note=note)
        self.close(note=note)

    # ------------------------------------------------------------ reporting

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def eta_s(self) -> float:
        """Seconds left (`estimate_eta_s`; NaN while unknown, and from `hold` on)."""
        if self._held:
            return float("nan")
        return estimate_eta_s(self.reference, self.elapsed(), self.done, self.total)

    def hold(self, note: str) -> None:
        """The rest of the stage is not counted in the line's unit (a solver's last phase): from now on
        the line says ``ETA ?`` with ``note`` until it closes."""
        self._held, self._note = True, note
        self._print(final=False, note=note)
        self._record(force=True)

    def line(self, note: str = "") -> str:
        return format_line(self.what, self.done, self.total, self.elapsed(), self.unit, note, over=self._closed,
                           eta_s=self.eta_s())

    def _record(self, force: bool = False) -> None:
        """Append (time, done, total, ETA) to the run folder's records, at most every `RECORD_INTERVAL_S`."""
        if self._record_path is None:
            return
        now = time.perf_counter()
        if not force and now - self._last_record < RECORD_INTERVAL_S:
            return
        self._last_record = now
        eta = self.eta_s()
        rec = {"id": self._id, "what": self.what, "stage": self.stage, "unit": self.unit,
               "t_s": round(now - self.t0, 4), "done": round(self.done, 3), "total": int(self.total),
               "eta_s": round(eta, 3) if math.isfinite(eta) else None, "final": self._closed}
        try:
            with _RECORD_LOCK:
                self._record_path.parent.mkdir(parents=True, exist_ok=True)
                with open(self._record_path, "a", encoding="utf-8") as fh:
                    fh.write(json.dumps(rec) + "\n")
        except OSError as exc:  # a record must never stop a stage
            _log.debug("progress record of %s not written: %s", self.what, exc)
            self._record_path = None

    def _print(self, final: bool, note: str = "") -> None:
        if self._quiet or (not final and self.total == 0):
            return
        now = time.perf_counter()
        if not final and now - self._last_print < (0.2 if self._tty else self._log_interval):
            return
        self._last_print = now
        text = self.line(note)
        with _PRINT_LOCK:
            try:
                if self._tty:
                    self._stream.write("\r\x1b[2K" + text + ("\n" if final else ""))
                else:
                    self._stream.write(text + "\n")
                self._stream.flush()
            except (OSError, ValueError):  # a closed stream must not stop a stage
                self._quiet = True

    def _artifact(self, force: bool = False) -> None:
        if self._artifact_failed:
            return
        now = time.perf_counter()
        if not force and now - self._last_artifact < self._artifact_interval:
            return
        self._last_artifact = now
        pct = 100.0 * (min(1.0, self.done / self.total) if self.total and not self._closed else 1.0)
        try:
            from prefect.artifacts import create_progress_artifact, update_progress_artifact

            if self._artifact_id is None:
                if not progress_artifacts_enabled():
                    self._artifact_failed = True
                    return
                self._artifact_id = create_progress_artifact(
                    progress=pct, key=_artifact_key(f"progress-{self.what}"),
                    description=f"{self.what}: {int(self.done):,}/{self.total:,} {self.unit}".strip())
            else:
                update_progress_artifact(self._artifact_id, progress=pct,
                                         description=f"{self.what}: {int(self.done):,}/{self.total:,} {self.unit}".strip())
        except Exception as exc:  # noqa: BLE001 (no server, no run: the terminal line still works)
            _log.debug("progress artifact of %s not written: %s", self.what, exc)
            self._artifact_failed = True

    def update(self, done: float, *, total: int | None = None, note: str = "") -> None:
        """``done`` of ``total`` are finished (``total``: a new total, for a stage whose end is projected;
        ``done`` may be fractional: a unit partly done, the line shows whole units)."""
        if total is not None:
            self.total = max(0, int(total))
        self.done = min(float(done), self.total) if self.total else float(done)
        if self.total > 0 and self.done >= self.total:
            self.close(note=note)
            return
        first = self.reference is None and self.done > 0
        if first:  # the rate is measured from here: the stage's start is not in it
            self.reference = (self.elapsed(), float(self.done))
        self._print(final=False, note=note or self._note)
        self._artifact(force=False)
        self._record(force=first)

    def advance(self, n: int = 1, *, note: str = "") -> None:
        self.update(self.done + n, note=note)

    def on_iteration(self, i: int, values: Mapping[str, Any] | None = None) -> None:
        """A core solver's ``on_iteration(i, values)`` callback: iteration ``i`` (from 0) is done."""
        self.update(i + 1)
        if self.series and values:
            self._stream_live(i, values)

    def _stream_live(self, i: int, values: Mapping[str, Any]) -> None:
        from tasks.live import VIEWER_ENV, live_stream  # (small: no stage logger behind it)

        url = os.environ.get(VIEWER_ENV)
        now = time.perf_counter()
        if not url or now - self._last_live < 0.2 or self._live is False:
            return
        self._last_live = now
        try:
            if self._run_dir is None:
                self._live = False
                return
            import rerun as rr

            rec = live_stream(url, self._run_dir)
            rec.set_time(self.timeline, sequence=int(i))
            from rerun_blueprints.paths import Paths

            for name in self.series:
                v = values.get(name)
                if isinstance(v, (int, float)) and math.isfinite(float(v)):
                    rec.log(Paths.plot(self.stage, name), rr.Scalars(float(v)))
        except Exception as exc:  # noqa: BLE001
            _log.debug("live values of %s not sent: %s", self.what, exc)
            self._live = False

    def close(self, *, note: str = "") -> None:
        """The stage is over (a solver may stop before ``total``): the final line, the artifact at 100 %."""
        if self._closed:
            return
        self._closed = True
        if self.total and self.done < self.total:
            note = note or "stopped early"
        self._print(final=True, note=note)
        self._artifact(force=True)
        self._record(force=True)

    @contextlib.contextmanager
    def polling(self, read: Callable[[], tuple[int, int | None]], interval_s: float | None = None) -> Iterator["Progress"]:
        """Update from ``read() -> (done, total or None)`` every ``interval_s`` (`POLL_INTERVAL_S`) in a thread of its own.

        For a kernel that runs long without returning (a numba loop without the GIL): it
        counts its work into an array ``read`` looks at, and this thread reports it (with
        the caller's context, so that the Prefect artifact is still the stage's).  A read
        that reaches the total is not reported before the block ends: only the stage ends
        its line.  At the end of the block the last read is reported (a kernel that did all
        its work closes the line).  Nothing the kernel computes depends on it.
        """
        interval_s = POLL_INTERVAL_S if interval_s is None else interval_s
        stop = threading.Event()

        def report() -> None:
            done, total = read()
            if done < (self.total if total is None else total):
                self.update(done, total=total)

        def loop() -> None:
            while not stop.wait(interval_s):
                try:
                    report()
                except Exception as exc:  # noqa: BLE001 (a report must never stop a stage)
                    _log.debug("progress of %s not read: %s", self.what, exc)
                    return

        thread = threading.Thread(target=contextvars.copy_context().run, args=(loop,), daemon=True,
                                  name=f"progress-{self.stage}")
        thread.start()
        try:
            yield self
        finally:
            stop.set()
            thread.join()
        done, total = read()
        self.update(done, total=total)

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


#: seconds between two looks at a running stage's work (`Progress.polling`, `gather`): short enough that a
#: stage of a few seconds has its second counted update, and so its rate, within a tenth of its run (at
#: 0.2 s the bunny's 3.7 s of masks, whose chunks count from 0.3 s on, had none at 0.37 s)
POLL_INTERVAL_S = 0.1

#: what the running mapped tasks of this process have done of their chunks: (run folder, stage, chunk start) -> units
_PARTIAL: dict[tuple[str, str, int], float] = {}


def chunk_reporter(run_dir: str, stage: str, span: Sequence[int]) -> Callable[[float], None]:
    """``report(done)`` for a mapped task's core loop: ``done`` units of its chunk ``span`` are finished
    (fractional: a unit partly done).

    Read by the `gather` of that stage in the same process (the thread runner), so that its line
    moves while the chunks run; on a Dask worker nothing reads it and the line counts whole
    chunks.  A plain dictionary store: it costs nothing and changes nothing computed.
    """
    key = (str(run_dir), stage, int(span[0]))

    def report(done: float) -> None:
        _PARTIAL[key] = float(done)

    return report


def _finished(future: Any) -> bool:
    """Whether a Prefect future's task has ended, without blocking.

    The future's own executor future is asked (``concurrent.futures.Future.done`` on the thread
    runner, ``distributed.Future.done`` on Dask).  ``prefect.futures.wait`` with a timeout is not
    used here: it stops its wait with an exception raised into the waiting thread, which can land
    while that thread holds a future's callback lock, and the plan then hangs once every chunk
    has finished (seen once in three suite runs, polling every 0.2 s).
    """
    wrapped = getattr(future, "wrapped_future", None)
    done = getattr(wrapped, "done", None)
    if callable(done):
        return bool(done())
    state = getattr(future, "state", None)
    return bool(state is not None and state.is_final())


def gather(futures: Iterable[Any], what: str, *, unit: str = "chunks", poll_s: float | None = None,
           run_dir: str | None = None, stage: str | None = None, spans: Sequence[Sequence[int]] | None = None) -> list:
    """Wait for mapped task futures with a progress line; their results, in order.

    Works for any task runner (threads or Dask): finished futures are counted
    as they come (`_finished`, polled every ``poll_s``), then every result is
    taken in the futures' order, so the outcome is that of ``futures.result()``.  With
    ``run_dir`` the line's records go to that run folder.  With ``spans`` (each future's
    ``[start, stop)``, ``unit`` then naming what they count) the line counts the units of the
    finished chunks plus what the running ones reported (`chunk_reporter` under ``stage``).
    """
    poll_s = POLL_INTERVAL_S if poll_s is None else poll_s
    futures = list(futures)
    sizes = [int(b) - int(a) for a, b in spans] if spans is not None else [1] * len(futures)
    keys = [(str(run_dir), stage, int(a)) for a, _ in spans] if spans is not None else []
    bar = Progress(what, sum(sizes), unit=unit, run_dir=run_dir, stage=stage)
    index = {id(f): i for i, f in enumerate(futures)}
    pending = list(futures)
    while pending:
        not_done = [f for f in pending if not _finished(f)]
        if len(not_done) == len(pending):
            time.sleep(poll_s)
            not_done = [f for f in pending if not _finished(f)]
        running = {index[id(f)] for f in not_done}
        done = sum(n for i, n in enumerate(sizes) if i not in running)
        if running and keys:  # a running chunk may report all its units before it returns
            done = max(0, min(done + sum(min(_PARTIAL.get(keys[i], 0), sizes[i]) for i in running), sum(sizes) - 1))
        bar.update(done)
        pending = list(not_done)
    bar.close()
    for k in keys:
        _PARTIAL.pop(k, None)
    return [f.result() for f in futures]
