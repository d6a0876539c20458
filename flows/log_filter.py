"""Prefect's logs of a run that failed on bad input: the one line, not a traceback.

When a task raises `viewplan.errors.InputError` (an open mesh, a corrupt file, an
impossible parameter), Prefect's task and flow engines log the failure with the
exception's traceback, on the console and to the API (the UI's log view).  The
traceback says nothing about the input; the exception's message says everything.
`install_log_filters` attaches a filter to the handlers Prefect configured that
drops the traceback of such records and keeps their message (one line).

With ``console_tracebacks=False`` (the command line's choice) the console
handlers format every record without its traceback: the command line writes the traceback of an
internal error to a log file and names it in its one line, so the console shows
states and messages only.  The API handlers keep the tracebacks of internal
errors, so the UI still shows them.

Processes the command line does not run itself (the flow runs ``viewplan serve``
starts in subprocesses, Dask workers) get the same filter from the logging
configuration `write_logging_config` writes: Prefect's own default with the filter
on every handler, named by ``PREFECT_LOGGING_SETTINGS_PATH``, which they inherit.
"""

from __future__ import annotations

import logging
from pathlib import Path

from viewplan.errors import InputError

__all__ = [
    "InputErrorFilter", "MessageOnlyFormatter", "install_log_filters", "write_logging_config", "caused_by_input",
]

#: the filter's name in the logging configuration `write_logging_config` writes
FILTER_NAME = "viewplan_input_errors"


def caused_by_input(exc: BaseException | None) -> bool:
    """True when ``exc`` is an `InputError` or was raised from one (``raise ... from``).

    An exception merely raised while handling one (``__context__``) is a failure of
    the handling, an internal error, and keeps its traceback.
    """
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, InputError):
            return True
        seen.add(id(exc))
        exc = exc.__cause__
    return False


def _strip_traceback(record: logging.LogRecord) -> None:
    record.exc_info = None
    record.exc_text = None
    record.stack_info = None


class InputErrorFilter(logging.Filter):
    """Keeps every record; drops the traceback of one about an `InputError`.

    Also makes one line of a traceback logged by the embedded Prefect server's own
    services (``prefect.server.*``; for example its event recorder losing a race with
    its own shutdown on a loaded machine): that is the server's housekeeping, not the
    plan's, and the plan's outcome is what the command line reports.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and caused_by_input(record.exc_info[1]):
            _strip_traceback(record)
        elif record.exc_info and record.name.startswith("prefect.server"):
            exc = record.exc_info[1]
            record.msg = f"{record.getMessage()} ({type(exc).__name__}: {exc})"
            record.args = None
            _strip_traceback(record)
        return True


class MessageOnlyFormatter(logging.Formatter):
    """Formats a record as its handler's formatter does, without traceback or stack.

    A formatter rather than a filter: a filter that dropped the traceback would
    drop it for every later handler of the same record (the API's too).
    """

    def __init__(self, inner: logging.Formatter | None) -> None:
        super().__init__()
        self.inner = inner or logging.Formatter()

    def format(self, record: logging.LogRecord) -> str:
        saved = record.exc_info, record.exc_text, record.stack_info
        record.exc_info, record.exc_text, record.stack_info = None, None, None
        try:
            return self.inner.format(record)
        finally:
            record.exc_info, record.exc_text, record.stack_info = saved


def _prefect_handlers() -> list[logging.Handler]:
    """The handlers Prefect's logging configuration created (console, API, ...), each once."""
    loggers = [logging.getLogger()]
    loggers += [lg for lg in logging.Logger.manager.loggerDict.values() if isinstance(lg, logging.Logger)]
    out: list[logging.Handler] = []
    for lg in loggers:
        for h in lg.handlers:
            if type(h).__module__.startswith("prefect.") and h not in out:
                out.append(h)
    return out


def install_log_filters(*, console_tracebacks: bool = True) -> None:
    """Attach the filter to every handler of Prefect's logging configuration (set up here if not yet).

    Parameters
    ----------
    console_tracebacks : bool
        False: Prefect's console (stream) handlers drop every traceback, not only
        those of input errors.

    Idempotent: a handler gets the filter (and the formatter) once.
    """
    from prefect.logging.configuration import ensure_logging_setup

    ensure_logging_setup()  # Prefect configures its handlers lazily; make them exist now
    for handler in _prefect_handlers():
        if not any(isinstance(f, InputErrorFilter) for f in handler.filters):
            handler.addFilter(InputErrorFilter())
        console = isinstance(handler, logging.StreamHandler)
        if not console_tracebacks and console and not isinstance(handler.formatter, MessageOnlyFormatter):
            handler.setFormatter(MessageOnlyFormatter(handler.formatter))


def write_logging_config(path: str | Path) -> Path:
    """Write Prefect's default logging configuration with `InputErrorFilter` on every handler.

    Parameters
    ----------
    path : str or Path
        Where (a YAML file, for ``PREFECT_LOGGING_SETTINGS_PATH``); rewritten only
        when its content differs, atomically (concurrent runs share it).

    Returns
    -------
    Path
        ``path``.  Prefect's ``${SETTING}`` templates are kept, so Prefect still
        fills in its levels from the settings of each process.  Prefect is not
        imported (only its package's default file is read).
    """
    import importlib.util
    import os
    import uuid

    import yaml

    spec = importlib.util.find_spec("prefect")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("Prefect is not installed (a declared dependency of viewplan)")
    default = Path(next(iter(spec.submodule_search_locations))) / "logging" / "logging.yml"
    config = yaml.safe_load(default.read_text(encoding="utf-8"))
    config.setdefault("filters", {})[FILTER_NAME] = {"()": f"{__name__}.InputErrorFilter"}
    for handler in config.get("handlers", {}).values():
        handler["filters"] = [*handler.get("filters", []), FILTER_NAME]
    text = "# written by viewplan: Prefect's default logging.yml, InputErrorFilter on every handler\n"
    text += yaml.safe_dump(config, sort_keys=False)
    path = Path(path)
    if not path.is_file() or path.read_text(encoding="utf-8") != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    return path
