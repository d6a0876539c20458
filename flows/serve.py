"""Operations: a part inbox planned on a schedule (the server itself: `flows.server`).

    serve_inbox(inbox, out_dir, ...)    ``viewplan serve``: serves the ``inbox`` deployment of
                                        `inbox_flow` on an interval schedule
    inbox_flow(inbox, out_dir, ...)     one scan: claim the new parts, plan each, settle each

`inbox_flow` plans each claimed part by calling `flows.plan.plan_part` as a
subflow, not through ``run_deployment`` of a plan deployment: the plan runs in
the process that holds the part's lease, so the lease (an ``flock``, see
`flows.inbox`) is exactly "someone is planning this part", and a plan can never
outlive the claim it belongs to (a ``run_deployment`` child would keep running
after its parent was killed, and a re-claim would plan the part a second time).
A subflow also keeps the configuration a typed `PlanConfig` (Dask address
included) and lets bad input be told from a crash by its exception type; a
deployment run would add a process start (3-20 s here) per part and report
only a state.

A lost Prefect server is nobody's part's fault: a plan that fails because the API
stopped answering (`lost_server`) costs its part no attempt and ends the scan (the
next one re-claims what is left), and `serve_inbox` waits for the server to answer
again (it starts its own again) instead of ending with the runner's connection error.

Wiring only: names, folders and numbers come from the caller (the CLI).
"""

from __future__ import annotations

import os
import sys
import time
import traceback
from pathlib import Path
from typing import Any

from prefect import flow

from flows.server import start_server
from flows.inbox import (
    claim_config_text,
    claim_parts,
    hash_entry,
    list_inbox,
    record_attempt,
    release_leases,
    settle_claim,
)

__all__ = [
    "DEPLOYMENT_NAME",
    "RECONNECT_S",
    "ServerLostError",
    "inbox_flow",
    "lost_server",
    "plan_claim",
    "serve_inbox",
]

#: the deployment `serve_inbox` serves (``inbox/inbox``)
DEPLOYMENT_NAME = "inbox"
#: how long `serve_inbox` waits for a lost Prefect server to answer again before it gives up, s
RECONNECT_S = 600.0
#: seconds between two health checks of a lost server
_HEALTH_POLL_S = 2.0
#: summary keys kept in the inbox's ledger
_LEDGER_SUMMARY_KEYS = ("faces", "seed_faces", "valid_viewpoints", "greedy_count", "measurable_area_fraction", "selected_count")


# ---------------------------------------------------------------- the inbox


def plan_claim(inbox: str, claim: dict, out_dir: str, *, max_attempts: int = 3) -> dict:
    """Plan one claimed part as a ``plan_part`` subflow and settle it; returns what happened.

    Bad input (configuration, corrupt or open mesh, unsupported file) settles the
    part in ``failed/`` at once.  Any other error is an attempt: the part stays
    claimed and the next scan retries it, until ``max_attempts`` have failed.
    """
    from flows.plan import plan_part
    from tasks.report import config_digest
    from viewplan.config import ConfigError, load_config
    from viewplan.errors import InputError

    text = claim_config_text(claim)
    try:
        config = load_config(_snapshot(claim) if text is not None else None)
    except ConfigError as exc:
        error = f"configuration {claim['config_source']}: {exc}"
        settle_claim(inbox, claim, {"state": "failed", "error": error, "retryable": False})
        return {"entry": claim["entry"], "state": "failed", "error": error}
    # the flow run is named like the plan's run folder (the entry and the configuration's digest)
    named = plan_part.with_options(flow_run_name=f"plan-{claim['entry']}-{config_digest(config)}")
    try:
        summary = named(part=claim["part"], config=config, out_dir=out_dir)
    except InputError as exc:
        error = _inbox_message(str(exc), claim)
        settle_claim(inbox, claim, {"state": "failed", "error": error, "retryable": False})
        return {"entry": claim["entry"], "state": "failed", "error": error}
    except Exception as exc:  # a crash, not the part's fault: retried by the next scan
        if lost_server(exc):  # nor a crash of the plan: not an attempt, and the scan ends
            return {"entry": claim["entry"], "state": "server lost", "error": f"{type(exc).__name__}: {exc}"}
        attempts = record_attempt(claim, exc)
        if attempts < max_attempts:
            return {"entry": claim["entry"], "state": "retry", "error": f"{type(exc).__name__}: {exc}"}
        error = f"planning failed {attempts} times; last: {type(exc).__name__}: {exc}"
        settle_claim(inbox, claim, {"state": "failed", "error": error, "retryable": True,
                                         "traceback": "".join(traceback.format_exception(exc))})
        return {"entry": claim["entry"], "state": "failed", "error": error}
    kept = {k: summary[k] for k in _LEDGER_SUMMARY_KEYS if k in summary}
    settle_claim(inbox, claim, {"state": "processed", "run_dir": summary["run_dir"], "summary": kept})
    return {"entry": claim["entry"], "state": "processed", "run_dir": summary["run_dir"]}


