"""The inbox unattended: parts dropped over time, its processes killed at random.

    python -m bench.soak [--parts 36] [--kills 8] [--seed 0] [--minutes 10] [--out DIR]
    python -m bench.run --only soak

One soak is the real command line on this machine, on 127.0.0.1 only: a Prefect
server (``prefect server start``, as `flows.server` starts it, its scheduler looking
every 2 s) and ``viewplan serve --inbox DIR --interval N`` against it, each in a
process group of its own.  Into the inbox go, at seeded moments over a drop window,
the parts of `make_parts`:

    good        the demo part (`viewplan.demo`), trimesh boxes and icospheres as STL and PLY
    bad         an empty file, a truncated STL, an open mesh, NaN coordinates
    duplicate   the bytes of an earlier part under another name (some at once, some later)

with a ``part.toml`` (`SOAK_CONFIG`) beside them that keeps each plan to seconds.  At
seeded moments the serving process (with its flow-run process: its group) or the
server is SIGKILLed and started again after a seeded pause; a process that ends by
itself is started again too (and counted).  Every wait is bounded in time and every
loop in count.  At the end (`account`): every part dropped is planned exactly once
(one run folder, its file in ``processed/`` with a ``.run`` naming it, one ledger
outcome) or failed with its reason (``failed/`` with an ``.error.txt``), as expected
of its kind; none is left waiting or claimed, none lost, none planned twice.

    make_parts(count, seed) -> [SoakPart]       what is dropped, seeded
    schedule(parts, ...) -> [Event]             when each drop and each kill happens
    Managed(name, argv, env, log)               a child process group: start, kill, stop
    run_soak(parts, folder, ...) -> SoakResult  the soak itself
    account(inbox, out, parts, ...) -> Account  the end state against what was dropped
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

__all__ = [
    "SOAK_CONFIG",
    "SoakPart",
    "Event",
    "Managed",
    "Account",
    "SoakResult",
    "make_parts",
    "schedule",
    "account",
    "run_soak",
    "format_result",
    "result_dict",
    "run_section",
    "main",
]

#: the inbox's ``part.toml``: parts as they come (no refinement), no floor on the candidates of
#: these small parts, greedy selection, small chunks (several tasks per stage, so a kill lands
#: inside a plan), a coarse grid, small masks
SOAK_CONFIG = """\
[mesh]
max_edge_mm = "off"
[sampling]
min_candidates = 0
[selection]
method = "greedy"
[visibility]
chunk_viewpoints = 64
[grid]
points_per_axis = 40
[distances]
chunk_sources = 16
[tour]
ants = 8
iterations = 20
[masks]
width_px = 64
height_px = 64
chunk_stops = 16
"""

#: settings of the soak's server: the scheduler creates a deployment's runs within seconds
SERVER_SETTINGS = {"PREFECT_SERVER_SERVICES_SCHEDULER_LOOP_SECONDS": "2"}

#: words one of which a bad part's failure report must hold, by its kind of damage
BAD_REASONS = {
    "empty": ("empty", "corrupt", "no faces", "could not be read"),
    "truncated": ("corrupt", "truncated", "could not be read", "not closed"),
    "open": ("not closed",),
    "nan": ("finite", "nan", "corrupt", "could not be read"),
}


# ---------------------------------------------------------------- what is dropped


@dataclass(frozen=True)
class SoakPart:
    """One file dropped into the inbox.

    ``kind`` is good, bad or duplicate; ``expect`` is where it must end (processed or
    failed); ``damage`` names a bad part's defect (a key of `BAD_REASONS`); ``of`` is the
    name whose bytes a duplicate repeats.
    """

    name: str
    data: bytes
    kind: str
    expect: str
    damage: str = ""
    of: str = ""

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.data).hexdigest()


def _export(mesh, file_type: str) -> bytes:
    out = io.BytesIO()
    mesh.export(out, file_type=file_type)
    return out.getvalue()


def _good(i: int, rng: random.Random) -> tuple[str, bytes]:
    """The i-th good part: the demo part first, then boxes and icospheres of seeded sizes, STL and PLY."""
    import trimesh

    if i == 0:
        from viewplan.demo import make_demo_part

        return "demo_bracket.stl", _export(make_demo_part(), "stl")
    fmt = "stl" if i % 2 else "ply"
    if i % 4 in (1, 2):
        size = [round(rng.uniform(12.0, 40.0), 2) for _ in range(3)]
        return f"box_{i:02d}.{fmt}", _export(trimesh.creation.box(size), fmt)
    radius = round(rng.uniform(6.0, 20.0), 2)
    return f"ball_{i:02d}.{fmt}", _export(trimesh.creation.icosphere(subdivisions=2, radius=radius), fmt)


def _bad(i: int, rng: random.Random) -> tuple[str, bytes, str]:
    """The i-th bad part: an empty file first, then a truncated STL, an open mesh, NaN coordinates, in turn."""
    import numpy as np
    import trimesh

    damage = "empty" if i == 0 else ("truncated", "open", "nan")[(i - 1) % 3]
    if damage == "empty":
        return f"empty_{i:02d}.stl", b"", damage
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=round(rng.uniform(8.0, 15.0), 2))
    if damage == "truncated":
        whole = _export(sphere, "stl")
        return f"cut_{i:02d}.stl", whole[: rng.randrange(84, len(whole) - 1)], damage
    if damage == "open":
        sphere.update_faces(np.arange(len(sphere.faces)) != rng.randrange(len(sphere.faces)))
        return f"open_{i:02d}.stl", _export(sphere, "stl"), damage
    text = _export(sphere, "stl_ascii").decode().splitlines()
    at = rng.choice([k for k, line in enumerate(text) if line.strip().startswith("vertex")])
    text[at] = "      vertex nan nan nan"
    return f"nan_{i:02d}.stl", ("\n".join(text) + "\n").encode(), damage


def make_parts(count: int, seed: int = 0) -> list[SoakPart]:
    """``count`` files to drop: about 60 % good, 25 % bad, 15 % duplicates (at least one of each).

    Same count and seed -> the same names and bytes.
    """
    if count < 3:
        raise ValueError(f"count must be at least 3 (a good, a bad and a duplicate part), not {count}")
    rng = random.Random(seed)
    n_dup = max(1, round(count * 0.15))
    n_bad = max(1, round(count * 0.25))
    parts = [SoakPart(name, data, "good", "processed") for name, data in (_good(i, rng) for i in range(count - n_dup - n_bad))]
    for i in range(n_bad):
        name, data, damage = _bad(i, rng)
        parts.append(SoakPart(name, data, "bad", "failed", damage=damage))
    originals = list(parts)
    for i in range(n_dup):
        src = originals[rng.randrange(len(originals))] if i else originals[0]
        stem, suffix = src.name.rsplit(".", 1)
        parts.append(SoakPart(f"copy{i:02d}_of_{stem}.{suffix}", src.data, "duplicate", src.expect, src.damage, src.name))
    return parts


# ---------------------------------------------------------------- when things happen


@dataclass(frozen=True, order=True)
class Event:
    """At ``at_s`` after the start: drop ``part`` (a name) or kill ``target`` (serve or server)."""

    at_s: float
    what: str
    arg: str


def schedule(parts: list[SoakPart], *, drop_window_s: float, kills: int, seed: int = 0,
             kill_window_s: tuple[float, float] | None = None) -> list[Event]:
    """The soak's events, sorted: one drop per part, ``kills`` kills, all seeded.

    Drops are spread uniformly over ``drop_window_s``; a duplicate follows its original,
    half of them within a second (while the original is still waiting or being planned),
    the others later.  Kills are spread uniformly over ``kill_window_s`` (default: the
    drop window); they alternate serve/server from a seeded start, so both are killed.
    """
    rng = random.Random(seed + 1)
    when: dict[str, float] = {}
    for p in parts:
        if p.kind != "duplicate":
            when[p.name] = round(rng.uniform(0.0, drop_window_s), 2)
    for k, p in enumerate(p for p in parts if p.kind == "duplicate"):
        gap = rng.uniform(0.0, 1.0) if k % 2 == 0 else rng.uniform(5.0, max(6.0, drop_window_s / 2))
        when[p.name] = round(min(when[p.of] + gap, drop_window_s + 1.0), 2)
    events = [Event(t, "drop", name) for name, t in when.items()]
    lo, hi = kill_window_s or (0.0, drop_window_s)
    first = rng.randrange(2)
    for k in range(kills):
        events.append(Event(round(rng.uniform(lo, hi), 2), "kill", ("serve", "server")[(first + k) % 2]))
    return sorted(events)


# ---------------------------------------------------------------- the processes


class Managed:
    """A child process in a process group of its own: started, SIGKILLed whole, started again.

    Counts its starts, the kills sent to it and the times it ended by itself.
    """

    def __init__(self, name: str, argv: list[str], env: dict[str, str], log: Path, cwd: Path = ROOT) -> None:
        self.name, self.argv, self.env, self.log, self.cwd = name, argv, env, log, cwd
        self.proc: subprocess.Popen | None = None
        self.starts = self.kills = self.exits = 0

    def start(self) -> None:
        with open(self.log, "ab") as fh:
            fh.write(f"\n===== soak: start {self.name} #{self.starts + 1} at {time.strftime('%H:%M:%S')}\n".encode())
            fh.flush()
            self.proc = subprocess.Popen(self.argv, cwd=self.cwd, env=self.env, stdout=fh, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, start_new_session=True)
        self.starts += 1

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def ended_by_itself(self) -> bool:
        """True once for each time the process ended without being killed or stopped."""
        if self.proc is not None and self.proc.poll() is not None:
            self.exits += 1
            self._group_kill()  # whatever it left in its group
            self.proc = None
            return True
        return False

    def _group_kill(self) -> None:
        if self.proc is None:
            return
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            pass

    def kill(self) -> None:
        """SIGKILL the process group: a power cut, nobody cleans up."""
        if self.proc is not None:
            self._group_kill()
            self.kills += 1
            self.proc = None

    def stop(self, timeout_s: float = 30.0) -> None:
        """SIGINT, then (after ``timeout_s``) SIGKILL of the whole group."""
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                pass
        self._group_kill()
        self.proc = None


def client_env(api_url: str, extra: dict | None = None) -> dict[str, str]:
    """A client's environment: no PREFECT_* of ours leaks in; the soak's server; quiet and offline."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(PREFECT_API_URL=api_url, PREFECT_LOGGING_LEVEL="INFO", PREFECT_SERVER_ANALYTICS_ENABLED="false",
               DO_NOT_TRACK="1", PYTHONPATH=str(ROOT), **(extra or {}))
    return env


