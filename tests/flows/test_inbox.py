"""The part inbox against a real ``prefect server start`` on 127.0.0.1 (started here, stopped at the end).

- a batch (two good parts, a renamed copy, a corrupt file, an open mesh, a bad
  configuration, a hostile name) through `inbox_flow` called directly against the
  server: each good part planned once, the bad ones in ``failed/`` with reports;
  the same files dropped again are planned never again;
- leases: a claim whose planner was SIGKILLed is re-claimed, one whose planner
  lives is not (no Prefect needed);
- the served deployment on a 3 s schedule, its serving process and flow run
  SIGKILLed in the middle of a plan and started again: the part ends processed
  once, what was computed before the kill is not computed again, nothing lost.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from flows import inbox as ib
from tests.flows.prefect_server import ROOT, client_env, session_server, write_block, write_open_mesh

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(request):
    return session_server(request.config)


@pytest.fixture()
def api(server):
    from prefect.settings import PREFECT_API_URL, temporary_settings

    with temporary_settings(updates={PREFECT_API_URL: server.api_url}):
        yield server.api_url


def _plan_runs(api_url: str) -> dict[str, list[str]]:
    """plan_part flow-run name -> the states of the runs of that name, from the server."""
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import FlowFilter, FlowFilterName

    with get_client(sync_client=True) as client:
        runs = client.read_flow_runs(flow_filter=FlowFilter(name=FlowFilterName(any_=["plan_part"])), limit=200)
    out: dict[str, list[str]] = {}
    for r in runs:
        out.setdefault(r.name, []).append(r.state.type.value if r.state else "?")
    return out


def _outside(root: Path, inbox: Path) -> list[Path]:
    return [p for p in root.rglob("*evil*") if not p.resolve().is_relative_to(inbox.resolve())]


def _entry(run_dir: Path) -> str:
    """The inbox entry of a run folder: ``<stem>-<sha12>``, the folder's name without its configuration's digest."""
    return run_dir.name.rsplit("-", 1)[0]


def test_a_batch_ends_planned_once_or_failed_with_a_report(api, tmp_path):
    from flows.serve import inbox_flow

    inbox, out = tmp_path / "inbox", tmp_path / "runs"
    inbox.mkdir()
    write_block(inbox / "block.stl")
    shutil.copy(inbox / "block.stl", inbox / "block_copy.stl")  # a renamed copy
    write_block(inbox / "small.stl", size=(16.0, 12.0, 6.0))
    (inbox / "small.toml").write_text("[visibility]\nchunk_viewpoints = 64\n")  # its own configuration
    (inbox / "junk.stl").write_bytes(b"solid x\n facet normal 0 0 1\n garbage\n" * 3)
    write_open_mesh(inbox / "open.stl")
    write_block(inbox / "bad.stl", size=(18.0, 12.0, 6.0))
    (inbox / "bad.toml").write_text("[camera]\nfov_h_deg = 181\n")
    (inbox / "x\\..\\..\\evil.stl").write_bytes(b"not a mesh at all")  # a name that looks like a path
    (inbox / "notes.txt").write_text("not a part")

    result = inbox_flow(str(inbox), str(out), min_age_s=0.0)
    states = {r["entry"].rsplit("-", 1)[0]: r["state"] for r in result["results"]}
    assert states == {"block": "processed", "small": "processed", "junk": "failed", "open": "failed", "bad": "failed",
                      "evil": "failed"}, result

    status = ib.inbox_status(inbox)
    assert status["waiting"] == [] and status["claimed"] == []
    assert sorted(e.rsplit("-", 1)[0] for e in status["processed"]) == ["block", "block_copy", "small"]
    assert sorted(e.rsplit("-", 1)[0] for e in status["failed"]) == ["bad", "evil", "junk", "notes", "open"]

    # each good part planned once, the copy linked to the same run folder
    runs = {p.stem: Path((inbox / "processed" / p.name).read_text().strip()) for p in (inbox / "processed").glob("*.run")}
    block, copy, small = (next(v for k, v in runs.items() if k.rsplit("-", 1)[0] == n) for n in ("block", "block_copy", "small"))
    assert block == copy and block != small
    for run_dir in (block, small):
        assert (run_dir / "summary.json").is_file() and run_dir.parent == out.resolve()
    plans = _plan_runs(api)
    for run_dir in (block, small):
        assert plans.get(f"plan-{run_dir.name}") == ["COMPLETED"], plans
    # the configuration beside a part is the one planned with; the others get the defaults
    assert "chunk_viewpoints = 64" in (small / "config.toml").read_text()
    assert "chunk_viewpoints = 1024" in (block / "config.toml").read_text()
    assert (inbox / "processed" / f"{_entry(small)}.toml").is_file() and not (inbox / "small.toml").exists()

    # reports name the problem; nothing left the inbox, whatever its name said
    def report(stem: str) -> str:
        (path,) = (inbox / "failed").glob(f"{stem}-*.error.txt")
        return path.read_text()

    assert "corrupt" in report("junk") and "junk.stl" in report("junk") and ".claimed" not in report("junk")
    assert "not closed" in report("open") and "repair = true" in report("open")
    assert "camera.fov_h_deg" in report("bad") and "bad.toml" in report("bad")
    assert "unsupported part format" in report("notes")
    assert "x\\..\\..\\evil.stl" in report("evil")
    assert _outside(tmp_path, inbox) == [] and list(tmp_path.parent.glob("*evil*")) == []
    assert sorted(p.name for p in inbox.iterdir() if not p.name.startswith(".")) == ["failed", "processed"]

    # the same bytes again, under the old name and a new one: linked, never planned again
    write_block(inbox / "block.stl")
    shutil.copy(inbox / "processed" / f"{_entry(small)}.stl", inbox / "renamed.stl")
    again = inbox_flow(str(inbox), str(out), min_age_s=0.0)
    assert again["claimed"] == 0, again
    assert _plan_runs(api) == plans
    assert (inbox / "processed" / f"renamed-{_entry(small).rsplit('-', 1)[1]}.run").read_text().strip() == str(small)
    ledger = json.loads((inbox / ".ledger" / f"{json.loads((small / 'part.json').read_text())['sha256']}.json").read_text())
    assert ledger["names"] == ["small.stl", "renamed.stl"] and ledger["state"] == "processed"
    assert ib.inbox_status(inbox)["waiting"] == []


_HOLD = textwrap.dedent(
    """
    import sys, time
    from flows.inbox import claim_parts, hash_entry, list_inbox
    inbox = sys.argv[1]
    claims = claim_parts(inbox, [hash_entry(inbox, n) for n in list_inbox(inbox, min_age_s=0)])
    print(len(claims), flush=True)
    time.sleep(600)
    """
)


def test_a_claim_is_taken_over_only_when_its_planner_is_dead(tmp_path):
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    write_block(inbox / "a.stl")
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(inbox)], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                              env=client_env("http://127.0.0.1:9/api"))
    try:
        assert holder.stdout.readline().strip() == "1"
        assert ib.claim_parts(str(inbox), []) == []  # its planner lives: not ours
        (claim_dir,) = [p for p in (inbox / ib.CLAIMED).iterdir() if not p.name.startswith(".")]
        assert json.loads((claim_dir / "lease").read_text())["pid"] == holder.pid
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(30)
    (claim,) = ib.claim_parts(str(inbox), [])  # its planner died: taken over
    try:
        assert claim["adopted"] and Path(claim["part"]).is_file() and claim["name"] == "a.stl"
        record = ib.settle_claim(str(inbox), claim, {"state": "processed", "run_dir": str(tmp_path / "run")})
        assert record["names"] == ["a.stl"]
    finally:
        ib.release_leases([claim])
    assert ib.inbox_status(inbox)["processed"] == [claim["entry"]]
    assert ib.claim_parts(str(inbox), []) == []


def test_names_are_never_paths():
    assert ib.safe_stem("../../x.stl") == "x"
    assert ib.safe_stem("..\\..\\x.stl") == "x"
    assert ib.safe_stem("/etc/passwd") == "passwd"
    assert ib.safe_stem("...") == "part" and ib.safe_stem("a b;rm -rf.stl") == "a_b_rm_-rf"
    assert ib.entry_name("../../x.stl", "ab" * 32) == "x-" + "ab" * 6
    assert ib.safe_suffix("x.STL") == ".stl" and ib.safe_suffix("x.stl/../../y") == ""


def test_a_hostile_listing_cannot_move_files_outside(tmp_path):
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    victim = write_block(tmp_path / "x.stl")
    forged = {"name": "../x.stl", "sha256": "0" * 64, "size": 1}
    assert ib.claim_parts(str(inbox), [forged]) == []
    assert victim.is_file() and ib.inbox_status(inbox)["claimed"] == []


_SERVE = textwrap.dedent(
    """
    import sys
    from flows.cli import configure_environment
    inbox, out = sys.argv[1], sys.argv[2]
    configure_environment(out)
    from flows.serve import serve_inbox
    serve_inbox(inbox, out, interval_s=3, min_age_s=0)
    """
)


def _serve(inbox: Path, out: Path, api_url: str, log: Path) -> subprocess.Popen:
    env = client_env(api_url, extra={"PREFECT_RUNNER_POLL_FREQUENCY": "2"})
    with open(log, "ab") as fh:
        return subprocess.Popen([sys.executable, "-c", _SERVE, str(inbox), str(out)], cwd=ROOT, env=env,
                                stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)


def _kill(proc: subprocess.Popen) -> None:
    """SIGKILL the serving process and its flow-run process (its group): a power cut, nobody cleans up."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(30)


