"""Recording segments: one small ``.rrd`` per artifact, written when its stage finishes.

A stage's entities go to ``artifacts/<stage>-<key>.rrd``, beside the Zarr group
``artifacts/<stage>-<key>.zarr`` it was logged from, so the segment is keyed and
cached with its artifact: a cached rerun finds it, a killed run keeps the
segments of every stage that finished, and a segment written by a Dask worker in
another process lands where the flow finds it.  ``recording.rrd`` is assembled
from the segments (`assemble_recording`), with the default blueprint, one
application id and one recording id per run folder (`run_recording_id`).

    write_segment(ref, context)        log one artifact's entities to its segment (atomic)
    ensure_segment(ref, context)       the segment, written first if missing
    stage_finished(stage, args, ref)   stage listener (`tasks._prefect.add_stage_listener`): write, show live
    stage_cached(stage, args, ref)     the same listener on a cache hit: ensure, then show live
    segment_docs(path)                 the ``meta/stages/...`` documents a segment holds
    assemble_recording(run_dir, refs)  ``recording.rrd`` from the run's segments (`record_run_task`)
    check_segments(run_dir, lineage)   what `viewplan audit` finds wrong with them

Every segment holds, besides its entities, a static JSON TextDocument at
``meta/stages/<stage>/<key>`` (`rerun_blueprints.paths.Paths.stage_meta`) naming
the artifact (stage, key, content hash) and where it was written (host, process
id, time): what `viewplan audit` checks against the lineage, and how a test tells
which Dask worker computed a chunk.

Which entities a stage logs (`tasks.recording.SEGMENT_LOGGERS`, one module per stage family):
part -> the mesh; samples, seeds -> points; validity (and the top-up's
``topup``, for every candidate) -> candidate arrows by reason; visibility ->
the measurable faces; ``select_<method>`` -> the selection steps, coverage and traces; grid -> occupied cells; tour -> the solver's traces
and the distance matrix in tour order; toolpath -> path, stops, legs, camera per
stop; masks -> the mask per stop; diagnosis -> uncovered faces by reason.  The
other stages (poses, chunks, distances, lower bound, selection) hold only their
document: what they produce is drawn by the stage that uses it.
"""

from __future__ import annotations

import json
from contextlib import contextmanager
import logging
import os
import socket
import time
import uuid
from pathlib import Path
from typing import Any, Mapping

import rerun as rr
from prefect import task
from prefect.cache_policies import NO_CACHE

from rerun_blueprints.paths import METHODS, Paths
from rerun_blueprints.plan import APP_ID, plan_blueprint
from tasks import store as store_mod
from tasks.live import run_recording_id, stream_segment
from tasks.report import atomic_write_text
from tasks.recording import SEGMENT_LOGGERS
from tasks.recording.context import Context, is_ref as _is_ref, store_of as _store_of
from tasks.recording.meta import log_meta
from tasks.recording.ordering import _legs_from, log_distances, log_tour_path

__all__ = [
    "segment_path",
    "Context",
    "write_segment",
    "ensure_segment",
    "stage_finished",
    "stage_cached",
    "segment_docs",
    "assemble_recording",
    "record_run",
    "record_run_task",
    "check_segments",
    "STAGE_ORDER",
]

Ref = Mapping[str, Any]

#: the order stages appear in a run (segments are assembled in it; unknown stages follow)
STAGE_ORDER: tuple[str, ...] = (
    "part", "samples", "seeds", "poses", "validity", "visibility_chunk", "topup", "placement", "reach", "reach_topup", "visibility",
    "cover_reduction", *(f"select_{m}" for m in METHODS), "lower_bound", "selection", "diagnosis",
    "grid", "distance_rows", "distances", "tour", "robot_tour", "setups", "toolpath", "setup_toolpath", "mask_chunk", "masks", "setup_masks", "stop_views",
    "setup_views",
)

_log = logging.getLogger("viewplan.segments")



def segment_path(ref: Ref) -> Path:
    """``artifacts/<stage>-<key>.rrd``: the segment beside the artifact ``<stage>-<key>.zarr``."""
    return Path(ref["path"]).with_suffix(".rrd")


# ---------------------------------------------------------------- writing


def _stage_doc(ref: Ref) -> dict:
    return {"stage": ref["stage"], "key": ref["key"], "hash": ref["hash"], "host": socket.gethostname(),
            "pid": os.getpid(), "written": time.time()}


