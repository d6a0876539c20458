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
    stage_finished(stage, args, ref)   hook of `tasks._prefect.stage_task`: write, then show live
    stage_cached(stage, args, ref)     hook of the cache policy on a hit: ensure, then show live
    stream_segment(path, run_dir)      send a segment to the live viewer (``VIEWPLAN_VIEWER_URL``)
    segment_docs(path)                 the ``meta/stages/...`` documents a segment holds
    assemble_recording(run_dir, refs)  ``recording.rrd`` from the run's segments
    check_segments(run_dir, lineage)   what `viewplan audit` finds wrong with them

Every segment holds, besides its entities, a static JSON TextDocument at
``meta/stages/<stage>/<key>`` (`rerun_blueprints.paths.Paths.stage_meta`) naming
the artifact (stage, key, content hash) and where it was written (host, process
id, time): what `viewplan audit` checks against the lineage, and how a test tells
which Dask worker computed a chunk.

Which entities a stage logs (the loggers are the ``log_*`` of `tasks.recording`):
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
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Callable, Mapping

import rerun as rr

from rerun_blueprints.paths import METHODS, Paths
from rerun_blueprints.plan import APP_ID, plan_blueprint
from tasks import recording as logs
from tasks import recording_robot as robot_logs

__all__ = [
    "VIEWER_ENV",
    "segment_path",
    "run_recording_id",
    "Context",
    "write_segment",
    "ensure_segment",
    "stage_finished",
    "stage_cached",
    "stream_segment",
    "segment_docs",
    "assemble_recording",
    "check_segments",
    "live_viewer_url",
    "live_stream",
    "STAGE_ORDER",
]

Ref = Mapping[str, Any]

#: gRPC URL of a live Rerun viewer (``rerun+http://127.0.0.1:9876/proxy``); set by ``viewplan plan --viewer``
VIEWER_ENV = "VIEWPLAN_VIEWER_URL"

#: the order stages appear in a run (segments are assembled in it; unknown stages follow)
STAGE_ORDER: tuple[str, ...] = (
    "part", "samples", "seeds", "poses", "validity", "visibility_chunk", "topup", "reach", "visibility",
    "cover_reduction", *(f"select_{m}" for m in METHODS), "lower_bound", "selection", "diagnosis",
    "grid", "distance_rows", "distances", "tour", "robot_tour", "toolpath", "mask_chunk", "masks",
)

_log = logging.getLogger("viewplan.segments")

#: artifacts that stand for others downstream: the top-up's ``candidates`` holds every candidate in the
#: layouts of the ``seeds``, ``poses`` and ``validity`` artifacts
STANDS_FOR: dict[str, tuple[str, ...]] = {"topup": ("seeds", "poses", "validity")}


def _is_ref(value: Any) -> bool:
    return isinstance(value, Mapping) and {"stage", "key", "path", "hash"} <= value.keys()


def segment_path(ref: Ref) -> Path:
    """``artifacts/<stage>-<key>.rrd``: the segment beside the artifact ``<stage>-<key>.zarr``."""
    return Path(ref["path"]).with_suffix(".rrd")


def run_recording_id(run_dir: str | Path) -> str:
    """The recording id of a run folder: its name (``<stem>-<sha12 of the part>``).

    Derived from the folder alone, so every process writing or streaming a
    segment of the run (a Dask worker, the flow, the audit) agrees on it without
    being told, and the viewer shows one recording per part.
    """
    return f"viewplan-{Path(run_dir).name}"


def _run_dir_of(ref: Ref) -> Path:
    """The run folder of an artifact (``<run_dir>/artifacts/<stage>-<key>.zarr``)."""
    return Path(ref["path"]).parent.parent


# ---------------------------------------------------------------- what a stage can see


