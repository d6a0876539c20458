"""The part inbox: list, hash, claim and settle the parts dropped into a folder.

Operations code, plain Python (no Prefect): `flows.serve.inbox_flow` calls it
once per scan.

A part is identified by the sha256 of its bytes.  Its life in the inbox::

    inbox/<name>                      dropped by the user (hidden files and *.toml are not parts)
    inbox/.claimed/<sha>/             claimed: <stem><ext> (the bytes planned), manifest.json,
                                      config.toml (the configuration snapshot), lease, aliases/
    inbox/.ledger/<sha>.json          the outcome, written once: the commit point
    inbox/processed/<stem>-<sha12><ext> + .run     planned; ``.run`` holds the run folder's path
    inbox/failed/<stem>-<sha12><ext> + .error.txt  refused; the report names the problem

Every transition is a rename within the inbox (atomic) or an atomic write, made
under an exclusive ``flock`` of ``inbox/.inbox.lock``, so concurrent scans (two
scheduled runs overlapping, two serving processes) never claim one part twice.
A claim is held by an ``flock`` on its ``lease`` file for as long as the process
planning it lives; the kernel drops the lock when that process dies, however it
dies (SIGKILL included), so the next scan finds the claim stale and plans it
again (cheaply: the plan resumes from the cache).  A file dropped again, or
under another name, while its bytes are claimed or settled becomes an alias of
that claim and ends beside it, linked to the same run folder: planned once,
never lost.  File names are never used as paths: every name written is a
sanitised stem plus the sha256 prefix, inside the inbox's own folders.

Assumes a local file system (``flock`` and same-folder renames).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
import socket
import stat
import threading
import time
import traceback
import uuid
from pathlib import Path, PurePosixPath
from typing import Any, Iterator

from tasks import store
from tasks.report import atomic_write_text
from viewplan.errors import PART_SUFFIXES as SUPPORTED_SUFFIXES

__all__ = [
    "CLAIMED",
    "LEDGER",
    "PROCESSED",
    "FAILED",
    "DIR_CONFIG",
    "safe_stem",
    "entry_name",
    "inbox_lock",
    "list_inbox",
    "hash_entry",
    "claim_parts",
    "claim_config_text",
    "record_attempt",
    "settle_claim",
    "release_lease",
    "release_leases",
    "read_ledger",
    "inbox_status",
]

CLAIMED = ".claimed"
LEDGER = ".ledger"
PROCESSED = "processed"
FAILED = "failed"
LOCK = ".inbox.lock"
#: a configuration for every part of the inbox that has no ``<stem>.toml`` of its own
DIR_CONFIG = "part.toml"
#: how long `inbox_lock` waits for another scan before giving up, s
LOCK_TIMEOUT_S = 120.0

# sha -> open file descriptor of a held lease (this process)
_LEASES: dict[str, int] = {}
_LEASES_LOCK = threading.Lock()


# ---------------------------------------------------------------- names and files


def safe_stem(name: str) -> str:
    """A file-name stem that is safe as one path component: ``"../../x.stl"`` -> ``"x"``.

    Only the last component of the name counts (``/`` and ``\\`` both separate),
    characters other than letters, digits, ``.``, ``_`` and ``-`` become ``_``,
    leading and trailing dots go, and the result is at most 60 characters.
    """
    last = PurePosixPath(str(name).replace("\\", "/")).name
    stem = last[: -len(PurePosixPath(last).suffix)] if PurePosixPath(last).suffix else last
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", stem).strip("._-") or "part"
    return stem[:60]


def safe_suffix(name: str) -> str:
    """The name's suffix, lower case, if it is a plain ``.abc`` suffix, else ``""``."""
    suffix = PurePosixPath(str(name).replace("\\", "/")).suffix.lower()
    return suffix if re.fullmatch(r"\.[a-z0-9]{1,8}", suffix) else ""


def entry_name(name: str, sha: str) -> str:
    """The name of a part's entries in ``processed/`` and ``failed/``: ``<safe stem>-<sha[:12]>``.

    The plan's run folder name is this plus its configuration's digest (``<stem>-<sha12>-<config8>``);
    the entry's ``.run`` file holds the run folder's path.
    """
    return f"{safe_stem(name)}-{sha[:12]}"


