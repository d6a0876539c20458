"""Audit a run folder: re-hash its artifacts against ``lineage.json``, read its recording back.

Read-only: nothing here writes into the run folder, and nothing needs Prefect.

    verify_lineage(run_dir)        every artifact of the lineage: present, complete, bytes match its hash
    read_recording(path)           an index of ``recording.rrd`` (entities, rows, sizes, ``meta/summary``)
    check_recording(lineage, idx)  every stage of the lineage has its entities in the recording
    summary_from_recording(idx)    the run's figures rebuilt from the recorded entities alone
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from rerun_blueprints.paths import Paths, Timelines
from tasks import store

__all__ = [
    "STAGE_ENTITIES",
    "RecordingIndex",
    "load_lineage",
    "verify_lineage",
    "read_recording",
    "check_recording",
    "summary_from_recording",
    "compare_summaries",
]

META_SUMMARY = "meta/summary"  # tasks.recording.META_SUMMARY (not imported: it pulls in the whole logger)

#: stage -> entity paths (or folders) its recording must hold; a stage listed with
#: none is covered through the stage it feeds (its hash is still checked against meta/summary)
STAGE_ENTITIES: dict[str, tuple[str, ...]] = {
    "part": (Paths.PART,),
    "samples": (Paths.SAMPLES,),
    "seeds": (Paths.SEEDS,),
    "poses": (Paths.CANDIDATES,),
    "validity": (Paths.CANDIDATES_VALID,),
    "visibility_chunk": (),
    "visibility": (Paths.COVERAGE,),
    "grid": (Paths.GRID,),
    "distance_rows": (),
    "distances": (Paths.DISTANCE_MATRIX, Paths.TOUR),
    "toolpath": (Paths.TOUR,),
    "mask_chunk": (),
    "tour": (Paths.TOUR,),
    "masks": (Paths.CAMERA_MASK,),
    "diagnosis": (Paths.DIAGNOSIS,),
}


def _expected(stage: str) -> tuple[str, ...] | None:
    """Entity paths of one stage, any of which covers it; None: a stage the audit does not know."""
    if stage in STAGE_ENTITIES:
        return STAGE_ENTITIES[stage]
    if stage.startswith("select_"):
        method = stage.removeprefix("select_")
        return (Paths.selected_poses(method),)
    return None


def _covers(entities: set[str], path: str) -> bool:
    return path in entities or any(e.startswith(path + "/") for e in entities)


# ---------------------------------------------------------------- artifacts


def load_lineage(run_dir: str | Path) -> dict:
    """``lineage.json`` of a run folder.

    Raises
    ------
    FileNotFoundError, ValueError
        No lineage, or it is not valid JSON.
    """
    path = Path(run_dir) / "lineage.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"no lineage.json in {run_dir}: not a finished run folder") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"lineage.json of {run_dir} is not valid JSON: {exc}") from None


def _diagnose(path: Path, expected_hash: str) -> str:
    """Why an artifact fails `store.verify_artifact`, in words."""
    if not path.is_dir():
        return "missing"
    try:
        group = zarr.open_group(str(path), mode="r")
        attrs = dict(group.attrs)
    except Exception as exc:  # noqa: BLE001 (any reading error is the finding)
        return f"unreadable ({type(exc).__name__}: {exc})"
    if not attrs.get("viewplan_complete"):
        return "incomplete (no completion marker)"
    if not store._complete(attrs):
        return "attributes edited (lineage or attrs differ from what the completion marker was written with)"
    recorded = attrs.get("lineage", {}).get("content_hash")
    if recorded != expected_hash:
        return f"its own lineage records hash {str(recorded)[:12]}, lineage.json {expected_hash[:12]}"
    try:
        arrays = {k: np.asarray(group[k][...]) for k in group.array_keys()}
    except Exception as exc:  # noqa: BLE001
        return f"an array cannot be read (truncated or edited?): {type(exc).__name__}: {exc}"
    actual = store.content_hash(arrays)
    return f"content changed: bytes hash to {actual[:12]}, lineage says {expected_hash[:12]}"


def verify_lineage(run_dir: str | Path) -> list[dict]:
    """Re-hash every artifact listed in the run's lineage (deep: every array's bytes).

    Returns
    -------
    list of dict
        Per artifact: ``artifact``, ``task``, ``path``, ``hash`` (lineage's),
        ``ok``, and ``problem`` (None when ok).
    """
    root = Path(run_dir).resolve()
    out = []
    for a in load_lineage(root).get("artifacts", []):
        path = (root / a["path"]).resolve()
        row = {"artifact": a.get("artifact", a.get("task")), "task": a.get("task"), "path": a["path"],
               "hash": a.get("content_hash", ""), "ok": False, "problem": None}
        if not (path.is_relative_to(root) or (Path(a["path"]).parts[:1] == ("artifacts",)
                                              and path.is_relative_to(store.artifacts_dir(root)))):
            row["problem"] = "path leaves the run folder"
        else:
            ref = {"stage": a.get("task"), "key": a.get("key"), "path": str(path), "hash": row["hash"]}
            row["ok"] = store.verify_artifact(ref, deep=True)
            if not row["ok"]:
                row["problem"] = _diagnose(path, row["hash"])
        out.append(row)
    return out


# ---------------------------------------------------------------- the recording


@dataclass
class RecordingIndex:
    """What a recording holds, per entity path (without the leading ``/``)."""

    #: entity -> number of rows logged on a timeline, per timeline
    rows: dict[str, dict[str, int]] = field(default_factory=dict)
    #: entity -> component name -> number of instances in its static row
    static_sizes: dict[str, dict[str, int]] = field(default_factory=dict)
    #: the ``meta/summary`` document, parsed (None if absent)
    meta: dict | None = None

    @property
    def entities(self) -> set[str]:
        return set(self.rows) | set(self.static_sizes)


def read_recording(path: str | Path) -> RecordingIndex:
    """Index a ``.rrd`` file with `rerun.chunk.RrdReader` (streamed; nothing is queried).

    Raises
    ------
    FileNotFoundError
        No recording.
    ValueError
        The file cannot be read as a recording (truncated, not an .rrd).
    """
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no recording: {path}")
    index = RecordingIndex()
    try:
        for chunk in RrdReader(str(path)).stream():
            entity = str(chunk.entity_path).lstrip("/")
            if entity.startswith("__"):
                continue
            timelines = [t for t in chunk.timeline_names]
            if chunk.is_static:
                batch = chunk.to_record_batch()
                sizes = index.static_sizes.setdefault(entity, {})
                for f in batch.schema:
                    if ":" in f.name and batch.num_rows:
                        cell = batch.column(f.name)[batch.num_rows - 1]
                        sizes[f.name] = len(cell) if cell.is_valid and hasattr(cell, "__len__") else 0
                if entity == META_SUMMARY:
                    col = next((f.name for f in batch.schema if f.name.endswith(":text")), None)
                    if col is not None:
                        index.meta = json.loads(batch.column(col)[batch.num_rows - 1][0].as_py())
            for t in timelines:
                per = index.rows.setdefault(entity, {})
                per[t] = per.get(t, 0) + int(chunk.num_rows)
    except (OSError, ValueError, RuntimeError) as exc:
        raise ValueError(f"recording {path} cannot be read: {exc}") from None
    except Exception as exc:  # noqa: BLE001 (rerun raises its own error types for broken files)
        raise ValueError(f"recording {path} cannot be read: {type(exc).__name__}: {exc}") from None
    return index


def check_recording(lineage: dict, index: RecordingIndex) -> list[str]:
    """Problems with the recording's coverage of the lineage's stages (empty: it covers them all).

    Every stage must have its entities (`STAGE_ENTITIES`); with a ``meta/summary``
    document, every artifact's content hash must be the one recorded, so a
    recording left over from other artifacts is caught.
    """
    problems = []
    entities = index.entities
    stages = sorted({a.get("artifact", a.get("task")) for a in lineage.get("artifacts", [])})
    for stage in stages:
        expected = _expected(stage)
        if expected is None:
            if index.meta is None or stage not in index.meta.get("artifacts", {}):
                problems.append(f"stage {stage}: the audit knows no entity for it and the recording has no facts about it")
        elif expected and not any(_covers(entities, p) for p in expected):
            problems.append(f"stage {stage}: none of {', '.join(expected)} is in the recording")
    if index.meta is None:
        problems.append(f"the recording has no {META_SUMMARY} document (a recording without the lineage summary, which older versions did not write): hashes not checked")
        return problems
    recorded = {(name, r["hash"]) for name, rs in index.meta.get("artifacts", {}).items() for r in rs}
    for a in lineage.get("artifacts", []):
        name = a.get("artifact", a.get("task"))
        if (name, a.get("content_hash")) not in recorded:
            problems.append(f"stage {name}: artifact {a['path']} ({a.get('content_hash', '')[:12]}) is not the one recorded")
    return problems


def _static(index: RecordingIndex, entity: str, component: str) -> int | None:
    return index.static_sizes.get(entity, {}).get(component)


def summary_from_recording(index: RecordingIndex) -> dict:
    """The run's figures from the recorded entities (and ``meta/summary``, where present).

    Keys (each only when the recording has what it needs): ``faces``,
    ``samples``, ``seed_faces``, ``valid_viewpoints``, ``dropped`` (reason ->
    count), ``selected`` (method -> count), ``tour_stops``, ``masks``, and
    ``facts`` (the ``meta/summary`` counts per stage).
    """
    out: dict[str, Any] = {}
    faces = _static(index, Paths.PART, "Mesh3D:triangle_indices")
    if faces is None and _static(index, Paths.PART, "Mesh3D:vertex_positions") is not None:
        faces = _static(index, Paths.PART, "Mesh3D:vertex_positions") // 3
    if faces is not None:
        out["faces"] = faces
    for key, entity, comp in (("samples", Paths.SAMPLES, "Points3D:positions"),
                              ("seed_faces", Paths.SEEDS, "Points3D:positions"),
                              ("tour_stops", Paths.TOUR_STOPS, "Points3D:positions")):
        n = _static(index, entity, comp)
        if n is not None:
            out[key] = n
    valid = _static(index, Paths.CANDIDATES_VALID, "Arrows3D:origins")
    prefix = Paths.CANDIDATES_REJECTED + "/"
    dropped = {e.removeprefix(prefix): _static(index, e, "Arrows3D:origins") or 0
               for e in sorted(index.static_sizes) if e.startswith(prefix)}
    if valid is not None or dropped:
        out["valid_viewpoints"] = valid or 0
        out["dropped"] = dropped
    selected = {}
    for entity, per in sorted(index.rows.items()):
        if entity.startswith(Paths.SELECTED + "/") and entity.endswith("/poses"):
            selected[entity.split("/")[2]] = per.get(Timelines.SELECTION_STEP, 0)
    if selected:
        out["selected"] = selected
    if Paths.CAMERA_MASK in index.rows:
        out["masks"] = index.rows[Paths.CAMERA_MASK].get(Timelines.TOUR_STEP, 0)
    if index.meta is not None:
        out["facts"] = index.meta.get("counts", {})
    return out


def compare_summaries(from_recording: dict, summary: dict) -> list[str]:
    """Where the figures rebuilt from the recording disagree with ``summary.json``."""
    problems = []
    # with an arm, summary.json's valid_viewpoints are the reachable ones; the recording's valid
    # candidates are those the reach stage checked (robot.candidates_checked)
    robot = summary.get("robot") if isinstance(summary.get("robot"), dict) else {}
    flat = {**summary, **({"robot.candidates_checked": robot["candidates_checked"]} if "candidates_checked" in robot else {})}
    valid_key = "robot.candidates_checked" if "robot.candidates_checked" in flat else "valid_viewpoints"
    pairs = [("faces", "faces"), ("seed_faces", "seed_faces"), ("valid_viewpoints", valid_key)]
    for rk, sk in pairs:
        if rk in from_recording and sk in flat and int(from_recording[rk]) != int(flat[sk]):
            problems.append(f"{sk}: recording {from_recording[rk]}, summary.json {flat[sk]}")
    greedy = from_recording.get("selected", {}).get("greedy")
    if greedy is not None and "greedy_count" in summary and int(greedy) != int(summary["greedy_count"]):
        problems.append(f"greedy_count: recording {greedy}, summary.json {summary['greedy_count']}")
    return problems