@contextmanager
def _saving(final: Path, app_id: str, recording_id: str, tmp: Path | None = None):
    """A recording stream written beside ``final`` (at ``tmp``) and renamed into place when the
    block ends without error (removed otherwise): a reader sees the old file or the whole new one.

    Rerun's file sink (``RecordingStream.save``) cannot fail: when the disk fills it logs an
    error, and ``flush`` then waits for ever, ``disconnect`` too (measured with rerun-sdk 0.47 on
    a full tmpfs: the plan hung instead of failing).  So the stream goes to a
    `rerun.BinaryStream` and its bytes are written with Python's own file I/O, whose `OSError`
    (no space left) fails the stage like any other write.  They are read once, at the end: a
    stream read in pieces gives a file whose footer does not match its body (rerun-sdk 0.47), so
    a recording is held in memory until it is written (the segments are small; the bunny's whole
    recording is 120 MB).
    """
    tmp = tmp or final.with_name(f".tmp-{final.name}-{uuid.uuid4().hex[:8]}")
    rec = rr.RecordingStream(app_id, recording_id=recording_id)
    stream = rec.binary_stream()
    try:
        yield rec
        rec.disconnect()
        data = stream.read(flush=True) or b""
        with open(tmp, "wb") as f:
            f.write(data)
        del data
        os.replace(tmp, final)
    except BaseException:
        rec.disconnect()
        tmp.unlink(missing_ok=True)
        raise


def write_segment(ref: Ref, context: Context | Mapping[str, Any]) -> Path:
    """Log one artifact's entities to its segment ``artifacts/<stage>-<key>.rrd`` and return its path.

    Written beside (``.tmp-*``) and renamed into place once complete: a segment
    that exists is whole.

    Parameters
    ----------
    ref : the artifact's reference
    context : the artifacts its logger may read (`Context`, or a mapping stage -> ref)
    """
    ctx = context if isinstance(context, Context) else Context(context)
    ctx.refs.setdefault(ref["stage"], ref)
    final = segment_path(ref)
    # a segment belongs to the part's store (shared by its configurations): its id is the store's;
    # assembling or streaming it into a run's recording gives its chunks the run's id
    with _saving(final, APP_ID, run_recording_id(_store_of(ref))) as rec:
        logger = SEGMENT_LOGGERS.get(ref["stage"])
        if logger is not None:
            logger(rec, ref, ctx)
        rec.log(Paths.stage_meta(ref["stage"], ref["key"]), rr.TextDocument(json.dumps(_stage_doc(ref), sort_keys=True)),
                static=True, strict=True)
    return final


def ensure_segment(ref: Ref, context: Context | Mapping[str, Any]) -> Path:
    """The artifact's segment; written first when it is missing."""
    path = segment_path(ref)
    return path if path.is_file() else write_segment(ref, context)


def _refs_of(arguments: Mapping[str, Any], result: Any) -> dict[str, Any]:
    """Stage -> reference (or list) of a task call's reference arguments and its result."""
    grouped: dict[str, list] = {}
    for value in list(arguments.values()) + [result]:
        items = value if isinstance(value, (list, tuple)) else [value]
        for r in items:
            if _is_ref(r):
                grouped.setdefault(r["stage"], []).append(r)
    return {stage: rs[0] if len(rs) == 1 else rs for stage, rs in grouped.items()}


def stage_finished(stage: str, arguments: Mapping[str, Any], result: Any) -> None:
    """After a stage computed its artifact: write its segment, and show it in the live viewer.

    Never raises: a recording problem must not fail a plan (the segment is
    written again when ``recording.rrd`` is assembled, and the audit reports
    one that is missing).
    """
    if not _is_ref(result):  # (a stage may write an artifact under another name: topup -> candidates)
        return
    try:
        path = write_segment(result, Context(_refs_of(arguments, result), arguments.get("run_dir")))
        stream_segment(path, arguments.get("run_dir") or _store_of(result))
    except Exception as exc:  # noqa: BLE001
        _log.warning("recording segment of %s-%s not written: %s: %s", stage, result.get("key"), type(exc).__name__, exc)


def stage_cached(stage: str, arguments: Mapping[str, Any], ref: Ref) -> None:
    """On a cache hit: make sure the artifact's segment exists, and show it in the live viewer."""
    try:
        path = ensure_segment(ref, Context(_refs_of(arguments, ref), arguments.get("run_dir")))
        stream_segment(path, arguments.get("run_dir") or _store_of(ref))
    except Exception as exc:  # noqa: BLE001
        _log.warning("recording segment of %s-%s not available: %s: %s", stage, ref.get("key"), type(exc).__name__, exc)


# ---------------------------------------------------------------- reading back