class ServerLostError(RuntimeError):
    """The Prefect server stopped answering and did not answer again in time."""


def lost_server(exc: BaseException) -> bool:
    """Whether ``exc`` is a lost connection to the Prefect API, itself or through what it wraps.

    Looks through ``__cause__``, ``__context__`` and the members of exception groups
    (the runner raises its poll's ``httpx.ConnectError`` inside a task group's) for an
    ``httpx.TransportError`` (connection refused or reset, a timeout) or a ``ConnectionError``.
    """
    import httpx

    seen: set[int] = set()
    stack: list[BaseException] = [exc]
    while stack and len(seen) < 1000:
        e = stack.pop()
        if id(e) in seen:
            continue
        seen.add(id(e))
        if isinstance(e, (httpx.TransportError, ConnectionError)):
            return True
        stack += [x for x in (*getattr(e, "exceptions", ()), e.__cause__, e.__context__) if x is not None]
    return False


def _inbox_message(message: str, claim: dict) -> str:
    """An error of the planner in the inbox's terms: the part's own name, the inbox's remedy."""
    message = message.replace(claim["part"], claim["name"])
    if "--repair" in message:
        stem = Path(claim["name"]).stem
        message += f" (in the inbox: drop it again with a {stem}.toml beside it holding [mesh] repair = true)"
    return message


def _snapshot(claim: dict) -> str:
    return str(Path(claim["dir"]) / "config.toml")


@flow(name="inbox", log_prints=True, persist_result=False)
def inbox_flow(
    inbox: str,
    out_dir: str = "runs",
    default_config: str | None = None,
    min_age_s: float = 2.0,
    max_attempts: int = 3,
) -> dict:
    """Scan the inbox once: claim new parts (and stale claims), plan each, settle each.

    Parameters
    ----------
    inbox : folder parts are dropped into
    out_dir : folder of the run folders
    default_config : TOML for parts with no ``<stem>.toml`` or ``part.toml`` beside them (None: defaults)
    min_age_s : a file modified more recently than this may still be arriving and waits, s
    max_attempts : crashes tolerated per part before it is settled as failed

    Returns
    -------
    dict : ``claimed`` (count), ``results`` (entry, state, run_dir or error, per claim)
    """
    # the inbox's bookkeeping is plain operations code (flows.inbox), not stages: no task runs
    names = list_inbox(inbox, min_age_s=min_age_s)
    hashed = [h for h in (hash_entry(inbox, name) for name in names) if h is not None]
    claims = claim_parts(inbox, hashed, default_config=default_config)
    results = []
    try:
        for claim in claims:
            how = "re-claimed (its planner died)" if claim["adopted"] else "claimed"
            print(f"{claim['entry']}: {how}, configuration {claim['config_source']}")
            result = plan_claim(inbox, claim, out_dir, max_attempts=max_attempts)
            print(f"{claim['entry']}: {result['state']} {result.get('run_dir') or result.get('error', '')}")
            results.append(result)
            if result["state"] == "server lost":
                break  # the other claims wait for the next scan, none spending an attempt
    finally:
        release_leases(claims)  # a claim left unsettled is retried by the next scan
    return {"claimed": len(claims), "results": results}


