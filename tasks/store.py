"""The run folder's Zarr store: atomic, input-addressed artifacts with lineage.

Every intermediate is one Zarr group ``artifacts/<stage>-<key>.zarr`` where
``key`` hashes everything the stage depends on (stage name, its parameters, the
content hashes of its inputs, the code version).  A group is written beside its
final place (``.tmp-*``), its content hash and lineage are stored in its
attributes, a completion marker is written last, and only then is it renamed
into place: a reader never sees half an artifact, and two runs computing the
same artifact at once both end with one identical copy.

An `ArtifactRef` (a small JSON-able dict) is what tasks pass to each other and
what Prefect persists; the arrays stay in Zarr.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
import uuid
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np
import zarr

import viewplan
from tasks._files import (artifacts_dir, hash_bytes, hash_file, record_stat, stat_signature, tree_digest,
                          unchanged_since_verified)

__all__ = [
    "ArtifactRef",
    "StageCall",
    "stage_call",
    "current_call",
    "code_version",
    "stage_key",
    "artifact_path",
    "artifacts_dir",
    "run_relative",
    "write_artifact",
    "read_artifact",
    "read_attrs",
    "verify_artifact",
    "content_hash",
    "hash_bytes",
    "hash_file",
    "record_stat",
    "stat_signature",
    "unchanged_since_verified",
]

ArtifactRef = dict  # {"stage", "key", "path", "hash"}

_MARKER = "viewplan_complete"
_ROOT = Path(__file__).resolve().parents[1]


@lru_cache(maxsize=1)
def code_version() -> str:
    """viewplan's version plus a hash of the core and task sources.

    Any change to the code that computes or stores artifacts invalidates the cache.
    """
    return f"{viewplan.__version__}+{tree_digest(_ROOT, ('viewplan', 'tasks'), suffix='.py')[:12]}"


@dataclass(frozen=True)
class StageCall:
    """The stage call being executed: what its artifact's lineage records.

    Set by `tasks._prefect.stage_task` around a task body (``params`` and
    ``inputs`` are the ones its cache key hashes: every artifact reference argument
    is an input), read by `write_artifact`, so a task never lists its inputs by
    hand and its lineage cannot leave one out.
    """

    stage: str
    key: str
    code: str
    params: dict = field(default_factory=dict)
    inputs: dict = field(default_factory=dict)


_CALL: ContextVar[StageCall | None] = ContextVar("viewplan_stage_call", default=None)


@contextmanager
def stage_call(call: StageCall) -> Iterator[StageCall]:
    """Make ``call`` the current stage call for the duration of the block (thread and task local)."""
    token = _CALL.set(call)
    try:
        yield call
    finally:
        _CALL.reset(token)


def current_call() -> StageCall | None:
    """The stage call being executed, or None outside a stage task (tests, benchmarks)."""
    return _CALL.get()


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def stage_key(stage: str, params: Mapping[str, Any], inputs: Mapping[str, str], code: str | None = None) -> str:
    """Input address of an artifact: hash of stage, parameters, input hashes, code version.

    ``code`` is the stage's own code version (`tasks._prefect.stage_code_version`);
    None uses the whole code base's.
    """
    payload = _canonical({"stage": stage, "params": params, "inputs": dict(inputs), "code": code or code_version()})
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def content_hash(arrays: Mapping[str, np.ndarray]) -> str:
    """Hash of the arrays' names, dtypes, shapes and bytes (order independent)."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def artifact_path(run_dir: str | Path, stage: str, key: str) -> Path:
    return artifacts_dir(run_dir) / f"{stage}-{key}.zarr"


def run_relative(run_dir: str | Path, path: str | Path) -> str:
    """A path as the run folder's files record it: ``artifacts/<name>`` for an artifact of its store,
    else relative to the run folder."""
    path = Path(path)
    if path.parent == artifacts_dir(run_dir):
        return f"artifacts/{path.name}"
    return str(path.relative_to(Path(run_dir)))


