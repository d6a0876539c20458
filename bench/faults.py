"""Faults at any point: SIGKILL at seeded points, a full disk, a server that dies, two plans at once.

    python -m bench.faults [--kills 8] [--seed 0] [--out DIR]     (also: python -m bench.run --only faults)

Every run is the real command line, ``python -m flows.cli plan`` in a child process, on
the demo part (`viewplan.demo`) with a small configuration (`CAMPAIGN_CONFIG`: the
unrefined part, small chunks, so every mapped stage has several chunks) against one
Prefect server, unless a case says otherwise.

    demo_case(folder) -> Case                   the part and configuration of the campaign
    EventWatcher(out)                           what a run writes, in the order it appears
    reference_run(case, out, api_url)           an uninterrupted run: its `Fingerprint` and its events
    choose_kill_points(events, count, seed)     seeded, spread over every stage
    kill_and_resume(case, out, api_url, point)  SIGKILL at the point, check what is on disk, resume
    full_disk(case, folder, api_url, ...)       a plan that runs out of space, then space freed
    server_dies(case, folder, ...)              the plan's Prefect server SIGKILLed mid-run
    concurrent_pair(case, out, api_url)         two plans of one part into one folder at once

A kill point is an event of the reference run: the k-th new file or folder of the run
folder, its ``artifacts/``, ``masks/``, ``plots/`` or Prefect's results folder
(``.tmp-*`` folders and files count: a kill there lands inside a write).  The kill is
sent when the watcher sees that event, or any later one of the reference's order, in
the run being killed (a point is a place in the pipeline, not a time).  After the kill
every complete artifact on disk must verify (`scan_artifacts`), and the resumed run
must end with outputs hash-identical to the reference (`Fingerprint`: the lineage's
content hashes and keys, ``toolpath.json``/``.csv``, every mask file).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

__all__ = [
    "CAMPAIGN_CONFIG",
    "Case",
    "Fingerprint",
    "EventWatcher",
    "KillPoint",
    "KillResult",
    "RunResult",
    "Reference",
    "demo_case",
    "client_env",
    "plan_args",
    "start_plan",
    "run_plan",
    "run_dir_of",
    "fingerprint",
    "scan_artifacts",
    "audit",
    "task_states",
    "reference_run",
    "choose_kill_points",
    "spread_kill_points",
    "kill_at",
    "kill_and_resume",
    "small_filesystem",
    "full_disk",
    "server_dies",
    "concurrent_pair",
    "format_kill_table",
    "run_section",
    "main",
]

#: the campaign's configuration: the demo part unrefined (336 faces), every mapped stage in
#: several chunks, a coarse grid; small enough that a plan is start-up plus a few seconds
CAMPAIGN_CONFIG = """\
[mesh]
max_edge_mm = "off"
[visibility]
chunk_viewpoints = 64
[distances]
chunk_sources = 4
[masks]
chunk_stops = 4
[grid]
points_per_axis = 48
"""

#: the run's files and the stage that writes them (artifacts are named by their stage)
FILE_STAGES = {
    "toolpath.json": "export_files", "toolpath.csv": "export_files", "masks": "export_files",
    "recording.rrd": "record", "plots": "plots", "config.toml": "write_run_files",
    "part.json": "write_run_files", "lineage.json": "write_run_files", "summary.json": "write_run_files",
}


@dataclass(frozen=True)
class Case:
    """A part and its configuration file."""

    part: Path
    config: Path


def demo_case(folder: str | Path, config_text: str = CAMPAIGN_CONFIG) -> Case:
    """Write the demo part and the campaign's configuration into ``folder``."""
    from viewplan.demo import write_demo_part

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    part = folder / "demo_part.stl"
    write_demo_part(part)
    config = folder / "faults.toml"
    config.write_text(config_text)
    return Case(part, config)


# ---------------------------------------------------------------- running the command line