class Context:
    """The artifacts a segment logger may read: the stage's own inputs, else found by lineage.

    ``refs`` maps stage names to references (or lists of them: mapped chunks).
    A stage that is not among them is looked up through the lineage: the
    content hashes of the inputs of the known artifacts, transitively, matched
    against the artifacts of the run folder (e.g. the ``seeds`` stage reads only
    ``samples``, whose input is the ``part``).
    """

    def __init__(self, refs: Mapping[str, Any], run_dir: str | Path | None = None) -> None:
        self.refs = {k: v for k, v in refs.items() if v is not None}
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self._index: dict[str, dict] | None = None

    def _artifact_index(self) -> dict[str, dict]:
        """content hash -> {"stage", "key", "path", "hash", "inputs", "params"} of the run folder's artifacts."""
        if self._index is None:
            self._index = {}
            run_dir = self.run_dir or self._guess_run_dir()
            folder = run_dir / "artifacts" if run_dir is not None else None
            for meta in sorted(folder.glob("*.zarr/zarr.json")) if folder is not None and folder.is_dir() else []:
                try:
                    attrs = json.loads(meta.read_text(encoding="utf-8")).get("attributes", {})
                except (OSError, ValueError):
                    continue
                lin = attrs.get("lineage", {})
                if not attrs.get("viewplan_complete") or "content_hash" not in lin:
                    continue
                self._index[lin["content_hash"]] = {
                    "stage": lin["stage"], "key": lin["key"], "path": str(meta.parent), "hash": lin["content_hash"],
                    "inputs": lin.get("inputs", {}), "params": lin.get("params", {}),
                }
        return self._index

    def _guess_run_dir(self) -> Path | None:
        for v in self.refs.values():
            for r in v if isinstance(v, list) else [v]:
                if _is_ref(r):
                    return _run_dir_of(r)
        return None

    def _known(self) -> list[Ref]:
        out = []
        for v in self.refs.values():
            out += [r for r in (v if isinstance(v, list) else [v]) if _is_ref(r)]
        return out

    def get(self, stage: str) -> Ref | None:
        """The artifact of ``stage`` this context descends from (None if there is none)."""
        value = self.refs.get(stage)
        if _is_ref(value):
            return value
        for other, stands in STANDS_FOR.items():
            if stage in stands and _is_ref(self.refs.get(other)):
                return self.refs[other]
        if stage == "selection" and self.refs.get("tour_selection") is not None:
            return self.refs["tour_selection"]
        index = self._artifact_index()
        seen: set[str] = set()
        todo = [r["hash"] for r in self._known()]
        while todo:
            h = todo.pop(0)
            if h in seen:
                continue
            seen.add(h)
            a = index.get(h)
            if a is None:
                continue
            if a["stage"] == stage or stage in STANDS_FOR.get(a["stage"], ()):
                return {k: a[k] for k in ("stage", "key", "path", "hash")}
            todo += list(a["inputs"].values())
        if stage == "selection":
            # the method's own artifact holds the same selection (refs built by hand, or older runs)
            chosen = logs._tour_selection(self.refs) if _is_ref(self.refs.get("tour")) else None
            return chosen[1] if chosen else None
        return None

    def fov_deg(self) -> tuple[float, float]:
        """The camera's field of view, from a visibility chunk's criteria (default: the study's)."""
        chunks = self.refs.get("visibility_chunk") or []
        for c in chunks if isinstance(chunks, list) else [chunks]:
            crit = logs._lineage_params(c).get("criteria", {})
            if "fov_h_deg" in crit:
                return float(crit["fov_h_deg"]), float(crit["fov_v_deg"])
        poses = self.get("poses")
        for a in self._artifact_index().values():
            crit = a["params"].get("criteria", {})
            if a["stage"] == "visibility_chunk" and "fov_h_deg" in crit and (poses is None or a["inputs"].get("poses") == poses["hash"]):
                return float(crit["fov_h_deg"]), float(crit["fov_v_deg"])
        return logs._DEFAULT_FOV_DEG