def segment_docs(path: str | Path) -> list[dict]:
    """The ``meta/stages/<stage>/<key>`` documents of a segment or recording.

    Raises
    ------
    FileNotFoundError
        No such file.
    """
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no recording segment {path}")
    out = []
    prefix = "/" + Paths.META_STAGES + "/"
    for chunk in RrdReader(str(path)).stream():
        if not chunk.entity_path.startswith(prefix):
            continue
        for row in chunk.to_record_batch().to_pylist():
            text = row.get("TextDocument:text")
            if text:
                out.append(json.loads(text[0]))
    return out


# ---------------------------------------------------------------- the run's recording


def _stage_refs(refs: Mapping[str, Any]) -> list[Ref]:
    """Every artifact of ``refs`` once, in `STAGE_ORDER` (aliases such as ``tour_selection`` dropped)."""
    items: list[Ref] = []
    seen: set[tuple[str, str]] = set()
    for name in refs:
        for r in refs[name] if isinstance(refs[name], list) else [refs[name]]:
            if _is_ref(r) and (r["stage"], r["key"]) not in seen:
                seen.add((r["stage"], r["key"]))
                items.append(r)
    rank = {s: i for i, s in enumerate(STAGE_ORDER)}
    return sorted(items, key=lambda r: (rank.get(r["stage"], len(rank)), r["stage"]))


def assemble_recording(run_dir: str | Path, refs: Mapping[str, Any], *, app_id: str = APP_ID) -> str:
    """Write ``<run_dir>/recording.rrd`` from the segments of ``refs`` and return its path.

    Every artifact's segment is sent once, in stage order, into one recording
    (``app_id``, `run_recording_id`) carrying the default blueprint; a missing
    segment is written first.  What ``refs`` holds beyond artifacts is logged
    directly: legs given as arrays or a ``toolpath.json`` path (a tour without
    a ``toolpath`` artifact), the distance matrix when there is no tour, and
    the run's facts (`tasks.recording.log_meta`).  Written beside and renamed
    into place: a reader sees the previous recording or the new one.
    """
    from rerun.chunk import RrdReader

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    final = run_dir / "recording.rrd"
    ctx = Context(refs)
    has = lambda *keys: all(refs.get(k) is not None for k in keys)  # noqa: E731
    methods = [m for m in METHODS if has(f"select_{m}")]
    store = next((_store_of(r) for r in _stage_refs(refs)), None)
    # a recording of the run folder's own artifacts is the run's; another (``<run>/compare``) gets its own id
    own = store is None or store.resolve() == store_mod.artifacts_dir(run_dir)
    rid = run_recording_id(run_dir) if own else f"{run_recording_id(run_dir.parent)}-{run_dir.name}"
    with _saving(final, app_id, rid, run_dir / f".recording-{uuid.uuid4().hex}.rrd") as rec:
        rec.send_recording_name(run_dir.name)
        rec.send_blueprint(plan_blueprint(methods or METHODS), make_active=True, make_default=True)
        for ref in _stage_refs(refs):
            rec.send_chunks(RrdReader(str(ensure_segment(ref, ctx))).stream())
        if has("tour", "poses", "visibility") and not _is_ref(refs.get("toolpath")):
            chosen = ctx.get("selection")
            if chosen is not None:
                log_tour_path(rec, refs["tour"], refs["poses"], refs["visibility"], chosen,
                                   legs=_legs_from(refs.get("toolpath")),
                                   fov_deg=None if has("masks") else ctx.fov_deg())
        if has("distances") and not has("tour"):
            log_distances(rec, refs["distances"])
        log_meta(rec, refs)
    return str(final)


def check_segments(run_dir: str | Path, lineage: Mapping[str, Any]) -> list[str]:
    """Problems of a run folder's segments against its lineage, in words (read-only).

    Every artifact of ``lineage.json`` must have its segment
    ``artifacts/<stage>-<key>.rrd``, readable, holding the document of exactly
    that artifact (stage, key, content hash); and ``recording.rrd``, when
    present, must hold each artifact's document exactly once.
    """
    root = Path(run_dir)
    problems: list[str] = []
    expected: dict[tuple[str, str], str] = {}
    for a in lineage.get("artifacts", []):
        stage, key, digest = a.get("task"), a.get("key"), a.get("content_hash")
        if (stage, key) in expected:
            continue
        expected[(stage, key)] = digest
        seg = (root / a["path"]).with_suffix(".rrd")
        try:
            docs = segment_docs(seg)
        except FileNotFoundError:
            problems.append(f"{stage} {key}: no recording segment {seg.name}")
            continue
        except Exception as exc:  # noqa: BLE001 (an unreadable file is the finding)
            problems.append(f"{stage} {key}: segment {seg.name} unreadable ({type(exc).__name__}: {exc})")
            continue
        mine = [d for d in docs if d.get("stage") == stage and d.get("key") == key]
        if len(mine) != 1:
            problems.append(f"{stage} {key}: segment {seg.name} holds {len(mine)} documents of its artifact")
        elif mine[0].get("hash") != digest:
            problems.append(f"{stage} {key}: segment {seg.name} was logged from content {str(mine[0].get('hash'))[:12]}, "
                            f"lineage says {str(digest)[:12]}")
    rec = root / "recording.rrd"
    if rec.is_file():
        try:
            docs = segment_docs(rec)
        except Exception as exc:  # noqa: BLE001
            return problems + [f"recording.rrd unreadable ({type(exc).__name__}: {exc})"]
        seen: dict[tuple[str, str], int] = {}
        for d in docs:
            seen[(d.get("stage"), d.get("key"))] = seen.get((d.get("stage"), d.get("key")), 0) + 1
        for (stage, key) in expected:
            n = seen.get((stage, key), 0)
            if n != 1:
                problems.append(f"{stage} {key}: recording.rrd holds its segment {n} times (expected once)")
    return problems