def client_env(api_url: str | None, *, extra: dict | None = None) -> dict[str, str]:
    """A plan's environment: no PREFECT_* of ours leaks in; the given server; its state under ``--out``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(PREFECT_LOGGING_LEVEL="INFO", PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1",
               PYTHONPATH=str(ROOT), **(extra or {}))
    if api_url:
        env["PREFECT_API_URL"] = api_url
    return env


def plan_args(case: Case, out: Path) -> list[str]:
    # not --quiet: the campaign reads the stages' states from Prefect's task-run lines, which --quiet removes
    return ["plan", str(case.part), "--config", str(case.config), "--out", str(out)]


def start_plan(case: Case, out: Path, api_url: str | None, *, extra_env: dict | None = None) -> subprocess.Popen:
    """``viewplan plan`` in a child process (not waited for), output combined."""
    return subprocess.Popen([sys.executable, "-m", "flows.cli", *plan_args(case, out)], cwd=ROOT,
                            env=client_env(api_url, extra=extra_env), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


@dataclass
class RunResult:
    """One finished (or killed) child: exit code, combined output, wall time (s)."""

    code: int
    log: str
    wall_s: float


def _finish(proc: subprocess.Popen, t0: float, timeout_s: float) -> RunResult:
    try:
        log, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        log, _ = proc.communicate()
        log += f"\n[bench.faults: killed after {timeout_s:.0f} s without an end]"
    if proc.returncode not in (0, -signal.SIGKILL):
        log += _error_logs(log)
    return RunResult(int(proc.returncode), log, time.perf_counter() - t0)


def _error_logs(log: str, tail_chars: int = 4000) -> str:
    """The end of every error log file the output names (a failed plan's traceback is there, and the
    run's temporary folder may be gone when a test reports it)."""
    out = []
    for name in dict.fromkeys(re.findall(r"(/\S+/\.viewplan/logs/error-[\w.-]+\.log)", log)):
        try:
            out.append(f"\n[bench.faults: {name}]\n" + Path(name).read_text(errors="replace")[-tail_chars:])
        except OSError:
            continue
    return "".join(out)


def run_plan(case: Case, out: Path, api_url: str | None, *, timeout_s: float = 600.0,
             extra_env: dict | None = None) -> RunResult:
    """Run ``viewplan plan`` to its end."""
    t0 = time.perf_counter()
    return _finish(start_plan(case, out, api_url, extra_env=extra_env), t0, timeout_s)


def run_dir_of(case: Case, out: Path) -> Path:
    """The run folder of the case's part and configuration under ``out`` (named as
    `tasks.report.prepare_run` names it: ``<stem>-<sha12>-<config8>``)."""
    from tasks.report import config_digest
    from viewplan.config import load_config

    digest = hashlib.sha256(case.part.read_bytes()).hexdigest()[:12]
    return Path(out).resolve() / f"{case.part.stem}-{digest}-{config_digest(load_config(case.config))}"


def task_states(log: str) -> dict[str, list[str]]:
    """Stage -> the final states of its task runs, from a run's log."""
    out: dict[str, list[str]] = {}
    for name, state in re.findall(r"Task run '([a-z_]+)-[0-9a-z]+' - Finished in state (\w+)\(", log):
        out.setdefault(name, []).append(state)
    return out


# ---------------------------------------------------------------- what a run leaves behind


@dataclass(frozen=True)
class Fingerprint:
    """What must be identical between an interrupted-and-resumed run and an uninterrupted one."""

    lineage: tuple[tuple[str, str, str], ...]  # (artifact, key, content hash), sorted
    files: tuple[tuple[str, str], ...]  # (path in the run folder, sha256): toolpath.json/.csv, masks/*

    def differences(self, other: "Fingerprint") -> list[str]:
        """What differs from ``other``, in words (empty: identical)."""
        out = [f"lineage: only here {x}" for x in sorted(set(self.lineage) - set(other.lineage))]
        out += [f"lineage: only there {x}" for x in sorted(set(other.lineage) - set(self.lineage))]
        mine, theirs = dict(self.files), dict(other.files)
        out += [f"file {p}: {mine.get(p, 'absent')[:12]} vs {theirs.get(p, 'absent')[:12]}"
                for p in sorted(set(mine) | set(theirs)) if mine.get(p) != theirs.get(p)]
        return out


def fingerprint(run_dir: str | Path) -> Fingerprint:
    """The `Fingerprint` of a finished run folder.

    Raises
    ------
    FileNotFoundError
        No ``lineage.json`` (the run did not finish).
    """
    root = Path(run_dir)
    lineage = json.loads((root / "lineage.json").read_text())
    rows = tuple(sorted((a["artifact"], a["key"], a["content_hash"]) for a in lineage["artifacts"]))
    paths = [root / "toolpath.json", root / "toolpath.csv", *sorted((root / "masks").glob("*"))]
    files = tuple((p.relative_to(root).as_posix(), hashlib.sha256(p.read_bytes()).hexdigest())
                  for p in paths if p.is_file())
    return Fingerprint(rows, files)


def scan_artifacts(run_dir: str | Path) -> dict[str, list[str]]:
    """Every artifact folder of a run folder, re-verified as the cache verifies it.

    Returns
    -------
    dict
        ``valid``: complete artifacts whose bytes and attributes match their own
        lineage (what the cache would offer); ``rejected``: artifacts under their
        final name that do not verify (each would be recomputed; one there after a
        kill means a write was not atomic); ``leftovers``: ``.tmp-*`` entries.
    """
    from tasks import store

    folder = Path(run_dir) / "artifacts"
    out: dict[str, list[str]] = {"valid": [], "rejected": [], "leftovers": []}
    for p in sorted(folder.iterdir()) if folder.is_dir() else []:
        if p.name.startswith(".tmp-"):
            out["leftovers"].append(p.name)
            continue
        if not p.name.endswith(".zarr"):
            continue
        try:
            digest = store.read_attrs({"path": str(p)}).get("lineage", {}).get("content_hash")
        except Exception:  # noqa: BLE001 (unreadable attributes: rejected)
            digest = None
        ref = {"stage": p.name.split("-")[0], "key": "", "path": str(p), "hash": digest}
        ok = digest is not None and store.verify_artifact(ref, deep=True)
        out["valid" if ok else "rejected"].append(p.name)
    return out


def audit(run_dir: Path) -> RunResult:
    """``viewplan audit RUN_DIR`` through the command line."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "flows.cli", "audit", str(run_dir)], cwd=ROOT,
                          env=client_env(None), capture_output=True, text=True, timeout=300)
    return RunResult(proc.returncode, proc.stdout + proc.stderr, time.perf_counter() - t0)


# ---------------------------------------------------------------- watching a run


_TMP_PATTERNS = (
    re.compile(r"^\.tmp-(?P<name>.+)-[0-9a-f]{8}$"),  # store.write_artifact, tasks.segments
    re.compile(r"^\.(?P<name>.+)\.[0-9a-f]{8}\.tmp$"),  # tasks.report.atomic_write_text
    re.compile(r"^\.(?P<name>.+)\.tmp$"),  # any other write beside
)


def event_name(folder: str, name: str) -> str | None:
    """The stable name of a new entry (None: not an event of the pipeline).

    ``.tmp-*`` names lose their random suffix (``~writing`` is appended); Prefect's
    result records lose their run folder's hash, so events of two folders compare.
    """
    if folder == "results":
        return "results/" + re.sub(r"(-redo-[0-9a-f]+)?-[0-9a-f]{8}$", "", name)
    if name.endswith(".stat") or re.match(r".*\.zarr\.[0-9a-f]{8}\.tmp$", name):
        return None  # the cache's stat records: not a stage's output
    for pattern in _TMP_PATTERNS:
        m = pattern.match(name)
        if m:
            return f"{folder}/{m.group('name')}~writing".lstrip("/")
    if name.startswith(".") or (folder == "" and name in ("artifacts", "masks", "plots")):
        return None  # hidden files; the watched folders themselves (their entries are the events)
    return f"{folder}/{name}".lstrip("/")


def event_stage(event: str) -> str:
    """The stage an event belongs to."""
    folder, _, name = event.rpartition("/")
    name = name.removesuffix("~writing")
    if folder in ("artifacts", "results"):
        return name.rsplit("-", 1)[0]
    top = folder.split("/")[0] if folder else name
    return FILE_STAGES.get(top, FILE_STAGES.get(name, "run"))


class EventWatcher:
    """Polls a plan's output folder and records every new entry, in order.

    Entries present when it starts are not events.  ``on_event(name, t)`` is called
    from the watcher's thread for each new one (it may kill the plan).
    """

    def __init__(self, out: Path, run_dir: Path, *, poll_s: float = 0.002, on_event=None) -> None:
        self.folders = {"": run_dir, "artifacts": run_dir / "artifacts", "masks": run_dir / "masks",
                        "plots": run_dir / "plots", "results": Path(out) / ".viewplan" / "results"}
        self.poll_s = poll_s
        self.on_event = on_event
        self.events: list[tuple[float, str]] = []
        self._seen = {(f, n) for f, n in self._entries()}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self.t0 = time.perf_counter()

    def _entries(self):
        for key, path in self.folders.items():
            try:
                names = os.listdir(path)
            except OSError:
                continue
            for n in names:
                yield key, n

    def _loop(self) -> None:
        while not self._stop.is_set():
            for key, n in list(self._entries()):
                if (key, n) in self._seen:
                    continue
                self._seen.add((key, n))
                ev = event_name(key, n)
                if ev is not None and ev not in {e for _, e in self.events}:
                    t = time.perf_counter() - self.t0
                    self.events.append((t, ev))
                    if self.on_event is not None:
                        self.on_event(ev, t)
            time.sleep(self.poll_s)

    def __enter__(self) -> "EventWatcher":
        self.t0 = time.perf_counter()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5)

    @property
    def names(self) -> list[str]:
        return [e for _, e in self.events]


# ---------------------------------------------------------------- the reference and the kills


@dataclass
class Reference:
    """An uninterrupted run: its fingerprint, its events in order, its run folder and log."""

    fingerprint: Fingerprint
    events: list[str]
    run_dir: Path
    result: RunResult


def reference_run(case: Case, out: Path, api_url: str | None) -> Reference:
    """Plan the case once, uninterrupted, watching what it writes.

    Raises
    ------
    RuntimeError
        The plan failed.
    """
    run_dir = run_dir_of(case, out)
    t0 = time.perf_counter()
    proc = start_plan(case, out, api_url)
    with EventWatcher(out, run_dir) as watcher:
        res = _finish(proc, t0, 600)
    if res.code != 0:
        raise RuntimeError(f"the reference plan failed (exit {res.code}):\n{res.log[-3000:]}")
    return Reference(fingerprint(run_dir), watcher.names, run_dir, res)


@dataclass(frozen=True)
class KillPoint:
    """Kill when event number ``index`` of the reference (or a later one) appears."""

    index: int
    event: str
    stage: str


def _inside_writes(events: list[str], pool: list[int]) -> list[int]:
    """The events of ``pool`` inside an artifact's write, else inside any write, else all of them."""
    for suffix in (".zarr~writing", "~writing"):
        inside = [i for i in pool if events[i].endswith(suffix)]
        if inside:
            return inside
    return pool


def choose_kill_points(events: list[str], count: int, seed: int = 0) -> list[KillPoint]:
    """``count`` seeded kill points spread over every stage of the reference's events.

    The stages are taken in turn (in the order they first wrote), each point a seeded
    choice among its stage's events (``.tmp-*`` ones first: a kill inside a write), so
    that any ``count`` covers as many stages as it can; returned in pipeline order.
    """
    rng = random.Random(seed)
    by_stage: dict[str, list[int]] = {}
    for i, ev in enumerate(events):
        by_stage.setdefault(event_stage(ev), []).append(i)
    stages = list(by_stage)
    picked: list[int] = []
    rounds = 0
    while len(picked) < min(count, len(events)):
        for stage in stages:
            pool = [i for i in by_stage[stage] if i not in picked]
            if not pool or len(picked) >= count:
                continue
            picked.append(rng.choice(_inside_writes(events, pool) if rounds == 0 else pool))
        rounds += 1
    return [KillPoint(i, events[i], event_stage(events[i])) for i in sorted(picked)]


def spread_kill_points(events: list[str], count: int, seed: int = 0) -> list[KillPoint]:
    """``count`` kill points of stages far apart: one seeded stage from each of ``count``
    equal slices of the reference's stage order (the suite's three: early, middle, late)."""
    rng = random.Random(seed)
    stages: list[str] = []
    for ev in events:
        if event_stage(ev) not in stages:
            stages.append(event_stage(ev))
    slices = [stages[len(stages) * j // count: len(stages) * (j + 1) // count] for j in range(count)]
    points = []
    for chosen in (rng.choice(s) for s in slices if s):
        pool = [i for i, ev in enumerate(events) if event_stage(ev) == chosen]
        i = rng.choice(_inside_writes(events, pool))
        points.append(KillPoint(i, events[i], chosen))
    return points


@dataclass
class KillResult:
    """One kill point tried: when the kill landed, what was on disk, how the resume went."""

    point: KillPoint
    killed: bool
    killed_at_s: float | None
    killed_on: str | None
    on_disk: dict[str, list[str]] = field(default_factory=dict)
    resume: RunResult | None = None
    states: dict[str, list[str]] = field(default_factory=dict)
    differences: list[str] = field(default_factory=list)
    audit_ok: bool = False

    @property
    def survived(self) -> bool:
        """Killed, nothing invalid on disk, resumed with exit 0, identical and audited."""
        return (self.killed and not self.on_disk.get("rejected") and self.resume is not None
                and self.resume.code == 0 and not self.differences and self.audit_ok)

    @property
    def cached(self) -> int:
        return sum(s.count("Cached") for s in self.states.values())


def kill_at(case: Case, out: Path, api_url: str | None, point: KillPoint, order: list[str]) -> tuple[bool, float | None, str | None, RunResult]:
    """Start a plan into ``out`` and SIGKILL it when the point's event (or a later one) appears.

    Returns (killed, seconds after start, the event it was killed on, the child's result).
    """
    rank = {ev: i for i, ev in enumerate(order)}
    run_dir = run_dir_of(case, out)
    hit: list = []
    t0 = time.perf_counter()
    proc = start_plan(case, out, api_url)

    def on_event(ev: str, t: float) -> None:
        if not hit and rank.get(ev, -1) >= point.index:
            proc.send_signal(signal.SIGKILL)
            hit.append((t, ev))

    with EventWatcher(out, run_dir, on_event=on_event):
        res = _finish(proc, t0, 600)
    killed = bool(hit) and res.code == -signal.SIGKILL
    return killed, hit[0][0] if hit else None, hit[0][1] if hit else None, res


def kill_and_resume(case: Case, out: Path, api_url: str | None, point: KillPoint, reference: Reference) -> KillResult:
    """Kill a plan at ``point``, check what it left, resume it with the same command, compare."""
    killed, at, on, _ = kill_at(case, out, api_url, point, reference.events)
    run_dir = run_dir_of(case, out)
    result = KillResult(point, killed, at, on, scan_artifacts(run_dir))
    result.resume = run_plan(case, out, api_url)
    result.states = task_states(result.resume.log)
    if result.resume.code == 0:
        result.differences = fingerprint(run_dir).differences(reference.fingerprint)
        result.audit_ok = audit(run_dir).code == 0
    return result


def format_kill_table(results: list[KillResult]) -> str:
    """The kill points tried and survived, one line each."""
    lines = [f"{'#':>3s} {'stage':18s} {'kill point (event)':58s} {'at s':>6s} {'valid':>5s} {'bad':>3s} "
             f"{'tmp':>3s} {'cached':>6s} {'resume':>6s} {'same':>4s} {'audit':>5s}  survived"]
    for r in results:
        d = r.on_disk
        lines.append(
            f"{r.point.index:3d} {r.point.stage:18s} {r.point.event[:58]:58s} "
            f"{(f'{r.killed_at_s:.2f}' if r.killed_at_s is not None else '-'):>6s} {len(d.get('valid', [])):5d} "
            f"{len(d.get('rejected', [])):3d} {len(d.get('leftovers', [])):3d} {r.cached:6d} "
            f"{(str(r.resume.code) if r.resume else '-'):>6s} {('yes' if not r.differences else 'NO'):>4s} "
            f"{('ok' if r.audit_ok else 'FAIL'):>5s}  {'yes' if r.survived else 'NO'}"
        )
    lines.append(f"{sum(r.survived for r in results)} of {len(results)} kill points survived "
                 f"({len({r.point.stage for r in results})} stages)")
    return "\n".join(lines)


# ---------------------------------------------------------------- a full disk


_MOUNT_FAILED = "could not mount"


def _mount(source: str, target: Path, fstype: str, options: str) -> str | None:
    """mount(8); None when mounted, else why not."""
    if shutil.which("mount") is None:
        return "no mount command"
    proc = subprocess.run(["mount", "-t", fstype, "-o", options, source, str(target)], capture_output=True, text=True)
    return None if proc.returncode == 0 else f"{_MOUNT_FAILED} {fstype}: {proc.stderr.strip() or proc.returncode}"


class small_filesystem:
    """A small file system of its own at ``folder/mnt`` (a context manager): a tmpfs, else a
    loop-mounted ext4 image; ``kind`` says which, ``None`` (and ``why``) when neither mounts.
    Unmounted (lazily) at the end."""

    def __init__(self, folder: Path, size_mb: int = 64) -> None:
        self.folder = Path(folder)
        self.mount = self.folder / "mnt"
        self.size_mb = size_mb
        self.kind: str | None = None
        self.why: list[str] = []

    def __enter__(self) -> "small_filesystem":
        self.mount.mkdir(parents=True, exist_ok=True)
        if os.geteuid() != 0:
            self.why.append("not root")
            return self
        why = _mount("tmpfs", self.mount, "tmpfs", f"size={self.size_mb}m")
        if why is None:
            self.kind = "tmpfs"
            return self
        self.why.append(why)
        image = self.folder / "disk.img"
        made = subprocess.run(["mkfs.ext4", "-q", "-F", str(image), f"{self.size_mb}M"], capture_output=True, text=True) \
            if shutil.which("mkfs.ext4") else None
        if made is None or made.returncode != 0:
            self.why.append("no mkfs.ext4" if made is None else f"mkfs.ext4: {made.stderr.strip()}")
            return self
        why = _mount(str(image), self.mount, "ext4", "loop")
        if why is None:
            self.kind = "loop ext4"
        else:
            self.why.append(why)
        return self

    def __exit__(self, *exc) -> None:
        if self.kind is not None:
            subprocess.run(["umount", "-l", str(self.mount)], capture_output=True)

    def free_bytes(self) -> int:
        st = os.statvfs(self.mount)
        return st.f_bavail * st.f_frsize


def fill_leaving(folder: Path, free_bytes: int) -> Path:
    """Fill the file system of ``folder`` with a ballast file until ``free_bytes`` are left; its path."""
    ballast = Path(folder) / "ballast.bin"
    st = os.statvfs(folder)
    have = st.f_bavail * st.f_frsize
    size = max(0, have - free_bytes)
    with open(ballast, "wb") as fh:
        block = b"\0" * (1 << 20)
        while size > 0:
            n = fh.write(block[: min(size, len(block))])
            size -= n
    return ballast


@dataclass
class DiskResult:
    """The full disk case: how the plan failed, what it left, how the rerun after freeing space went."""

    filesystem: str
    free_bytes: int
    failed: RunResult
    error_line: str
    on_disk: dict[str, list[str]]
    audit_code_after_failure: int | None
    rerun: RunResult | None = None
    states: dict[str, list[str]] = field(default_factory=dict)
    differences: list[str] = field(default_factory=list)
    audit_ok: bool = False

    @property
    def ok(self) -> bool:
        return (self.failed.code not in (0, -signal.SIGKILL) and "space" in self.error_line.lower()
                and not self.on_disk.get("rejected") and self.rerun is not None and self.rerun.code == 0
                and not self.differences and self.audit_ok)


def _error_line(log: str) -> str:
    lines = [ln for ln in log.splitlines() if ln.startswith(("error:", "internal error"))]
    return lines[-1] if lines else (log.strip().splitlines() or [""])[-1]


def full_disk(case: Case, folder: Path, api_url: str | None, reference: Reference, *, fraction: float = 0.5) -> DiskResult | None:
    """Plan onto a small file system left with ``fraction`` of the reference run folder's bytes free.

    The plan must fail with a line naming the full disk and a non-zero status, leave no
    artifact that verifies wrongly, and, once the ballast is deleted, the same command must
    complete with outputs identical to the reference.  None when no file system could be
    mounted (`small_filesystem.why` is printed).
    """
    need = sum(p.stat().st_size for p in reference.run_dir.rglob("*") if p.is_file())
    with small_filesystem(Path(folder), size_mb=max(32, 4 * need // (1 << 20))) as fs:
        if fs.kind is None:
            print(f"full disk: no small file system ({'; '.join(fs.why)})", flush=True)
            return None
        out = fs.mount / "runs"
        ballast = fill_leaving(fs.mount, int(need * fraction))
        free = fs.free_bytes()
        failed = run_plan(case, out, api_url)
        run_dir = run_dir_of(case, out)
        on_disk = scan_artifacts(run_dir)
        audited = audit(run_dir).code if (run_dir / "lineage.json").is_file() else None
        result = DiskResult(fs.kind, free, failed, _error_line(failed.log), on_disk, audited)
        ballast.unlink()
        result.rerun = run_plan(case, out, api_url)
        result.states = task_states(result.rerun.log)
        if result.rerun.code == 0:
            result.differences = fingerprint(run_dir).differences(reference.fingerprint)
            result.audit_ok = audit(run_dir).code == 0
        shutil.rmtree(out, ignore_errors=True)
        return result


# ---------------------------------------------------------------- a server that dies


@dataclass
class ServerResult:
    """The plan's server SIGKILLed at an event: how the plan ended, how the rerun went."""

    killed_on: str | None
    failed: RunResult
    error_line: str
    on_disk: dict[str, list[str]]
    rerun: RunResult | None = None
    states: dict[str, list[str]] = field(default_factory=dict)
    differences: list[str] = field(default_factory=list)
    audit_ok: bool = False

    @property
    def ok(self) -> bool:
        return (self.killed_on is not None and self.failed.code not in (0, -signal.SIGKILL)
                and not self.on_disk.get("rejected") and self.rerun is not None and self.rerun.code == 0
                and not self.differences and self.audit_ok)


def _start_viewplan_server(db: Path, port: int) -> subprocess.Popen:
    """``viewplan server --db DB --port PORT`` in a process of its own (its group: killed whole)."""
    db.mkdir(parents=True, exist_ok=True)
    log = open(db.parent / f"{db.name}-{port}.log", "ab")  # noqa: SIM115 (the child keeps it)
    return subprocess.Popen([sys.executable, "-m", "flows.cli", "server", "--db", str(db), "--port", str(port)],
                            cwd=ROOT, env=client_env(None), stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def _wait_healthy(api_url: str, proc: subprocess.Popen, timeout_s: float = 300) -> None:
    import urllib.request

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            with urllib.request.urlopen(f"{api_url}/health", timeout=2) as r:  # noqa: S310 (loopback)
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(f"viewplan server at {api_url} did not start")


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(30)


def server_dies(case: Case, folder: Path, reference: Reference, *, stage: str = "visibility_chunk",
                grace_s: float = 10.0, rerun_api_url: str | None = None, timeout_s: float = 600) -> ServerResult:
    """A plan against a ``viewplan server`` that is SIGKILLed when ``stage`` first writes.

    The plan must end (not hang) with a non-zero status and a line naming the lost server
    (`flows.cli` gives the server ``grace_s`` to answer again, ``VIEWPLAN_SERVER_GRACE_S``);
    then the same command, against the server started again on the same port and database
    (or against ``rerun_api_url``), resumes and ends identical to the reference.
    """
    from flows.server import free_port

    folder = Path(folder)
    db, port = folder / "server", free_port()
    api_url = f"http://127.0.0.1:{port}/api"
    server = _start_viewplan_server(db, port)
    try:
        _wait_healthy(api_url, server)
        out = folder / "runs"
        run_dir = run_dir_of(case, out)
        hit: list[str] = []

        def on_event(ev: str, t: float) -> None:
            if not hit and event_stage(ev) == stage:
                _kill_group(server)
                hit.append(ev)

        t0 = time.perf_counter()
        proc = start_plan(case, out, api_url, extra_env={"VIEWPLAN_SERVER_GRACE_S": str(grace_s)})
        with EventWatcher(out, run_dir, on_event=on_event):
            failed = _finish(proc, t0, timeout_s)
        result = ServerResult(hit[0] if hit else None, failed, _error_line(failed.log), scan_artifacts(run_dir))
        if rerun_api_url is None:
            server = _start_viewplan_server(db, port)
            _wait_healthy(api_url, server)
        result.rerun = run_plan(case, out, rerun_api_url or api_url)
        result.states = task_states(result.rerun.log)
        if result.rerun.code == 0:
            result.differences = fingerprint(run_dir).differences(reference.fingerprint)
            result.audit_ok = audit(run_dir).code == 0
        return result
    finally:
        _kill_group(server)


# ---------------------------------------------------------------- two plans at once


@dataclass
class PairResult:
    """Two plans of one part into one folder at once."""

    runs: list[RunResult]
    on_disk: dict[str, list[str]]
    differences: list[str]
    audit_ok: bool

    @property
    def ok(self) -> bool:
        return all(r.code == 0 for r in self.runs) and not self.differences and self.audit_ok \
            and not self.on_disk.get("rejected")


def concurrent_pair(case: Case, out: Path, api_url: str | None, reference: Reference) -> PairResult:
    """Start two identical plans into one ``--out`` at once; both must end 0 with one identical set."""
    t0 = time.perf_counter()
    procs = [start_plan(case, out, api_url) for _ in range(2)]
    runs = [_finish(p, t0, 900) for p in procs]
    run_dir = run_dir_of(case, out)
    diff = fingerprint(run_dir).differences(reference.fingerprint) if (run_dir / "lineage.json").is_file() else ["no lineage"]
    ok = all(r.code == 0 for r in runs) and audit(run_dir).code == 0
    return PairResult(runs, scan_artifacts(run_dir), diff, ok)


# ---------------------------------------------------------------- the benchmark section


def run_section(out: Path, *, kills: int = 8, seed: int = 0) -> dict:
    """The benchmark's faults section: ``kills`` independent kill points, the full disk, the
    server that dies, the concurrent pair; prints their tables and returns the figures."""
    from flows.server import start_server

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    case = demo_case(out / "case")
    server = start_server(out / "server", timeout_s=300)
    try:
        ref = reference_run(case, out / "reference", server.api_url)
        print(f"== Faults at any point: {len(ref.events)} events in the reference run "
              f"({ref.result.wall_s:.1f} s) ==", flush=True)
        points = choose_kill_points(ref.events, kills, seed)
        results = []
        for j, point in enumerate(points):
            results.append(kill_and_resume(case, out / f"kill-{j:02d}", server.api_url, point, ref))
            print(format_kill_table(results[-1:]).splitlines()[1], flush=True)
        print(format_kill_table(results), flush=True)
        disk = full_disk(case, out / "disk", server.api_url, ref)
        pair = concurrent_pair(case, out / "pair", server.api_url, ref)
    finally:
        server.stop()
    dies = server_dies(case, out / "dying-server", ref)
    rows = [("full disk", "skipped (no mount)" if disk is None else
             f"{disk.filesystem}, {disk.free_bytes / 1e6:.1f} MB free: exit {disk.failed.code} '{disk.error_line[:70]}'; "
             f"rerun exit {disk.rerun.code if disk.rerun else '-'}", None if disk is None else disk.ok),
            ("server killed", f"on {dies.killed_on}: exit {dies.failed.code} after {dies.failed.wall_s:.0f} s "
             f"'{dies.error_line[:70]}'; rerun exit {dies.rerun.code if dies.rerun else '-'}", dies.ok),
            ("two plans at once", f"exits {[r.code for r in pair.runs]}, {len(pair.on_disk['leftovers'])} leftovers", pair.ok)]
    for name, what, ok in rows:
        print(f"  {name:18s} {'ok  ' if ok else 'skip' if ok is None else 'FAIL'} {what}", flush=True)
    return {"events": len(ref.events), "kills": [
        {"index": r.point.index, "stage": r.point.stage, "event": r.point.event, "killed_on": r.killed_on,
         "at_s": r.killed_at_s, "survived": r.survived, "cached_on_resume": r.cached, "differences": r.differences[:5]}
        for r in results], "cases": {name: {"what": what, "ok": ok} for name, what, ok in rows}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.faults", description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=8, help="kill points to try (default 8)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="folder of the runs (default: a temporary folder)")
    args = ap.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="viewplan-faults-"))
    res = run_section(out, kills=args.kills, seed=args.seed)
    ok = all(k["survived"] for k in res["kills"]) and all(c["ok"] is not False for c in res["cases"].values())
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