def server_process(db: Path, port: int, log: Path) -> Managed:
    """``prefect server start`` on 127.0.0.1:``port``, database in ``db`` (the same on every restart)."""
    from flows.server import server_command, server_environment

    return Managed("server", server_command(port), {**server_environment(db, port=port), **SERVER_SETTINGS}, log, cwd=db)


def serve_process(inbox: Path, out: Path, api_url: str, interval_s: float, log: Path) -> Managed:
    """``viewplan serve --inbox INBOX --out OUT --interval N --min-age 1`` against the soak's server."""
    argv = [sys.executable, "-m", "flows.cli", "serve", "--inbox", str(inbox), "--out", str(out),
            "--interval", str(interval_s), "--min-age", "1"]
    return Managed("serve", argv, client_env(api_url, {"PREFECT_RUNNER_POLL_FREQUENCY": "2"}), log)


def wait_healthy(api_url: str, server: Managed, timeout_s: float) -> float:
    """Seconds until ``/api/health`` answers (RuntimeError after ``timeout_s`` or if it ended)."""
    from flows.server import server_healthy

    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if not server.alive():
            break
        if server_healthy(api_url):
            return time.monotonic() - t0
        time.sleep(0.2)
    raise RuntimeError(f"the soak's server at {api_url} did not answer in {timeout_s:.0f} s (log: {server.log})")


