"""Tasks: measurable faces per chunk of viewpoints, and the assembled matrix."""

from __future__ import annotations

import os
from typing import Callable

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_mesh, load_scene
from tasks.progress import Progress, chunk_reporter
from tasks._prefect import current_key, run_logger, stage_task
from tasks.coverage_samples import measure_blocks, read_units
from viewplan.constants import REASON_NAMES, REASON_TOOL_COLLIDES, REASON_VALID
from viewplan.coverage.reduction import reduce_chunks
from viewplan.coverage.samples import face_values
from viewplan.coverage.visibility import ViewCriteria, cast_visibility_chunk

__all__ = ["visibility_chunks", "chunk_stream", "measure_poses", "cast_visibility_chunk_task", "topup_candidates_task", "assemble_visibility_task"]


def visibility_chunks(count: int, chunk: int, start: int = 0) -> list[list[int]]:
    """[start, stop) ranges of valid viewpoints ``start..count``, one per mapped task."""
    return [[s, min(s + chunk, count)] for s in range(start, count, chunk)] or ([[start, start]] if start == 0 else [])


def _test_threads() -> int:
    """Threads of a chunk's geometric tests: two, or one in a process pinned to one core (a Dask worker
    started with ``taskset -c N``: one compute thread; the result does not depend on it)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return min(2, cores)


@stage_task("visibility_chunk", retries=2)
def cast_visibility_chunk_task(
    run_dir: str, part: dict, poses: dict, validity: dict, span: list[int], criteria: dict, units: dict | None = None
) -> dict:
    """What valid viewpoints ``span[0]:span[1]`` measure: CSR ``indptr``, ``indices`` (faces, or with ``units``
    the coverage samples)."""
    key = current_key()
    scene = load_scene(part)
    blocks = measure_blocks(part, units)
    valid_index = store.read_artifact(validity, ["valid_index"])["valid_index"][span[0] : span[1]]
    pose = store.read_artifact(poses, ["poses"])["poses"][valid_index]
    with Stopwatch() as sw:
        indptr, indices, stats = cast_visibility_chunk(scene, pose, blocks, ViewCriteria(**criteria),
                                                       threads=_test_threads(),
                                                       on_progress=chunk_reporter(run_dir, "visibility_chunk", span))
    run_logger().info(
        "viewpoints %d-%d: %d rays cast, %d measurable pairs, %.2f s",
        span[0], span[1], stats["candidates"], stats["measurable"], sw.seconds,
    )
    return store.write_artifact(
        run_dir, "visibility_chunk", key, {"indptr": indptr, "indices": indices},
        params={"span": span, "criteria": criteria},
        inputs={"part": part["hash"], "poses": poses["hash"], "validity": validity["hash"]},
        attrs={**stats, **sw.attrs()},
    )


def measure_poses(part: dict, poses: np.ndarray, criteria: dict, units: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """What the camera poses ``poses`` (c, 4, 4) mm, part frame, measure, cast as a visibility chunk is:
    CSR ``indptr`` (c + 1,) and ``indices`` (faces, or with ``units`` the coverage samples)."""
    poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    if poses.shape[0] == 0:
        return np.zeros(1, np.int64), np.zeros(0, np.int64)
    indptr, indices, _ = cast_visibility_chunk(load_scene(part), poses, measure_blocks(part, units), ViewCriteria(**criteria),
                                               threads=_test_threads())
    return np.asarray(indptr, np.int64), np.asarray(indices, np.int64)


def chunk_stream(chunks: list[dict], on_chunk: Callable[[int], None] | None = None):
    """A function returning a fresh iterator over the chunks' CSR pairs, read one at a time
    (``on_chunk(i)`` once the reader has taken chunk i and asks for the next: for a progress line)."""

    def reopen():
        for i, c in enumerate(chunks):
            a = store.read_artifact(c, ["indptr", "indices"])
            yield a["indptr"], a["indices"]
            if on_chunk is not None:
                on_chunk(i)

    return reopen


@stage_task("topup")
def topup_candidates_task(
    run_dir: str, part: dict, seeds: dict, poses: dict, validity: dict, chunks: list[dict],
    spacing_mm: float, scan_distance_mm: float, sphere_radius_mm: float, seed: int,
    units: dict | None = None, tilt: dict | None = None,
) -> dict:
    """Every point (face, or with ``units`` coverage sample) no candidate measures gets a candidate of its own.

    `viewplan.coverage.topup.topup_candidates`: the unmeasured points thinned to ``spacing_mm``,
    each with its study-rule pose and, where that is invalid and ``tilt`` (``tilt_deg``,
    ``glance_max_deg``, ``rings``, ``azimuths``) allows, a tilted pose aimed at the same point.  The
    artifact ``candidates`` holds every candidate, first round then top-up, in the layouts of the
    ``seeds``, ``poses`` and ``validity`` artifacts (``seed_index``, ``seed_point``, ``poses``,
    ``reason``, ``valid_index``; ``tilted`` (n,) bool), so it stands for all three downstream (the
    artifact of stage ``topup``); its first ``valid_initial`` valid viewpoints are the columns the
    first-round chunks already cast.
    """
    from viewplan.coverage.topup import topup_candidates

    key = current_key()
    mesh, scene = load_mesh(part), load_scene(part)
    s = store.read_artifact(seeds, ["seed_index", "seed_point"])
    pose = store.read_artifact(poses, ["poses"])["poses"]
    v = store.read_artifact(validity, ["reason", "valid_index"])
    u = read_units(part, units, mesh)
    tilt = tilt or {}
    with Stopwatch() as sw:
        count = np.zeros(u["face"].size, dtype=np.int64)
        for _, indices in chunk_stream(chunks)():
            count += np.bincount(indices, minlength=count.size)
        unmeasured = np.flatnonzero(count == 0)
        extra = topup_candidates(
            scene, mesh, u["point"][unmeasured], u["normal"][unmeasured], u["face"][unmeasured], spacing_mm=spacing_mm,
            scan_distance_mm=scan_distance_mm, sphere_radius_mm=sphere_radius_mm, seed=seed,
            tilt_deg=float(tilt.get("tilt_deg", 0.0)), glance_max_deg=float(tilt.get("glance_max_deg", 90.0)),
            tilt_rings=int(tilt.get("rings", 2)), tilt_azimuths=int(tilt.get("azimuths", 6)),
        )
    first = int(s["seed_index"].size)
    extra_valid = np.flatnonzero(extra.reason == REASON_VALID).astype(np.int64)
    arrays = {
        "seed_index": np.concatenate([s["seed_index"], extra.seed_index]).astype(np.int64),
        "seed_point": np.concatenate([s["seed_point"], extra.seed_point]),
        "poses": np.concatenate([pose, extra.poses]),
        "reason": np.concatenate([v["reason"], extra.reason]).astype(np.uint8),
        "valid_index": np.concatenate([v["valid_index"], first + extra_valid]).astype(np.int64),
        "tilted": np.concatenate([np.zeros(first, dtype=bool), extra.tilted]),
    }
    if units is None and not tilt:
        del arrays["tilted"]  # the study's layout, unchanged
    reason = arrays["reason"]
    counts = {REASON_NAMES[c]: int((reason == c).sum()) for c in REASON_NAMES}
    tilted_valid = int(extra.tilted.sum())
    ref = store.write_artifact(
        run_dir, "topup", key, arrays,
        inputs={"chunks": "".join(c["hash"] for c in chunks)},
        attrs={"count": int(arrays["seed_index"].size), "unmeasured_faces" if units is None else "unmeasured_samples":
               int(unmeasured.size), "topup_points": extra.points, "topup_candidates": int(extra.reason.size),
               "topup_valid": int(extra_valid.size), "topup_tilted_valid": tilted_valid, "first_round_candidates": first,
               "valid_initial": int(v["valid_index"].size), "counts": counts, **sw.attrs()},
        chunks={"poses": (4096, 4, 4)},
    )
    ref["meta"] = {"valid": int(arrays["valid_index"].size), "valid_initial": int(v["valid_index"].size),
                   "topup_valid": int(extra_valid.size), "topup_tilted_valid": tilted_valid, "counts": counts}
    return ref


def _keep_rows(reopen, keep: np.ndarray):
    """The chunk stream with only the rows (viewpoints, in valid-viewpoint order) where ``keep`` holds."""

    def filtered():
        start = 0
        for indptr, indices in reopen():
            rows = indptr.size - 1
            k = keep[start : start + rows]
            start += rows
            counts = np.diff(indptr)[k]
            take = np.repeat(k, np.diff(indptr))
            yield np.r_[0, np.cumsum(counts)].astype(indptr.dtype), indices[take]

    return filtered


#: the cost of a pair in the matrix's pass against the signatures' pass, and of a unit's elements step
#: (sorting the signatures) in pairs of that pass, measured on CTC-01: only for the progress line
_MATRIX_PASS_COST = 1.5
_ELEMENTS_COST = 70.0


def _matrix_progress(run_dir: str, chunks: list[dict], arm: bool, units: int) -> tuple[Progress, Callable[[int], None]]:
    """The visibility matrix's line and its ``on_chunk`` (`chunk_stream`).

    The chunks are read twice (signatures, then the matrix), with an arm once more before: each
    chunk counts its pairs times its pass's cost, and the last pass's first chunk also the
    elements found before it (`_ELEMENTS_COST` a unit)."""
    pairs = [int(store.read_attrs(c)["attrs"]["measurable"]) for c in chunks]
    weights = [1.0] * (3 if arm else 2)
    weights[-1] = _MATRIX_PASS_COST
    elements = _ELEMENTS_COST * units
    bar = Progress("visibility matrix", int(sum(weights) * sum(pairs) + elements), unit="pairs (est.)",
                   stage="visibility", run_dir=run_dir)
    taken, done = [0], [0.0]

    def on_chunk(i: int) -> None:
        at = min(taken[0] // max(len(chunks), 1), len(weights) - 1)  # the pass under way
        done[0] += weights[at] * pairs[i] + (elements if at == len(weights) - 1 and i == 0 else 0.0)
        taken[0] += 1
        bar.update(min(int(done[0]), bar.total - 1))  # a signature collision reads them once more: only the end closes

    return bar, on_chunk


@stage_task("visibility")
def assemble_visibility_task(
    run_dir: str, part: dict, validity: dict, chunks: list[dict], reach: dict | None = None, units: dict | None = None
) -> dict:
    """The measurability matrix, reduced: points with the same measuring viewpoints merged into elements.

    The points (units) are the faces by their centroids, or with ``units`` the coverage
    samples (`tasks.coverage_samples`).  Streams over the chunks (never holding the units x
    viewpoints matrix) with `viewplan.coverage.reduction.reduce_chunks`.  Arrays:
    ``element_indptr`` (p+1,), ``element_indices`` (nnz_e,) int32 (the (e, p) element matrix,
    CSC; column j is valid viewpoint j, i.e. candidate ``viewpoint_candidate[j]``),
    ``unit_element`` (u,) int32 (-1: no viewpoint measures the unit), ``element_area`` (e,)
    mm^2 (exact sums of quantized unit areas), ``element_unit`` (e,) (lowest unit of each
    element), ``viewpoint_candidate`` (p,), ``measurable_unit`` (u,) bool, ``unit_face`` (u,)
    (the face of each unit), and per face, derived by area: ``face_unit`` (f,) (the unit holding
    the largest share of the face: the face's times seen and diagnosis read it),
    ``face_measured_area`` (f,) mm^2, ``measurable_face`` (f,) bool (its ``face_unit`` is
    measurable).  The unreduced matrix is ``M[u, j] = E[unit_element[u], j]``
    (`tasks._io.load_measurable`).

    With a ``reach`` artifact (a robot cell, `tasks.robot.reach_task`) the rows of valid
    viewpoints the arm cannot reach are dropped while streaming: every column is then a
    reachable viewpoint, and ``viewpoint_candidate`` names reachable candidates only; and
    ``part_free_measurable_unit`` (u,) bool holds the units that a valid viewpoint whose camera
    body clears the part measures (the tool-limited bound of any setup over these candidates;
    `tasks.setups.setups_task` adds what the arm alternatives it makes measure).
    """
    key = current_key()
    mesh = load_mesh(part)

    with Stopwatch() as sw:
        u = read_units(part, units, mesh)
        area = np.asarray(u["area"], dtype=np.float64)
        bar, on_chunk = _matrix_progress(run_dir, chunks, reach is not None, area.size)
        with bar:
            stream, valid_index, nnz, limits = _reachable_stream(chunks, validity, reach, area.size, on_chunk)
            red = reduce_chunks(stream, faces=area.size, face_area=area)
            if valid_index.size != red.matrix.shape[1]:
                raise RuntimeError(f"chunks hold {red.matrix.shape[1]} viewpoints, validity {valid_index.size}")
            seen = red.face_element >= 0
            per_face = _per_face(mesh, units, seen)
            bar.finish()
    stats = _chunk_stats(chunks)
    chunk_nnz = stats.pop("nnz")
    m = red.matrix
    ref = store.write_artifact(
        run_dir, "visibility", key,
        {"element_indptr": m.indptr.astype(np.int64), "element_indices": m.indices.astype(np.int32),
         "unit_element": red.face_element, "element_area": red.element_area, "element_unit": red.representative,
         "viewpoint_candidate": valid_index, "measurable_unit": seen, "unit_face": np.asarray(u["face"], np.int64),
         **per_face, **({} if limits is None else {"part_free_measurable_unit": limits["tool_part_free"]})},
        inputs={"chunks": "".join(c["hash"] for c in chunks)},
        attrs={"unit": "faces" if units is None else "samples", "units": int(area.size), "faces": int(len(mesh.faces)),
               "viewpoints": int(m.shape[1]), "nnz": chunk_nnz if nnz is None else nnz,
               "elements": int(m.shape[0]), "element_nnz": int(m.nnz),
               "measurable_area_mm2": float(area[seen].sum()), "area_mm2": float(area.sum()),
               **({} if limits is None else {"no_arm_measurable_area_mm2": float(area[limits["no_arm"]].sum()),
                                             "tool_limited_area_mm2": float(area[limits["tool_free"]].sum()),
                                             "tool_limited_any_setup_area_mm2": float(area[limits["tool_part_free"]].sum())}),
               **stats, **sw.attrs()},
        chunks={"element_indices": (1 << 20,)},
    )
    ref["meta"] = {"viewpoints": int(m.shape[1]), "elements": int(m.shape[0]),
                   "measurable_area_fraction": float(area[seen].sum() / area.sum())}
    return ref


def _reachable_stream(chunks: list[dict], validity: dict, reach: dict | None, units: int,
                      on_chunk: Callable[[int], None] | None = None):
    """The chunks' stream, the valid viewpoints it holds (p,), its nnz (None: the chunks' own) and, with
    ``reach``, the cell's limits: (u,) bool of the units some valid viewpoint measures (the plan without
    the arm) and of those a viewpoint whose camera body is free measures (the tool-limited bound).
    ``on_chunk`` as in `chunk_stream`."""
    stream = chunk_stream(chunks, on_chunk)
    valid_index = store.read_artifact(validity, ["valid_index"])["valid_index"]
    if reach is None:
        return stream, valid_index, None, None
    names = ["reachable", "best_reason"] + (["tool_part_free"] if "tool_part_free" in store.array_names(reach) else [])
    r = store.read_artifact(reach, names)
    keep = r["reachable"]
    if keep.size != valid_index.size:
        raise RuntimeError(f"reach covers {keep.size} viewpoints, validity {valid_index.size}")
    rows_free = {"tool_free": r["best_reason"] != REASON_TOOL_COLLIDES, "tool_part_free": r.get("tool_part_free", keep)}
    seen = np.zeros(units, bool)
    free = {name: np.zeros(units, bool) for name in rows_free}
    nnz = start = 0
    for indptr, indices in stream():
        rows = indptr.size - 1
        per = np.diff(indptr)
        seen[indices] = True
        for name, row_free in rows_free.items():
            free[name][indices[np.repeat(row_free[start : start + rows], per)]] = True
        nnz += int(per[keep[start : start + rows]].sum())
        start += rows
    return _keep_rows(stream, keep), valid_index[keep], nnz, {"no_arm": seen, **free}


def _per_face(mesh, units: dict | None, seen: np.ndarray) -> dict:
    """Per-face figures from the units' measurability, by area: ``face_unit``, ``face_measured_area``,
    ``measurable_face``."""
    face_area = np.asarray(mesh.area_faces, dtype=np.float64)
    if units is None:
        return {"face_unit": np.arange(face_area.size, dtype=np.int64), "face_measured_area": face_area * seen,
                "measurable_face": seen}
    w = store.read_artifact(units, ["face_unit", "face_indptr", "face_sample", "face_weight"])
    measured = face_values(w["face_indptr"], w["face_sample"], w["face_weight"], seen)
    face_unit = np.asarray(w["face_unit"], dtype=np.int64)
    return {"face_unit": face_unit, "face_measured_area": measured, "measurable_face": seen[face_unit]}


def _chunk_stats(chunks: list[dict]) -> dict:
    """Rays cast, test and cast seconds, the chunks' own time and span, and their nnz."""
    chunk_attrs = [store.read_attrs(c)["attrs"] for c in chunks]
    return {
        "nnz": int(sum(a["measurable"] for a in chunk_attrs)),
        "rays_cast": int(sum(a["candidates"] for a in chunk_attrs)),
        "test_seconds": float(sum(a["test_seconds"] for a in chunk_attrs)),
        "cast_seconds": float(sum(a["cast_seconds"] for a in chunk_attrs)),
        "chunk_seconds": float(sum(a["seconds"] for a in chunk_attrs)),
        "span_seconds": float(max(a["finished"] for a in chunk_attrs) - min(a["started"] for a in chunk_attrs)),
    }