def _chunks_for(a: np.ndarray, chunks: tuple[int, ...] | None) -> tuple[int, ...]:
    if chunks is not None:
        return tuple(min(max(1, c), max(1, s)) for c, s in zip(chunks, a.shape))
    if a.ndim == 0:
        return ()
    # about 4 MB per chunk along the first axis
    row = max(1, a.itemsize * int(np.prod(a.shape[1:], dtype=np.int64)))
    return (max(1, min(a.shape[0], (4 << 20) // row)),) + tuple(max(1, s) for s in a.shape[1:])


def write_artifact(
    run_dir: str | Path,
    stage: str,
    key: str,
    arrays: Mapping[str, np.ndarray],
    *,
    params: Mapping[str, Any] | None = None,
    inputs: Mapping[str, str] | None = None,
    attrs: Mapping[str, Any] | None = None,
    chunks: Mapping[str, tuple[int, ...]] | None = None,
    code: str | None = None,
) -> ArtifactRef:
    """Write one artifact atomically and return its reference.

    Parameters
    ----------
    run_dir : path of the run folder
    stage : producing stage name
    key : `stage_key` of the stage call
    arrays : name -> array
    params : the stage's parameters (JSON-able), stored as lineage; inside a stage task
        (`current_call`) the call's own parameters are stored, joined by these
    inputs : input name -> content hash, stored as lineage; inside a stage task every
        artifact reference the task was called with is an input (derived, never
        listed by hand), joined by these (e.g. the hash of a source file)
    attrs : further JSON-able attributes (small results, reports)
    chunks : optional name -> chunk shape
    code : the producing stage's code version (default: the current stage call's, else the whole code base's)

    Returns
    -------
    ArtifactRef
    """
    call = current_call()
    params = {**(params or {}), **(call.params if call is not None else {})}
    inputs = {**(inputs or {}), **(call.inputs if call is not None else {})}
    if code is None and call is not None:
        code = call.code
    final = artifact_path(run_dir, stage, key)
    digest = content_hash(arrays)
    ref = {"stage": stage, "key": key, "path": str(final), "hash": digest}
    if final.exists() and verify_artifact(ref, deep=True):
        return ref
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".tmp-{final.name}-{uuid.uuid4().hex[:8]}")
    try:
        group = zarr.open_group(str(tmp), mode="w")
        for name, a in arrays.items():
            a = np.ascontiguousarray(a)
            arr = group.create_array(name, shape=a.shape, dtype=a.dtype, chunks=_chunks_for(a, (chunks or {}).get(name)))
            if a.size:
                arr[...] = a
        group.attrs.update(
            {
                "lineage": {
                    "stage": stage,
                    "key": key,
                    "params": json.loads(_canonical(params)),
                    "inputs": dict(inputs),
                    "code_version": code or code_version(),
                    "content_hash": digest,
                    "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                },
                "attrs": json.loads(_canonical(attrs or {})),
            }
        )
        # the marker, written last, holds the hash of the attribute document as written (read back):
        # an edited lineage or attribute (a count, a report) makes the artifact absent, as edited bytes do
        group.attrs[_MARKER] = _attributes_hash(zarr.open_group(str(tmp), mode="r").attrs)
        try:
            os.rename(tmp, final)
        except OSError:
            # another writer finished first: keep theirs if it is whole, else replace it
            if verify_artifact(ref, deep=True):
                shutil.rmtree(tmp, ignore_errors=True)
            else:
                shutil.rmtree(final, ignore_errors=True)
                os.rename(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    record_stat(ref)
    return ref


def _attributes_hash(attrs: Mapping[str, Any]) -> str:
    """Hash of an artifact's attribute document (``lineage`` and ``attrs``), which its content hash does not cover."""
    return hash_bytes(json.dumps({"lineage": attrs.get("lineage"), "attrs": attrs.get("attrs")}, sort_keys=True,
                                 separators=(",", ":")).encode())


def _complete(attrs: Mapping[str, Any]) -> bool:
    """Whether the completion marker is there and the attributes are the ones it was written with.

    A marker ``True`` (artifacts written before the marker held a hash) is accepted as complete.
    """
    marker = attrs.get(_MARKER)
    if isinstance(marker, str):
        return marker == _attributes_hash(attrs)
    return marker is True


def read_attrs(ref: ArtifactRef) -> dict:
    """The artifact's attributes: ``lineage`` and ``attrs``."""
    group = zarr.open_group(ref["path"], mode="r")
    return dict(group.attrs)


def array_names(ref: ArtifactRef) -> list[str]:
    """Names of the arrays an artifact holds, sorted."""
    return sorted(zarr.open_group(str(ref["path"]), mode="r").array_keys())


def read_artifact(ref: ArtifactRef, names: list[str] | None = None) -> dict[str, np.ndarray]:
    """Read arrays of an artifact into memory.

    Raises
    ------
    FileNotFoundError
        The artifact is missing or was never completed.
    """
    path = Path(ref["path"])
    if not path.exists():
        raise FileNotFoundError(f"artifact {ref['stage']} missing: {path}")
    group = zarr.open_group(str(path), mode="r")
    if not _complete(group.attrs):
        raise FileNotFoundError(f"artifact {ref['stage']} is incomplete or its attributes were edited: {path}")
    keys = names if names is not None else sorted(group.array_keys())
    return {k: np.asarray(group[k][...]) for k in keys}


def verify_artifact(ref: ArtifactRef, *, deep: bool = True) -> bool:
    """Whether the artifact exists, is complete and (if deep) its bytes match its hash."""
    path = Path(ref["path"])
    if not path.is_dir():
        return False
    try:
        group = zarr.open_group(str(path), mode="r")
        if not _complete(group.attrs):
            return False
        lineage = group.attrs.get("lineage", {})
        if lineage.get("content_hash") != ref["hash"]:
            return False
        if deep:
            arrays = {k: np.asarray(group[k][...]) for k in group.array_keys()}
            return content_hash(arrays) == ref["hash"]
        return True
    except Exception:  # a truncated or edited file: treat as absent
        return False