def plan_runs(api_url: str, *, pages: int = 20) -> dict[str, list[str]]:
    """plan_part flow-run name -> the state types of the runs of that name (REST, bounded pages of 200)."""
    out: dict[str, list[str]] = {}
    for page in range(pages):
        body = json.dumps({"flows": {"name": {"any_": ["plan_part"]}}, "limit": 200, "offset": 200 * page}).encode()
        req = urllib.request.Request(f"{api_url}/flow_runs/filter", data=body, headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=30) as r:  # noqa: S310 (loopback)
            runs = json.loads(r.read())
        for run in runs:
            out.setdefault(run["name"], []).append((run.get("state") or {}).get("type", "?"))
        if len(runs) < 200:
            break
    return out


# ---------------------------------------------------------------- the end state


@dataclass
class Account:
    """Where every dropped part ended, and what is wrong with that (``problems``: empty when all is well)."""

    dropped: int = 0
    duplicates: int = 0
    processed: int = 0
    failed: int = 0
    planned: int = 0
    run_folders: int = 0
    waiting: list[str] = field(default_factory=list)
    claimed: list[str] = field(default_factory=list)
    reasons: dict[str, int] = field(default_factory=dict)
    replanned: int = 0
    problems: list[str] = field(default_factory=list)


def where(inbox: Path, part: SoakPart) -> str | None:
    """processed, failed, both, or None (not settled): the part's file and its link or report."""
    from flows.inbox import entry_name, safe_suffix

    entry, suffix = entry_name(part.name, part.sha256), safe_suffix(part.name)
    found = [state for state, note in (("processed", ".run"), ("failed", ".error.txt"))
             if (inbox / state / f"{entry}{note}").is_file() and (inbox / state / f"{entry}{suffix}").is_file()]
    return found[0] if len(found) == 1 else ("both" if found else None)