def _stop(proc: subprocess.Popen) -> None:
    """SIGINT the serving process (it stops its flow runs), then make sure its process group is gone."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(30)
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # the group this test started: leftover flow-run processes
    except ProcessLookupError:
        pass


def _wait(predicate, timeout_s: float, what: str, log: Path) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}; serve log:\n" + log.read_text(errors="replace")[-4000:])


def test_serving_stopped_mid_plan_and_restarted_loses_and_repeats_nothing(api, tmp_path):
    inbox, out, log = tmp_path / "inbox", tmp_path / "runs", tmp_path / "serve.log"
    inbox.mkdir()
    write_block(inbox / "served.stl", size=(22.0, 10.0, 7.0))
    (inbox / "served.toml").write_text("[visibility]\nchunk_viewpoints = 32\n")

    def planning() -> bool:  # claimed, leased, and the plan's first artifacts are on disk
        claims = [p for p in (inbox / ib.CLAIMED).glob("*") if not p.name.startswith(".")] if (inbox / ib.CLAIMED).is_dir() else []
        return bool(claims) and any(out.glob("served-*/artifacts/validity-*.zarr/zarr.json"))

    first = _serve(inbox, out, api, log)
    try:
        _wait(planning, 240, "the served run to start planning", log)
        assert not any(out.glob("served-*/summary.json"))
    finally:
        _kill(first)
    before = {p.parent.name: json.loads(p.read_text())["attributes"]["lineage"]["created"]
              for p in out.glob("served-*/artifacts/*.zarr/zarr.json")}
    status = ib.inbox_status(inbox)
    assert status["processed"] == [] and len(status["claimed"]) == 1, status  # claimed, not lost, not settled

    second = _serve(inbox, out, api, log)
    try:
        _wait(lambda: ib.inbox_status(inbox)["processed"] != [], 240, "the part to be settled after the restart", log)
    finally:
        _stop(second)
    status = ib.inbox_status(inbox)
    assert status["claimed"] == [] and status["failed"] == [] and len(status["processed"]) == 1, status
    (run_dir,) = [p for p in out.glob("served-*") if p.is_dir()]
    assert (inbox / "processed" / f"{_entry(run_dir)}.run").read_text().strip() == str(run_dir)
    assert "chunk_viewpoints = 32" in (run_dir / "config.toml").read_text()
    # the plan was finished once: one Completed plan_part run (the interrupted one is not Completed)
    states = _plan_runs(api)[f"plan-{run_dir.name}"]
    assert states.count("COMPLETED") == 1, states
    # what was written before the stop was not written again
    lineage = json.loads((run_dir / "lineage.json").read_text())
    created = {Path(a["path"]).name: a["created"] for a in lineage["artifacts"]}
    assert before and all(created[name] == when for name, when in before.items()), (before, created)
    record = json.loads(next((inbox / ".ledger").glob("*.json")).read_text())
    assert record["state"] == "processed" and record["names"] == ["served.stl"]


# ---------------------------------------------------------------- a lost Prefect server (found by bench.soak)


class _FakePlan:
    """Stands for `flows.plan.plan_part`: ``with_options(...)`` gives a plan that raises ``exc``."""

    def __init__(self, exc: BaseException) -> None:
        self.exc, self.calls = exc, 0

    def with_options(self, **_):
        def plan(**__):
            self.calls += 1
            raise self.exc

        return plan


def test_a_plan_that_loses_the_server_costs_no_attempt_and_ends_the_scan(tmp_path, monkeypatch):
    """Soak defect: every scan during a server outage cost each claimed part an attempt, so three
    outages settled good parts in failed/ ("planning failed 3 times; last: ConnectError")."""
    import httpx

    import flows.plan
    from flows.serve import inbox_flow, lost_server, plan_claim

    inbox, out = tmp_path / "inbox", tmp_path / "runs"
    inbox.mkdir()
    write_block(inbox / "a.stl")
    write_block(inbox / "b.stl", size=(16.0, 12.0, 6.0))
    lost = _FakePlan(httpx.ConnectError("All connection attempts failed"))
    monkeypatch.setattr(flows.plan, "plan_part", lost)
    for _ in range(4):  # more outages than max_attempts: nothing is settled, nothing counted
        result = inbox_flow.fn(str(inbox), str(out), min_age_s=0.0, max_attempts=3)
        assert [r["state"] for r in result["results"]] == ["server lost"] and result["claimed"] == 2, result
    assert lost.calls == 4
    status = ib.inbox_status(inbox)
    assert len(status["claimed"]) == 2 and status["failed"] == [] and status["processed"] == []
    assert not list((inbox / ib.CLAIMED).glob("*/attempts.json"))

    # a crash of the plan itself still counts
    claims = ib.claim_parts(str(inbox), [])
    try:
        monkeypatch.setattr(flows.plan, "plan_part", _FakePlan(RuntimeError("a bug")))
        assert plan_claim(str(inbox), claims[0], str(out), max_attempts=3)["state"] == "retry"
        assert json.loads((Path(claims[0]["dir"]) / "attempts.json").read_text())[0]["error"] == "RuntimeError: a bug"
    finally:
        ib.release_leases(claims)
    # what a lost server looks like: the runner's poll error inside a task group, a wrapped reset
    assert lost_server(ExceptionGroup("unhandled errors in a TaskGroup", [httpx.ConnectError("refused")]))
    wrapped = RuntimeError("state update failed")
    wrapped.__cause__ = ConnectionResetError()
    assert lost_server(wrapped) and not lost_server(RuntimeError("a bug")) and not lost_server(ValueError())


def _health_server():
    """A stand-in Prefect server on 127.0.0.1 answering ``/api/health`` (thread; ``.shutdown()`` ends it)."""
    import http.server
    import threading

    class Health(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 (the stdlib's name)
            self.send_response(200 if self.path == "/api/health" else 404)
            self.end_headers()
            self.wfile.write(b"true")

        def log_message(self, *_):
            pass

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Health)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd


def test_serving_waits_for_a_lost_server_then_goes_on(tmp_path, monkeypatch, capsys):
    """Soak defect: ``viewplan serve`` ended with exit 1 ("internal error: ExceptionGroup") the moment
    its Prefect server went away, and again on every start until the server was back."""
    import httpx

    import flows.serve as serve

    calls: list[float] = []

    def deployment(name, interval_s, parameters):
        calls.append(time.monotonic())
        if len(calls) <= 2:
            raise ExceptionGroup("unhandled errors in a TaskGroup", [httpx.ConnectError("All connection attempts failed")])

    monkeypatch.setattr(serve, "_serve_deployment", deployment)
    httpd = _health_server()
    try:
        monkeypatch.setenv("PREFECT_API_URL", f"http://127.0.0.1:{httpd.server_address[1]}/api")
        serve.serve_inbox(tmp_path / "inbox", tmp_path / "runs", reconnect_s=30)
    finally:
        httpd.shutdown()
    assert len(calls) == 3
    said = capsys.readouterr().out
    assert said.count("lost the Prefect server") == 2 and "answers again" in said

    # a server that never answers again: one bounded wait, then a clear error (a service manager restarts it)
    monkeypatch.setenv("PREFECT_API_URL", "http://127.0.0.1:9/api")
    calls.clear()
    t0 = time.monotonic()
    with pytest.raises(serve.ServerLostError, match="has not answered for 1 s"):
        serve.serve_inbox(tmp_path / "inbox", tmp_path / "runs", reconnect_s=1.0)
    assert len(calls) == 1 and time.monotonic() - t0 < 10

    # any other error is not waited out
    monkeypatch.setattr(serve, "_serve_deployment", lambda *a: (_ for _ in ()).throw(ValueError("bad deployment")))
    with pytest.raises(ValueError, match="bad deployment"):
        serve.serve_inbox(tmp_path / "inbox", tmp_path / "runs", reconnect_s=1.0)