def _inside(base: Path, path: Path) -> Path:
    """``path`` if it lies inside ``base`` (no ``..``, no absolute escape), else ValueError."""
    resolved = path.resolve()
    if not resolved.is_relative_to(base.resolve()):
        raise ValueError(f"path escapes {base}: {path}")
    return path


def _folders(inbox: Path) -> dict[str, Path]:
    out = {k: inbox / k for k in (CLAIMED, LEDGER, PROCESSED, FAILED)}
    for p in out.values():
        p.mkdir(parents=True, exist_ok=True)
    return out


def _dump(obj: Any) -> str:
    return json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n"


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _move_into(src: Path, dest: Path) -> None:
    """Rename ``src`` to ``dest``; an existing ``dest`` with the same bytes is kept and ``src`` dropped.

    A different file already at ``dest`` (a sha256-prefix collision) gets a numbered name.
    """
    dest.parent.mkdir(parents=True, exist_ok=True)
    if dest.exists():
        if dest.is_file() and src.is_file() and store.hash_file(dest) == store.hash_file(src):
            src.unlink()
            return
        for i in range(1, 1000):
            alt = dest.with_name(f"{dest.stem}.{i}{dest.suffix}")
            if not alt.exists():
                dest = alt
                break
    os.rename(src, dest)


@contextlib.contextmanager
def inbox_lock(inbox: str | Path, timeout_s: float = LOCK_TIMEOUT_S) -> Iterator[None]:
    """Hold the inbox's exclusive lock (``flock`` of ``inbox/.inbox.lock``).

    Released when the block ends or the process dies.

    Raises
    ------
    TimeoutError
        Another scan held the lock for ``timeout_s``.
    """
    path = Path(inbox) / LOCK
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"inbox {inbox} is locked by another scan for {timeout_s:.0f} s") from None
                time.sleep(0.1)
        yield
    finally:
        os.close(fd)  # closing the descriptor drops the lock