def record_run(run_dir: str, refs: dict[str, Any], *, app_id: str = APP_ID) -> str:
    """Write the run's recording ``<run_dir>/recording.rrd`` and return its path.

    Assembled from the artifacts' recording segments (`assemble_recording`): each
    stage logged its own when it finished; one that is missing is written now.
    The file is written beside it and renamed into place once complete: a
    reader sees the previous recording or the new one, never half of one.
    Artifacts missing from ``refs`` are skipped.

    Parameters
    ----------
    run_dir : the run folder
    refs : artifact references by stage: ``part``, ``samples``, ``seeds``, ``poses``,
        ``validity``, ``visibility``, ``select_greedy``, ``select_weighted``, ``select_annealing``,
        ``select_exact``, ``grid``, ``distances``, ``tour``, ``toolpath``, ``masks``,
        ``diagnosis``; optional ``visibility_chunk`` (list; gives the camera's field of
        view), ``tour_selection`` (the selection the tour orders, default: found by
        lineage); ``toolpath`` may also be the legs as a list of (w, 3) arrays, or the
        path of toolpath.json.  Other keys are ignored.
    app_id : Rerun application id (the blueprint's)

    Returns
    -------
    str : path of the recording

    A rerun from the same references (a fully cached plan) keeps the recording it finds when
    `RECORDING_MANIFEST` says it was assembled from them by this code, the file is the size it
    was written at and every segment is still there: the same bytes, without reading every
    segment and writing the whole file again (the bunny's is 120 MB).
    """
    final = Path(run_dir) / "recording.rrd"
    manifest = Path(run_dir) / RECORDING_MANIFEST
    digest = _recording_digest(run_dir, refs, app_id)
    if digest is not None:
        try:
            old = json.loads(manifest.read_text(encoding="utf-8"))
            if (old.get("digest") == digest and final.stat().st_size == old.get("size")
                    and all(segment_path(r).is_file() for r in _stage_refs(refs))):
                return str(final)
        except (OSError, ValueError, AttributeError):
            pass
    manifest.unlink(missing_ok=True)
    path = assemble_recording(run_dir, refs, app_id=app_id)
    if digest is not None:
        atomic_write_text(manifest, json.dumps({"digest": digest, "size": final.stat().st_size}) + "\n")
    return path


#: beside ``recording.rrd``: the digest of what it was assembled from, and its size
RECORDING_MANIFEST = ".recording.json"


def _recording_digest(run_dir: str | Path, refs: Mapping[str, Any], app_id: str) -> str | None:
    """Digest of everything `assemble_recording` reads: the references (only when they are all
    artifact references, paths or plain values), the run folder's name, the application id and the
    code; None when ``refs`` holds arrays (legs given directly), which are not digested."""
    def plain(v: Any) -> bool:
        if isinstance(v, (list, tuple)):
            return all(plain(x) for x in v)
        if isinstance(v, dict):
            return all(isinstance(k, str) and plain(x) for k, x in v.items())
        return v is None or isinstance(v, (str, int, float, bool))

    if not plain(dict(refs)):
        return None
    from tasks._prefect import stage_code_version

    payload = json.dumps({"refs": refs, "run": Path(run_dir).name, "app_id": app_id,
                          "code": stage_code_version(__name__)}, sort_keys=True)
    return store_mod.hash_bytes(payload.encode())


#: the recording as a Prefect task (never cached: it is cheap and its file is the product)
record_run_task = task(name="record", cache_policy=NO_CACHE, persist_result=False)(record_run)