def settled(inbox: Path, parts: list[SoakPart]) -> bool:
    """Every part has an outcome, nothing waits, nothing is claimed."""
    from flows.inbox import inbox_status

    status = inbox_status(inbox)
    return not status["waiting"] and not status["claimed"] and all(where(inbox, p) in ("processed", "failed") for p in parts)


def _error_line(inbox: Path, part: SoakPart) -> str:
    from flows.inbox import entry_name

    report = (inbox / "failed" / f"{entry_name(part.name, part.sha256)}.error.txt").read_text(errors="replace")
    return next((line[len("error: "):] for line in report.splitlines() if line.startswith("error: ")), "")


def _check_part(inbox: Path, part: SoakPart, acc: Account, run_dirs: dict[str, set[str]]) -> None:
    """One part's end against its kind: processed with a finished run folder, or failed with its reason."""
    from flows.inbox import entry_name

    state = where(inbox, part)
    if state is None or state == "both":
        acc.problems.append(f"{part.name}: {'lost (no outcome)' if state is None else 'both processed and failed'}")
        return
    setattr(acc, state, getattr(acc, state) + 1)
    if state != part.expect:
        why = _error_line(inbox, part) if state == "failed" else ""
        acc.problems.append(f"{part.name} ({part.kind}{', ' + part.damage if part.damage else ''}): {state}, "
                            f"expected {part.expect} {why}".rstrip())
    if state == "failed":
        line = _error_line(inbox, part)
        key = line.replace(part.name, "<part>").split(":")[0][:60] or "(no reason)"
        acc.reasons[key] = acc.reasons.get(key, 0) + 1
        if not line:
            acc.problems.append(f"{part.name}: failed without a reason")
        elif part.damage and not any(w in line.lower() for w in BAD_REASONS[part.damage]):
            acc.problems.append(f"{part.name}: failed for another reason than {part.damage}: {line}")
        return
    run_dir = (inbox / "processed" / f"{entry_name(part.name, part.sha256)}.run").read_text().strip()
    run_dirs.setdefault(part.sha256, set()).add(run_dir)
    if not (Path(run_dir) / "summary.json").is_file():
        acc.problems.append(f"{part.name}: its run folder {run_dir} has no summary.json")