def _log_selection(rec: rr.RecordingStream, ref: Ref, ctx: Context) -> None:
    part, vis = ctx.get("part"), ctx.get("visibility")
    if part is not None and vis is not None:
        logs.log_selection(rec, part, vis, ref, ref["stage"].removeprefix("select_"), poses=ctx.get("poses"),
                           fov_deg=ctx.fov_deg())


def _log_toolpath(rec: rr.RecordingStream, ref: Ref, ctx: Context) -> None:
    need = [ctx.get(s) for s in ("tour", "poses", "visibility", "selection")]
    if all(n is not None for n in need):
        robot_tour = ctx.refs.get("robot_tour")  # a robot cell: the camera takes the arm's roll per stop
        roll = robot_logs.robot_rolls(robot_tour) if _is_ref(robot_tour) else None
        logs.log_tour_path(rec, *need, legs=logs._legs_from(ref), roll_deg=roll)


def _log_masks(rec: rr.RecordingStream, ref: Ref, ctx: Context) -> None:
    tour, selection = ctx.get("tour"), ctx.get("selection")
    if tour is not None and selection is not None:
        logs.log_masks(rec, ref, tour, selection, poses=ctx.get("poses"))


def _with(*stages: str, fn: Callable) -> Callable[[rr.RecordingStream, Ref, Context], None]:
    """A logger that calls ``fn(rec, *those artifacts, ref)`` when every named stage is known."""

    def log(rec: rr.RecordingStream, ref: Ref, ctx: Context) -> None:
        found = [ctx.get(s) for s in stages]
        if all(f is not None for f in found):
            fn(rec, *found, ref)

    return log


#: stage -> logger(rec, ref, context); stages not listed hold only their document
SEGMENT_LOGGERS: dict[str, Callable[[rr.RecordingStream, Ref, Context], None]] = {
    "part": lambda rec, ref, ctx: logs.log_part(rec, ref),
    "samples": lambda rec, ref, ctx: logs.log_samples(rec, ref, ctx.get("part")),
    "seeds": _with("part", fn=logs.log_seeds),
    "validity": _with("poses", fn=logs.log_validity),
    # the top-up's artifact stands for seeds, poses and validity: it logs all the candidates as those do
    "topup": _with("part", fn=lambda rec, part, ref: (logs.log_seeds(rec, part, ref), logs.log_validity(rec, ref, ref))),
    "visibility": _with("part", fn=logs.log_measurable),
    "diagnosis": _with("part", fn=logs.log_diagnosis),
    "grid": lambda rec, ref, ctx: logs.log_grid(rec, ref),
    "tour": lambda rec, ref, ctx: logs.log_tour_trace(rec, ref, distances=ctx.get("distances")),
    "toolpath": _log_toolpath,
    "masks": _log_masks,
    "reach": _with("poses", fn=robot_logs.log_reach),
    "robot_tour": _with("part", "reach", fn=robot_logs.log_robot_tour),
    **{f"select_{m}": _log_selection for m in METHODS},
}


# ---------------------------------------------------------------- writing


def _stage_doc(ref: Ref) -> dict:
    return {"stage": ref["stage"], "key": ref["key"], "hash": ref["hash"], "host": socket.gethostname(),
            "pid": os.getpid(), "written": time.time()}


@contextmanager
def _saving(final: Path, app_id: str, recording_id: str, tmp: Path | None = None):
    """A recording stream saved beside ``final`` (at ``tmp``) and renamed into place when the
    block ends without error (removed otherwise): a reader sees the old file or the whole new one."""
    tmp = tmp or final.with_name(f".tmp-{final.name}-{uuid.uuid4().hex[:8]}")
    rec = rr.RecordingStream(app_id, recording_id=recording_id)
    try:
        rec.save(tmp)
        yield rec
        rec.flush()
        rec.disconnect()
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
    with _saving(final, APP_ID, run_recording_id(_run_dir_of(ref))) as rec:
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
        stream_segment(path, _run_dir_of(result))
    except Exception as exc:  # noqa: BLE001
        _log.warning("recording segment of %s-%s not written: %s: %s", stage, result.get("key"), type(exc).__name__, exc)