def _try_lease(claim_dir: Path, sha: str) -> bool:
    """Take the claim's lease for this process; False when a live process holds it."""
    with _LEASES_LOCK:
        if sha in _LEASES:
            return False  # this process already plans it (another thread)
        fd = os.open(claim_dir / "lease", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        # for people reading the folder: who holds it (the lock itself is the truth)
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": _now()}).encode())
        _LEASES[sha] = fd
        return True


def release_lease(sha: str) -> None:
    """Drop this process's lease on a claim (no-op if it holds none)."""
    with _LEASES_LOCK:
        fd = _LEASES.pop(sha, None)
    if fd is not None:
        os.close(fd)


def release_leases(claims: list[dict]) -> None:
    """Drop the leases of the given claims."""
    for claim in claims:
        release_lease(claim["sha256"])


def read_ledger(inbox: str | Path, sha: str) -> dict | None:
    """The recorded outcome of a part, or None."""
    path = Path(inbox) / LEDGER / f"{sha}.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None


# ---------------------------------------------------------------- scanning


def list_inbox(inbox: str, *, min_age_s: float = 2.0) -> list[str]:
    """Names of the files waiting in the inbox, oldest first.

    Hidden names, ``*.toml`` (configurations) and folders are not parts.  A file
    modified less than ``min_age_s`` ago may still be being copied and waits for
    the next scan.  Symbolic links and other non-regular files are listed (they
    end in ``failed/``; they are never followed).
    """
    root = Path(inbox)
    root.mkdir(parents=True, exist_ok=True)
    now = time.time()
    found: list[tuple[float, str]] = []
    with os.scandir(root) as it:
        for e in it:
            if e.name.startswith(".") or e.name.lower().endswith(".toml"):
                continue
            st = e.stat(follow_symlinks=False)
            if stat.S_ISDIR(st.st_mode):
                continue
            if now - st.st_mtime < min_age_s:
                continue
            found.append((st.st_mtime, e.name))
    return [name for _, name in sorted(found)]


def hash_entry(inbox: str, name: str) -> dict | None:
    """``{"name", "sha256", "size"}`` of one waiting file; None if it went meanwhile.

    A symbolic link or other non-regular file gets ``sha256`` of its name and an ``error``.
    """
    path = Path(inbox) / PurePosixPath(name).name
    try:
        st = os.lstat(path)
        if not stat.S_ISREG(st.st_mode):
            kind = "symbolic link" if stat.S_ISLNK(st.st_mode) else "special file"
            return {"name": name, "sha256": store.hash_bytes(f"not-regular:{name}".encode()), "size": 0,
                    "error": f"not a regular file ({kind}); links are never followed"}
        return {"name": name, "sha256": store.hash_file(path), "size": st.st_size}
    except FileNotFoundError:
        return None


def _config_for(inbox: Path, name: str, names: list[str], default_config: str | None) -> tuple[str | None, str, Path | None]:
    """The configuration beside a part: (TOML text or None for the defaults, its source, file to consume)."""
    stem = PurePosixPath(name).stem
    beside = inbox / f"{stem}.toml"
    if stem and not stem.startswith(".") and beside.is_file() and not beside.is_symlink():
        # consume it only when no other waiting file shares the stem
        shared = sum(1 for n in names if PurePosixPath(n).stem == stem) > 1
        return beside.read_text(encoding="utf-8", errors="replace"), beside.name, None if shared else beside
    common = inbox / DIR_CONFIG
    if common.is_file() and not common.is_symlink():
        return common.read_text(encoding="utf-8", errors="replace"), DIR_CONFIG, None
    if default_config:
        return Path(default_config).read_text(encoding="utf-8"), str(default_config), None
    return None, "defaults", None


def _settle_file(inbox: Path, src: Path, sha: str, name: str, outcome: dict, config: Path | None = None) -> Path:
    """Move one file of a settled part into ``processed/`` or ``failed/`` with its link or report."""
    folder = inbox / (PROCESSED if outcome["state"] == "processed" else FAILED)
    entry = entry_name(name, sha)
    suffix = safe_suffix(name)
    dest = _inside(folder, folder / f"{entry}{suffix}")
    if outcome["state"] == "processed":
        atomic_write_text(folder / f"{entry}.run", f"{outcome['run_dir']}\n")
    else:
        atomic_write_text(folder / f"{entry}.error.txt", _error_report(name, sha, outcome))
    if config is not None and config.exists():
        _move_into(config, folder / f"{entry}.toml")
    if src.exists() or src.is_symlink():
        _move_into(src, dest)
    return dest


def _error_report(name: str, sha: str, outcome: dict) -> str:
    lines = [
        f"part: {name}",
        f"sha256: {sha}",
        f"error: {outcome.get('error', 'unknown error')}",
        f"when: {outcome.get('settled', _now())}",
    ]
    if outcome.get("names"):
        lines.append(f"dropped as: {', '.join(outcome['names'])}")
    if outcome.get("config_source"):
        lines.append(f"configuration: {outcome['config_source']}")
    if outcome.get("attempts"):
        lines.append(f"attempts: {outcome['attempts']}")
    if outcome.get("traceback"):
        lines += ["", outcome["traceback"].rstrip()]
    return "\n".join(lines) + "\n"


def _recover_staging(inbox: Path, claimed: Path) -> None:
    """Put back into the inbox what a scan that died between two renames left in ``.claimed/.tmp-*``."""
    for tmp in claimed.glob(".tmp-*"):
        config_file = None
        if (tmp / "manifest.json").is_file():
            config_file = json.loads((tmp / "manifest.json").read_text(encoding="utf-8")).get("config_file")
        for f in tmp.iterdir():
            if f.name == "manifest.json" or (f.name == "config.toml" and not config_file):
                continue
            if f.name == "config.toml":
                back = inbox / PurePosixPath(config_file).name
                if not back.exists():
                    os.rename(f, back)
                continue
            back = inbox / f.name
            if back.exists():
                back = inbox / f"{Path(f.name).stem}-{uuid.uuid4().hex[:6]}{Path(f.name).suffix}"
            os.rename(f, back)
        shutil.rmtree(tmp, ignore_errors=True)


def _finish_settled(inbox: Path, claim_dir: Path, outcome: dict) -> None:
    """Complete the moves of a claim whose outcome is already in the ledger (idempotent)."""
    manifest = json.loads((claim_dir / "manifest.json").read_text(encoding="utf-8"))
    sha = manifest["sha256"]
    _settle_file(inbox, claim_dir / manifest["file"], sha, manifest["name"], outcome, claim_dir / "config.toml")
    aliases = claim_dir / "aliases"
    if aliases.is_dir():
        for f in sorted(aliases.iterdir()):
            _settle_file(inbox, f, sha, f.name, outcome)
    # out of the way first (atomic), then delete
    gone = claim_dir.with_name(f".done-{sha}-{uuid.uuid4().hex[:8]}")
    os.rename(claim_dir, gone)
    shutil.rmtree(gone, ignore_errors=True)


def _claim_record(claim_dir: Path, adopted: bool) -> dict:
    manifest = json.loads((claim_dir / "manifest.json").read_text(encoding="utf-8"))
    return {
        "sha256": manifest["sha256"],
        "name": manifest["name"],
        "entry": entry_name(manifest["name"], manifest["sha256"]),
        "dir": str(claim_dir),
        "part": str(claim_dir / manifest["file"]),
        "config_source": manifest["config_source"],
        "adopted": adopted,
        "attempts": len(_attempts(claim_dir)),
    }


def _attempts(claim_dir: Path) -> list[dict]:
    try:
        return json.loads((claim_dir / "attempts.json").read_text(encoding="utf-8"))
    except FileNotFoundError:
        return []


def claim_parts(inbox: str, entries: list[dict], *, default_config: str | None = None) -> list[dict]:
    """Claim the new parts among ``entries`` (from `hash_entry`) and adopt stale claims.

    Under the inbox lock: what a dead scan left half-staged goes back into the
    inbox; claims whose outcome is recorded are finished; claims whose lease is
    free (their planner died) are adopted; then each entry is moved out of the
    inbox, re-hashed (the bytes claimed are the bytes planned) and becomes a new
    claim, an alias of a claim, or settles at once as a duplicate of a settled
    part or as unusable (unsupported format, not a regular file).

    Parameters
    ----------
    inbox : the inbox folder
    entries : ``{"name", "sha256", ...}`` of waiting files
    default_config : TOML file for parts with neither ``<stem>.toml`` nor ``part.toml`` beside them

    Returns
    -------
    list of dict
        The claims this process now holds the lease of: ``sha256``, ``name``,
        ``entry``, ``dir``, ``part`` (the file to plan), ``config_source``,
        ``adopted`` (True: a stale claim taken over), ``attempts``.
    """
    root = Path(inbox)
    folders = _folders(root)
    claimed = folders[CLAIMED]
    claims: list[dict] = []
    with inbox_lock(root):
        _recover_staging(root, claimed)
        for claim_dir in sorted(p for p in claimed.iterdir() if p.is_dir() and not p.name.startswith(".")):
            if not (claim_dir / "manifest.json").is_file():
                continue
            sha = claim_dir.name
            outcome = read_ledger(root, sha)
            if outcome is not None:
                _finish_settled(root, claim_dir, outcome)
            elif _try_lease(claim_dir, sha):
                claims.append(_claim_record(claim_dir, adopted=True))
        waiting = [e["name"] for e in entries]
        for e in entries:
            name = PurePosixPath(e["name"]).name  # a listing gives plain names; never trust more
            src = _inside(root, root / name)
            tmp = claimed / f".tmp-{uuid.uuid4().hex}"
            tmp.mkdir()
            staged = tmp / f"{safe_stem(name)}{safe_suffix(name)}"
            try:
                os.rename(src, staged)
            except FileNotFoundError:  # taken or removed meanwhile
                tmp.rmdir()
                continue
            if e.get("error"):
                sha = e["sha256"]
            else:
                sha = store.hash_file(staged)  # the bytes now held, whatever was hashed before
            outcome = read_ledger(root, sha)
            claim_dir = claimed / sha
            text, source, consume = (None, "defaults", None)
            if not e.get("error"):
                text, source, consume = _config_for(root, name, waiting, default_config)
            if e.get("error") or safe_suffix(name) not in SUPPORTED_SUFFIXES:
                error = e.get("error") or (
                    f"unsupported part format {safe_suffix(name) or '(none)'!r}; use one of {sorted(SUPPORTED_SUFFIXES)}"
                )
                _settle_file(root, staged, sha, name, {"state": "failed", "error": error, "settled": _now(), "names": [name]})
            elif outcome is not None and not outcome.get("retryable") and not (
                outcome["state"] == "failed" and consume is not None  # a failed part dropped again with a configuration
            ):
                _settle_file(root, staged, sha, name, outcome, consume)
                _note_alias(root, sha, name)
            elif claim_dir.is_dir():
                # planned with the claim's own configuration; a <stem>.toml of its own stays in the inbox
                aliases = claim_dir / "aliases"
                aliases.mkdir(exist_ok=True)
                _move_into(staged, aliases / staged.name)
            else:
                if outcome is not None:  # a failure dropped again (retryable, or with a configuration): afresh
                    (root / LEDGER / f"{sha}.json").unlink(missing_ok=True)
                atomic_write_text(
                    tmp / "manifest.json",
                    _dump({"sha256": sha, "name": name, "file": staged.name, "size": e.get("size"),
                           "config_source": source, "config_file": consume.name if consume else None,
                           "claimed": _now(), "claimed_by": os.getpid()}),
                )
                if consume is not None:
                    os.rename(consume, tmp / "config.toml")  # the snapshot is the user's file itself
                elif text is not None:
                    (tmp / "config.toml").write_text(text, encoding="utf-8")
                os.rename(tmp, claim_dir)
                if _try_lease(claim_dir, sha):
                    claims.append(_claim_record(claim_dir, adopted=False))
            shutil.rmtree(tmp, ignore_errors=True)
    return claims


def _note_alias(inbox: Path, sha: str, name: str) -> None:
    path = inbox / LEDGER / f"{sha}.json"
    record = json.loads(path.read_text(encoding="utf-8"))
    if name not in record.setdefault("names", []):
        record["names"].append(name)
        atomic_write_text(path, _dump(record))


def claim_config_text(claim: dict) -> str | None:
    """The configuration snapshot of a claim (TOML text), or None for the defaults."""
    path = Path(claim["dir"]) / "config.toml"
    return path.read_text(encoding="utf-8") if path.is_file() else None


def record_attempt(claim: dict, exc: BaseException) -> int:
    """Note a failed attempt at planning a claim (an unexpected error, not bad input); returns the count."""
    claim_dir = Path(claim["dir"])
    attempts = _attempts(claim_dir)
    attempts.append({"when": _now(), "error": f"{type(exc).__name__}: {exc}",
                     "traceback": "".join(traceback.format_exception(exc))})
    atomic_write_text(claim_dir / "attempts.json", _dump(attempts))
    return len(attempts)


def settle_claim(inbox: str, claim: dict, outcome: dict) -> dict:
    """Record a claim's outcome and move its files (and its aliases') to ``processed/`` or ``failed/``.

    Parameters
    ----------
    inbox : the inbox folder
    claim : from `claim_parts` (this process holds its lease)
    outcome : ``{"state": "processed", "run_dir": ..., "summary": {...}}`` or
        ``{"state": "failed", "error": "...", "retryable": bool, "traceback": ...}``

    Returns
    -------
    dict : the ledger record
    """
    root = Path(inbox)
    claim_dir = Path(claim["dir"])
    names = [claim["name"]]
    if (claim_dir / "aliases").is_dir():
        names += sorted(p.name for p in (claim_dir / "aliases").iterdir())
    record = {
        **outcome,
        "sha256": claim["sha256"],
        "entry": claim["entry"],
        "names": names,
        "config_source": claim["config_source"],
        "attempts": len(_attempts(claim_dir)) + (1 if outcome["state"] == "processed" else 0),
        "settled": _now(),
    }
    with inbox_lock(root):
        atomic_write_text(root / LEDGER / f"{claim['sha256']}.json", _dump(record))  # the commit point
        if claim_dir.is_dir():
            _finish_settled(root, claim_dir, record)
    release_lease(claim["sha256"])
    return record


def inbox_status(inbox: str | Path) -> dict:
    """The inbox's entries by state: waiting names, claimed sha256s, processed and failed entry names."""
    root = Path(inbox)
    waiting = list_inbox(str(root), min_age_s=0.0) if root.is_dir() else []
    claimed = sorted(p.name for p in (root / CLAIMED).glob("*") if p.is_dir() and not p.name.startswith("."))
    return {
        "waiting": waiting,
        "claimed": claimed,
        "processed": sorted(p.name.removesuffix(".run") for p in (root / PROCESSED).glob("*.run")),
        "failed": sorted(p.name.removesuffix(".error.txt") for p in (root / FAILED).glob("*.error.txt")),
    }