def account(inbox: Path, out: Path, parts: list[SoakPart], runs: dict[str, list[str]] | None = None) -> Account:
    """The inbox and the run folders at the end, against the parts dropped (see the module's docstring).

    ``runs`` (`plan_runs`, if the server could be asked) counts plans that completed
    more than once: a plan finished, then its planner killed before it settled the
    part, and the next scan finishing it again from the cache (not a second plan: one
    run folder, one outcome; reported as ``replanned``).
    """
    from flows.inbox import LEDGER, inbox_status, read_ledger

    inbox, out = Path(inbox), Path(out)
    acc = Account(dropped=len(parts), duplicates=sum(p.kind == "duplicate" for p in parts))
    status = inbox_status(inbox)
    acc.waiting, acc.claimed = status["waiting"], status["claimed"]
    acc.problems += [f"left waiting: {n}" for n in acc.waiting] + [f"left claimed: {s[:12]}" for s in acc.claimed]
    run_dirs: dict[str, set[str]] = {}
    for part in parts:
        _check_part(inbox, part, acc, run_dirs)
    for sha, dirs in run_dirs.items():
        if len(dirs) != 1:
            acc.problems.append(f"{sha[:12]}: planned into {len(dirs)} run folders: {sorted(dirs)}")
    folders = sorted(str(d) for d in out.iterdir() if d.is_dir() and not d.name.startswith(".")) if out.is_dir() else []
    acc.run_folders, acc.planned = len(folders), len(run_dirs)
    linked = {d for dirs in run_dirs.values() for d in dirs}
    acc.problems += [f"run folder no processed part links to: {d}" for d in folders if d not in linked]
    for sha in {p.sha256 for p in parts}:
        record = read_ledger(inbox, sha)
        names = sorted(p.name for p in parts if p.sha256 == sha)
        if record is None:
            acc.problems.append(f"{sha[:12]} ({names[0]}): no ledger outcome in {inbox / LEDGER}")
        elif sorted(set(record.get("names", []))) != names:
            acc.problems.append(f"{sha[:12]}: the ledger names {record.get('names')}, dropped as {names}")
    for name, states in (runs or {}).items():
        if name.startswith("plan-") and any(Path(d).name == name[5:] for d in linked):
            acc.replanned += max(0, states.count("COMPLETED") - 1)
    return acc


# ---------------------------------------------------------------- the soak


@dataclass
class SoakResult:
    """A soak's counts: what was dropped and where it ended (`Account`), what was killed, how long it took."""

    account: Account
    drops: int
    kills: dict[str, int]
    busy_kills: dict[str, int]
    restarts: dict[str, int]
    exits: dict[str, int]
    wall_s: float
    settle_s: float | None
    folder: Path
    events: list[Event] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.settle_s is not None and not self.account.problems and self.drops == self.account.dropped


class _Soak:
    """The soak's two processes and the pending restarts of those killed or ended."""

    def __init__(self, server: Managed, serve: Managed, rng: random.Random, pause_s: tuple[float, float],
                 inbox: Path) -> None:
        self.procs = {"server": server, "serve": serve}
        self.rng, self.pause_s, self.inbox = rng, pause_s, inbox
        self.restart_at: dict[str, float] = {}
        self.busy_kills: dict[str, int] = {"server": 0, "serve": 0}
        self.log: list[str] = []

    def kill(self, target: str, now: float) -> None:
        proc = self.procs[target]
        if proc.proc is None:
            return  # already down: this kill has nothing to kill (not counted)
        from flows.inbox import inbox_status

        claimed = len(inbox_status(self.inbox)["claimed"])  # parts being planned (or waiting for a re-claim)
        proc.kill()
        self.busy_kills[target] += claimed > 0
        self.restart_at[target] = now + self.rng.uniform(*self.pause_s)
        self.log.append(f"{now:7.1f} s  killed {target} ({claimed} parts claimed)")

    def tick(self, now: float) -> None:
        """Start again what is due; note (and restart soon) a process that ended by itself."""
        for name, proc in self.procs.items():
            if name not in self.restart_at and proc.ended_by_itself():
                self.restart_at[name] = now + 3.0
                self.log.append(f"{now:7.1f} s  {name} ended by itself (exit {proc.exits})")
        for name, at in list(self.restart_at.items()):
            if now >= at:
                del self.restart_at[name]
                self.procs[name].start()
                self.log.append(f"{now:7.1f} s  started {name} again")