def stage_cached(stage: str, arguments: Mapping[str, Any], ref: Ref) -> None:
    """On a cache hit: make sure the artifact's segment exists, and show it in the live viewer."""
    try:
        path = ensure_segment(ref, Context(_refs_of(arguments, ref), arguments.get("run_dir")))
        stream_segment(path, _run_dir_of(ref))
    except Exception as exc:  # noqa: BLE001
        _log.warning("recording segment of %s-%s not available: %s: %s", stage, ref.get("key"), type(exc).__name__, exc)


# ---------------------------------------------------------------- live viewer

_LIVE_LOCK = threading.Lock()
_LIVE: dict[tuple[str, str], rr.RecordingStream] = {}


def live_stream(url: str, run_dir: str | Path) -> rr.RecordingStream:
    """One stream per process, viewer and run, connected once; the blueprint and name go first."""
    rid = run_recording_id(run_dir)
    with _LIVE_LOCK:
        rec = _LIVE.get((url, rid))
        if rec is None:
            rec = rr.RecordingStream(APP_ID, recording_id=rid)
            rec.connect_grpc(url)
            rec.send_recording_name(Path(run_dir).name)
            rec.send_blueprint(plan_blueprint(METHODS), make_active=False, make_default=True)
            _LIVE[(url, rid)] = rec
        return rec


def stream_segment(path: str | Path, run_dir: str | Path, *, url: str | None = None) -> bool:
    """Send a segment's chunks to the live viewer at ``url`` (default ``$VIEWPLAN_VIEWER_URL``).

    Returns whether anything was sent (False without a viewer).
    """
    url = url or os.environ.get(VIEWER_ENV)
    if not url:
        return False
    from rerun.chunk import RrdReader

    rec = live_stream(url, Path(run_dir))
    rec.send_chunks(RrdReader(str(path)).stream())
    rec.flush()
    return True


def live_viewer_url(target: str | None) -> str:
    """The gRPC URL of the viewer ``viewplan plan --viewer [TARGET]`` streams to.

    ``TARGET`` is a URL (``rerun+http://host:port/proxy``) or a port on
    127.0.0.1; without one, a viewer listening on 127.0.0.1:9876 is used, and
    when none listens there one is spawned (`rerun.spawn`).
    """
    if target and "://" in target:
        return target
    port = int(target) if target else 9876
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    with socket.socket() as s:
        s.settimeout(0.5)
        listening = s.connect_ex(("127.0.0.1", port)) == 0
    if not listening:
        rr.spawn(port=port, connect=False, hide_welcome_screen=True)
    return url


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
    owner = next((_run_dir_of(r) for r in _stage_refs(refs)), run_dir)
    # a recording of the run folder's own artifacts is the run's; another (``<run>/compare``) gets its own id
    rid = run_recording_id(run_dir) if owner.resolve() == run_dir.resolve() else f"{run_recording_id(owner)}-{run_dir.name}"
    with _saving(final, app_id, rid, run_dir / f".recording-{uuid.uuid4().hex}.rrd") as rec:
        rec.send_recording_name(run_dir.name)
        rec.send_blueprint(plan_blueprint(methods or METHODS), make_active=True, make_default=True)
        for ref in _stage_refs(refs):
            rec.send_chunks(RrdReader(str(ensure_segment(ref, ctx))).stream())
        if has("tour", "poses", "visibility") and not _is_ref(refs.get("toolpath")):
            chosen = ctx.get("selection")
            if chosen is not None:
                logs.log_tour_path(rec, refs["tour"], refs["poses"], refs["visibility"], chosen,
                                   legs=logs._legs_from(refs.get("toolpath")),
                                   fov_deg=None if has("masks") else ctx.fov_deg())
        if has("distances") and not has("tour"):
            logs.log_distances(rec, refs["distances"])
        logs.log_meta(rec, refs)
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