def serve_inbox(
    inbox: str | Path,
    out_dir: str | Path,
    *,
    interval_s: float = 60.0,
    default_config: str | None = None,
    min_age_s: float = 2.0,
    max_attempts: int = 3,
    name: str = DEPLOYMENT_NAME,
    reconnect_s: float = RECONNECT_S,
) -> None:
    """Serve `inbox_flow` as a deployment on an interval schedule until interrupted (``viewplan serve``).

    Needs a Prefect server: ``PREFECT_API_URL``, else one is started here with
    its database in ``<out_dir>/.viewplan/server`` and stopped on exit.  One run
    at a time (``limit=1``); runs that fell due while nothing served them run in
    turn on restart, each finding little to do.  The schedule is not paused on
    shutdown, since restarts are expected.  Call
    `flows.cli.configure_environment` first.

    When the server stops answering, serving waits for it (one line says so; a
    server started here is started again on its port and database) and goes on
    once it answers; after ``reconnect_s`` of one outage without an answer it ends
    with `ServerLostError`, for a service manager to restart it.
    """
    inbox = str(Path(inbox).expanduser().resolve())
    out_dir = str(Path(out_dir).expanduser().resolve())
    Path(inbox).mkdir(parents=True, exist_ok=True)
    if default_config is not None:
        default_config = str(Path(default_config).expanduser().resolve())
    parameters = {"inbox": inbox, "out_dir": out_dir, "default_config": default_config,
                  "min_age_s": float(min_age_s), "max_attempts": int(max_attempts)}
    server = None
    if not os.environ.get("PREFECT_API_URL"):
        server = start_server(Path(out_dir) / ".viewplan" / "server")
        os.environ["PREFECT_API_URL"] = server.api_url
        print(f"started a Prefect server at {server.api_url} (set PREFECT_API_URL to use another)", flush=True)
    url = os.environ["PREFECT_API_URL"]
    print(f"serving the inbox {inbox} every {float(interval_s):g} s; to scan it now, from any shell: "
          f"{run_now_command(url, name)}", flush=True)
    try:
        for outage in range(1, 10**9):  # one pass per outage of the server; ends by interrupt or ServerLostError
            try:
                _serve_deployment(name, float(interval_s), parameters)
                return
            except Exception as exc:
                if not lost_server(exc):
                    raise
                print(f"lost the Prefect server at {url} ({type(exc).__name__}); waiting up to {reconnect_s:.0f} s "
                      f"for it to answer (outage {outage})", flush=True)
                if server is not None and server.process.poll() is not None:
                    server = _restart_server(server, reconnect_s)
                if not _wait_for_server(url, reconnect_s):
                    raise ServerLostError(f"the Prefect server at {url} has not answered for {reconnect_s:.0f} s; "
                                          "start it again, then viewplan serve") from exc
                print(f"the Prefect server at {url} answers again: serving the inbox", flush=True)
    finally:
        if server is not None:
            server.stop()


def run_now_command(api_url: str, name: str = DEPLOYMENT_NAME) -> str:
    """The shell command that runs the served deployment now, as it works from any shell: the
    ``prefect`` of this Python's environment, with the server's API URL."""
    import shlex

    exe = Path(sys.executable).with_name("prefect")
    head = shlex.quote(str(exe)) if exe.is_file() else f"{shlex.quote(sys.executable)} -m prefect"
    return f"PREFECT_API_URL={shlex.quote(api_url)} {head} deployment run {shlex.quote(f'inbox/{name}')}"


def _serve_deployment(name: str, interval_s: float, parameters: dict) -> None:
    """`inbox_flow`'s deployment served from this process until interrupted (raises what the runner raises)."""
    from prefect.deployments.runner import EntrypointType
    from prefect.settings import PREFECT_API_URL, temporary_settings

    with temporary_settings(updates={PREFECT_API_URL: os.environ["PREFECT_API_URL"]}):
        inbox_flow.serve(
            name=name,
            interval=interval_s,
            parameters=parameters,
            limit=1,
            pause_on_shutdown=False,
            print_starting_message=False,  # its suggested command needs this venv and PREFECT_API_URL: ours says both
            entrypoint_type=EntrypointType.MODULE_PATH,
        )


def _wait_for_server(api_url: str, timeout_s: float) -> bool:
    """Poll ``/health`` every `_HEALTH_POLL_S` until it answers (True) or ``timeout_s`` has passed (False)."""
    import urllib.request

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(f"{api_url}/health", timeout=_HEALTH_POLL_S) as r:  # noqa: S310 (loopback)
                if r.status == 200:
                    return True
        except OSError:
            pass
        if time.monotonic() >= deadline:
            return False
        time.sleep(min(_HEALTH_POLL_S, max(0.0, deadline - time.monotonic())))


def _restart_server(server: Any, timeout_s: float) -> Any:
    """Start the server this process started (and lost) again, on its port and database."""
    server.kill()
    port = int(server.api_url.rsplit(":", 1)[1].split("/", 1)[0])
    print(f"starting the Prefect server again on port {port}", flush=True)
    return start_server(server.db_dir, port=port, timeout_s=timeout_s)