def _drop(inbox: Path, part: SoakPart) -> None:
    """Write the part under a hidden name (ignored by scans), then rename it in: a copy that arrives whole."""
    tmp = inbox / f".{part.name}.arriving"
    tmp.write_bytes(part.data)
    os.replace(tmp, inbox / part.name)


def run_soak(parts: list[SoakPart], folder: str | Path, *, seed: int = 0, kills: int = 8, interval_s: float = 5.0,
             drop_window_s: float = 180.0, max_wall_s: float = 600.0, pause_s: tuple[float, float] = (1.0, 8.0),
             kill_window_s: tuple[float, float] | None = None, server_timeout_s: float = 240.0) -> SoakResult:
    """Drop ``parts`` over ``drop_window_s`` while ``kills`` seeded SIGKILLs hit the serving process and the server.

    Then wait, both processes running, until the inbox is settled or ``max_wall_s`` (from
    the serving process's first start) has passed, and account for every part.  Kills
    fall in ``kill_window_s`` (default: from 5 s to half the drop window after it, as
    plans go on after the last drop); a killed process starts again after a pause drawn
    from ``pause_s``.
    """
    from flows.server import api_url as api_url_of, free_port

    folder = Path(folder).resolve()
    inbox, out, db = folder / "inbox", folder / "runs", folder / "server"
    for d in (inbox, out, db):
        d.mkdir(parents=True, exist_ok=True)
    (inbox / "part.toml").write_text(SOAK_CONFIG)
    port = free_port()
    api_url = api_url_of(port)
    events = schedule(parts, drop_window_s=drop_window_s, kills=kills, seed=seed,
                      kill_window_s=kill_window_s or (5.0, drop_window_s * 1.5))
    server = server_process(db, port, folder / "server.log")
    serve = serve_process(inbox, out, api_url, interval_s, folder / "serve.log")
    soak = _Soak(server, serve, random.Random(seed + 2), pause_s, inbox)
    by_name = {p.name: p for p in parts}
    drops, settle_s = 0, None
    t_start = time.monotonic()
    server.start()
    try:
        wait_healthy(api_url, server, server_timeout_s)
        serve.start()
        t0 = time.monotonic()
        pending = list(events)
        while time.monotonic() - t0 < max_wall_s:
            now = time.monotonic() - t0
            while pending and pending[0].at_s <= now:
                ev = pending.pop(0)
                if ev.what == "drop":
                    _drop(inbox, by_name[ev.arg])
                    drops += 1
                else:
                    soak.kill(ev.arg, now)
            soak.tick(now)
            if not pending and not soak.restart_at and settled(inbox, parts):
                settle_s = now
                break
            time.sleep(0.25)
        wall_s = time.monotonic() - t_start
        runs = _final_runs(api_url, server, soak)
    finally:
        serve.stop()
        server.stop()
    acc = account(inbox, out, parts, runs)
    (folder / "soak-log.txt").write_text("\n".join(soak.log) + "\n")
    return SoakResult(acc, drops, {k: p.kills for k, p in soak.procs.items()}, soak.busy_kills,
                      {k: p.starts - 1 for k, p in soak.procs.items()}, {k: p.exits for k, p in soak.procs.items()},
                      wall_s, settle_s, folder, events)


def _final_runs(api_url: str, server: Managed, soak: _Soak) -> dict[str, list[str]] | None:
    """The plan runs the server recorded (it is started again if it is down); None if it cannot be asked."""
    try:
        if not server.alive():
            soak.restart_at.pop("server", None)
            server.start()
        wait_healthy(api_url, server, 120.0)
        return plan_runs(api_url)
    except (RuntimeError, OSError, ValueError):
        return None


