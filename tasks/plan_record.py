"""A finished plan's record: what answers a fully cached rerun without a flow run.

    plan_key(part, sha256, config, out)     the plan's identity: part, settings, cell files, code
    write_plan_record(out, key, summary, console)   after a plan's flow: the record of its run folder
    find_cached_plan(out, key)              the record, if everything it names is as it was written
    discard_plan_record(out, key)           before a flow run of the plan: no stale record survives it

A plan's flow reads every stage from the cache when nothing its cache keys hash has changed:
the part's bytes, the settings, the code, the files a ``[robot]`` section names.  Its record,
``<out>/.viewplan/plans/<plan key>.json``, is keyed by all of these (the whole code base, not
each stage's modules: any change of the code is a change of the plan), and names what the flow
left: every artifact of ``lineage.json`` with its content hash, each artifact's recording
segment, and the run folder's files (names, sizes, modification times), besides the lines
the command line printed before planning and the summary it printed after.

`find_cached_plan` gives the record back only while every artifact is unchanged since it was
last verified (`tasks._files.unchanged_since_verified`, the check the cache makes before
offering a cached stage; a changed one falls back to the flow, whose cache re-hashes it), every
segment and every file of the run folder is as the record saw it, and the record's key is
the one asked for.  ``summary.json`` is the one file compared by content rather than by its
time: the record holds the text a fully cached flow run writes (every stage among the
``cached_stages``), which `CachedPlan.restore_summary` writes if the file differs.  Anything
else that differs (an artifact or output edited, deleted or added, another plan's flow in the
same folder) leaves the plan to its flow, which resumes from the cache and writes the record
again.  Reading a record imports neither numpy, Zarr nor Prefect.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from tasks._files import (artifacts_dir, atomic_write_bytes, atomic_write_text, cell_file_hashes, hash_bytes, tree_digest,
                          unchanged_since_verified)

__all__ = ["CachedPlan", "RECORD_VERSION", "code_digest", "plan_key", "record_path", "write_plan_record",
           "find_cached_plan", "discard_plan_record"]

#: the record's layout; a record of another layout is not read
RECORD_VERSION = 1

#: the project's code a plan runs: every file of these folders but the interpreter's and numba's caches
CODE_FOLDERS = ("viewplan", "tasks", "flows", "rerun_blueprints")

#: the run folder's entries the record does not sign: the folder's own state, the link to the
#: part's store (its artifacts are signed one by one) and the summary (compared by content)
UNSIGNED = (".viewplan", "artifacts", "summary.json")

_ROOT = Path(__file__).resolve().parents[1]


def code_digest(root: Path = _ROOT) -> str:
    """sha256 of every file of `CODE_FOLDERS` under ``root`` (its path and bytes), ``__pycache__`` left out."""
    return tree_digest(root, CODE_FOLDERS)


def plan_key(part: Path, part_sha256: str, config: Any, out_dir: str | Path, *, code: str | None = None) -> str:
    """The identity of a plan: what its stages' cache keys hash, and where it goes.

    Parameters
    ----------
    part : the part file, resolved (the summary and ``part.json`` name it)
    part_sha256 : sha256 of its bytes
    config : viewplan.config.PlanConfig, every setting (``execution`` too: the memory budget
        is a parameter of the cover's reduction), and whether the units were stated (the part
        stage's inch hint reads it)
    out_dir : the ``--out`` folder
    code : `code_digest` (default: computed now)
    """
    payload = {
        "version": RECORD_VERSION,
        "part": str(part),
        "part_sha256": part_sha256,
        "config": config.model_dump(mode="json"),
        "units_given": "units" in config.mesh.model_fields_set,
        "cell_files": cell_file_hashes(config.robot.model_dump()),
        "code": code or code_digest(),
        "out": str(Path(out_dir).expanduser().resolve()),
    }
    return hash_bytes(json.dumps(payload, sort_keys=True, default=str).encode())[:32]


def record_path(out_dir: str | Path, key: str) -> Path:
    return Path(out_dir).expanduser().resolve() / ".viewplan" / "plans" / f"{key}.json"


def _outputs_signature(run_dir: Path) -> str:
    """Names, sizes and modification times of the run folder's files (not `UNSIGNED`), hashed."""
    rows = []
    for d, dirs, files in os.walk(run_dir):
        here = Path(d)
        if here == run_dir:
            dirs[:] = [x for x in dirs if x not in UNSIGNED]
            files = [f for f in files if f not in UNSIGNED]
        for f in files:
            st = os.lstat(here / f)
            rows.append(f"{(here / f).relative_to(run_dir).as_posix()}:{st.st_size}:{st.st_mtime_ns}")
    return hash_bytes("\n".join(sorted(rows)).encode())


def _segments(artifacts: list[dict]) -> dict[str, list[int] | None]:
    """Each artifact's recording segment (`tasks.segments.segment_path`): its size and time, None where absent."""
    out: dict[str, list[int] | None] = {}
    for a in artifacts:
        path = Path(a["path"]).with_suffix(".rrd")
        try:
            st = path.stat()
            out[str(path)] = [st.st_size, st.st_mtime_ns]
        except OSError:
            out[str(path)] = None
    return out


def _artifacts(run_dir: Path) -> list[dict] | None:
    """Every artifact of ``lineage.json`` as a reference (``path``, ``hash``); None when one of them has
    no finish time (a cached rerun would not count its stage as read from the cache)."""
    lineage = json.loads((run_dir / "lineage.json").read_text(encoding="utf-8"))["artifacts"]
    if any(a.get("finished") is None for a in lineage):
        return None
    return [{"path": str(run_dir / a["path"]), "hash": a["content_hash"]} for a in lineage]


def _rerun_summary_text(run_dir: Path, stages: list[str]) -> str:
    """``summary.json`` as a fully cached flow run writes it: every stage among its ``cached_stages``."""
    doc = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    doc["cached_stages"] = stages
    return json.dumps(doc, indent=2) + "\n"


def write_plan_record(out_dir: str | Path, key: str, summary: Mapping[str, Any], console: list[str]) -> Path | None:
    """Record the plan its flow has just finished (`plan_key` ``key``); its path, or None when not recorded.

    Parameters
    ----------
    out_dir : the ``--out`` folder
    key : the plan's `plan_key`, as it was before the flow ran
    summary : what the flow returned (the table's figures)
    console : the lines the command line printed before planning (without ``--quiet``)

    Not recorded (None) when an artifact is not as it was verified, or has no finish time; then
    the next run of the plan runs its flow.  Records of other plans of the same run folder are
    removed: this flow has rewritten their files.
    """
    run_dir = Path(summary["run_dir"])
    artifacts = _artifacts(run_dir)
    if artifacts is None or not all(unchanged_since_verified(a) for a in artifacts):
        return None
    stages = list(summary["stage_seconds"])
    record = {
        "version": RECORD_VERSION,
        "key": key,
        "run_dir": str(run_dir),
        "artifacts_dir": str(artifacts_dir(run_dir)),
        "artifacts": artifacts,
        "segments": _segments(artifacts),
        "console": list(console),
        "summary": {**{k: v for k, v in summary.items() if k != "wall_seconds"}, "cached_stages": stages},
        "summary_json": _rerun_summary_text(run_dir, stages),
        "outputs": _outputs_signature(run_dir),
    }
    path = record_path(out_dir, key)
    for other in path.parent.glob("*.json") if path.parent.is_dir() else ():
        try:
            if other != path and json.loads(other.read_text(encoding="utf-8")).get("run_dir") == str(run_dir):
                other.unlink(missing_ok=True)
        except (OSError, ValueError, AttributeError):
            other.unlink(missing_ok=True)
    atomic_write_text(path, json.dumps(record))
    return path


@dataclass(frozen=True)
class CachedPlan:
    """A recorded plan found whole: its run folder, the lines printed before planning, the summary."""

    run_dir: Path
    console: list[str]
    summary: dict
    summary_json: str

    def restore_summary(self) -> None:
        """Write ``summary.json`` as the fully cached flow run would, unless it already holds that text."""
        atomic_write_bytes(self.run_dir / "summary.json", self.summary_json.encode("utf-8"), skip_unchanged=True)


def _whole(record: Mapping[str, Any]) -> bool:
    """Whether everything the record names is as it was when written."""
    run_dir = Path(record["run_dir"])
    if str(artifacts_dir(run_dir)) != record["artifacts_dir"]:
        return False
    if not all(unchanged_since_verified(a) for a in record["artifacts"]):
        return False
    if _segments(record["artifacts"]) != record["segments"]:
        return False
    return _outputs_signature(run_dir) == record["outputs"]


def find_cached_plan(out_dir: str | Path, key: str) -> CachedPlan | None:
    """The recorded plan of ``key`` if its record is there and everything it names is unchanged; else None."""
    try:
        record = json.loads(record_path(out_dir, key).read_text(encoding="utf-8"))
        if record.get("version") != RECORD_VERSION or record.get("key") != key or not _whole(record):
            return None
        return CachedPlan(Path(record["run_dir"]), list(record["console"]), dict(record["summary"]),
                          str(record["summary_json"]))
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def discard_plan_record(out_dir: str | Path, key: str) -> None:
    """Remove the plan's record (its flow is about to run: a flow that stops half way leaves none)."""
    try:
        record_path(out_dir, key).unlink(missing_ok=True)
    except OSError:
        pass