def format_result(result: SoakResult) -> str:
    """The soak's counts as a table, then its problems (none when all is well)."""
    a = result.account
    rows = [
        ("parts dropped", f"{result.drops} ({a.dropped - a.duplicates} distinct files + {a.duplicates} duplicates)"),
        ("planned (run folders)", f"{a.planned} ({a.run_folders} run folders; {a.processed} files in processed/)"),
        ("failed (with a reason)", f"{a.failed} files in failed/"),
        ("duplicates", str(a.duplicates)),
        ("kills", ", ".join(f"{k} {v} ({result.busy_kills[k]} with parts claimed)" for k, v in result.kills.items())),
        ("restarts", ", ".join(f"{k} {v}" for k, v in result.restarts.items())),
        ("ended by themselves", ", ".join(f"{k} {v}" for k, v in result.exits.items())),
        ("plans finished again (cache)", str(a.replanned)),
        ("left waiting / claimed", f"{len(a.waiting)} / {len(a.claimed)}"),
        ("settled after", f"{result.settle_s:.0f} s of serving" if result.settle_s is not None else "NOT settled"),
        ("wall time", f"{result.wall_s:.0f} s (server start to the end)"),
    ]
    lines = [f"{k:30s} {v}" for k, v in rows]
    lines += [f"failure reason {k!r}: {v}" for k, v in sorted(a.reasons.items())]
    problems = a.problems + ([] if result.settle_s is not None else ["the inbox did not settle within the bound"])
    lines += [f"PROBLEM: {p}" for p in problems] or ["no part lost, none planned twice, every failure with its reason"]
    return "\n".join(lines)


def result_dict(result: SoakResult) -> dict:
    """The soak's counts as plain JSON-able values."""
    return {"ok": result.ok, "drops": result.drops, "kills": result.kills, "busy_kills": result.busy_kills,
            "restarts": result.restarts,
            "exits": result.exits, "wall_s": round(result.wall_s, 1), "settle_s": result.settle_s,
            "folder": str(result.folder), "account": vars(result.account)}


def run_section(out: str | Path | None = None, *, parts: int = 36, kills: int = 8, seed: int = 0,
                minutes: float = 10.0, interval_s: float = 5.0) -> SoakResult:
    """The benchmark's soak: ``parts`` files dropped over a third of ``minutes``, ``kills`` kills; printed."""
    folder = Path(out) if out else Path(tempfile.mkdtemp(prefix="viewplan-soak-"))
    max_wall_s = 60.0 * minutes
    print(f"== The inbox unattended: {parts} parts, {kills} kills, seed {seed}, "
          f"at most {minutes:.0f} min, in {folder} ==", flush=True)
    result = run_soak(make_parts(parts, seed), folder, seed=seed, kills=kills, interval_s=interval_s,
                      drop_window_s=max_wall_s / 3, max_wall_s=max_wall_s)
    print(format_result(result), flush=True)
    print(flush=True)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.soak", description=__doc__.split("\n\n")[0])
    ap.add_argument("--parts", type=int, default=36, help="files dropped (default 36)")
    ap.add_argument("--kills", type=int, default=8, help="SIGKILLs, alternately of the serving process and the server")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--minutes", type=float, default=10.0, help="bound of the whole soak (default 10)")
    ap.add_argument("--interval", type=float, default=5.0, help="the serving process's --interval, s")
    ap.add_argument("--out", default=None, help="folder of the soak (default: a temporary folder)")
    ap.add_argument("--json", help="also write the counts to this JSON file")
    args = ap.parse_args(argv)
    result = run_section(args.out, parts=args.parts, kills=args.kills, seed=args.seed, minutes=args.minutes,
                         interval_s=args.interval)
    if args.json:
        Path(args.json).write_text(json.dumps(result_dict(result), indent=2))
    return 0 if result.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
