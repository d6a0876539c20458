"""Tasks: measurable faces per chunk of viewpoints, and the assembled matrix."""

from __future__ import annotations

import os
import threading

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_mesh, load_scene
from tasks._prefect import current_key, run_logger, stage_task
from viewplan.coverage import viewpoints as vp
from viewplan.constants import REASON_NAMES, REASON_VALID
from viewplan.coverage.reduction import reduce_chunks
from viewplan.coverage.sampling import thin_faces
from viewplan.coverage.visibility import ViewCriteria, build_face_blocks, cast_visibility_chunk

__all__ = ["visibility_chunks", "cast_visibility_chunk_task", "topup_candidates_task", "assemble_visibility_task"]


def visibility_chunks(count: int, chunk: int, start: int = 0) -> list[list[int]]:
    """[start, stop) ranges of valid viewpoints ``start..count``, one per mapped task."""
    return [[s, min(s + chunk, count)] for s in range(start, count, chunk)] or ([[start, start]] if start == 0 else [])


def _test_threads() -> int:
    """Threads of a chunk's geometric tests: two, or one in a process pinned to one core (a Dask worker
    started with ``taskset -c N``: one compute thread; the result does not depend on it)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return min(2, cores)


_BLOCKS: dict[str, object] = {}
_BLOCKS_LOCK = threading.Lock()


def _blocks(part: dict):
    """The part's face blocks, built once per process; safe under the thread runner."""
    with _BLOCKS_LOCK:
        if part["hash"] not in _BLOCKS:
            mesh = load_mesh(part)
            _BLOCKS.clear()
            _BLOCKS[part["hash"]] = build_face_blocks(mesh.triangles_center, mesh.face_normals)
        return _BLOCKS[part["hash"]]


@stage_task("visibility_chunk", retries=2)
def cast_visibility_chunk_task(
    run_dir: str, part: dict, poses: dict, validity: dict, span: list[int], criteria: dict
) -> dict:
    """Measurable faces of valid viewpoints ``span[0]:span[1]``: CSR ``indptr``, ``indices``."""
    key = current_key()
    scene = load_scene(part)
    blocks = _blocks(part)
    valid_index = store.read_artifact(validity, ["valid_index"])["valid_index"][span[0] : span[1]]
    pose = store.read_artifact(poses, ["poses"])["poses"][valid_index]
    with Stopwatch() as sw:
        indptr, indices, stats = cast_visibility_chunk(scene, pose, blocks, ViewCriteria(**criteria),
                                                       threads=_test_threads())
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


def _chunk_stream(chunks: list[dict]):
    """A function returning a fresh iterator over the chunks' CSR pairs, read one at a time."""

    def reopen():
        for c in chunks:
            a = store.read_artifact(c, ["indptr", "indices"])
            yield a["indptr"], a["indices"]

    return reopen


@stage_task("topup")
def topup_candidates_task(
    run_dir: str, part: dict, seeds: dict, poses: dict, validity: dict, chunks: list[dict],
    spacing_mm: float, scan_distance_mm: float, sphere_radius_mm: float, seed: int,
) -> dict:
    """Every face no candidate measures gets a candidate of its own; all candidates in one artifact.

    The faces the chunks leave unmeasured are thinned to ``spacing_mm`` apart
    (`viewplan.coverage.sampling.thin_faces`), each gets its study-rule pose (centroid +
    scanning distance along the normal) and its validity.  The artifact
    ``candidates`` holds every candidate, first round then top-up, in the layouts
    of the ``seeds``, ``poses`` and ``validity`` artifacts (``seed_index``,
    ``seed_point``, ``poses``, ``reason``, ``valid_index``), so it stands for all
    three downstream (the artifact of stage ``topup``); its first ``valid_initial`` valid viewpoints are the
    columns the first-round chunks already cast.
    """
    key = current_key()
    mesh, scene = load_mesh(part), load_scene(part)
    s = store.read_artifact(seeds, ["seed_index", "seed_point"])
    pose = store.read_artifact(poses, ["poses"])["poses"]
    v = store.read_artifact(validity, ["reason", "valid_index"])
    with Stopwatch() as sw:
        count = np.zeros(len(mesh.faces), dtype=np.int64)
        for _, indices in _chunk_stream(chunks)():
            count += np.bincount(indices, minlength=count.size)
        unmeasured = np.flatnonzero(count == 0)
        extra = thin_faces(mesh, unmeasured, spacing_mm, seed=seed)
        extra_point = vp.seed_points_of(mesh, extra)
        extra_pose = vp.compute_poses(mesh, extra, scan_distance_mm=scan_distance_mm)
        extra_reason = vp.check_pose_validity(scene, mesh, extra_pose, extra, sphere_radius_mm=sphere_radius_mm)
    first = int(s["seed_index"].size)
    extra_valid = np.flatnonzero(extra_reason == REASON_VALID).astype(np.int64)
    arrays = {
        "seed_index": np.concatenate([s["seed_index"], extra]).astype(np.int64),
        "seed_point": np.concatenate([s["seed_point"], extra_point]),
        "poses": np.concatenate([pose, extra_pose]),
        "reason": np.concatenate([v["reason"], extra_reason]).astype(np.uint8),
        "valid_index": np.concatenate([v["valid_index"], first + extra_valid]).astype(np.int64),
    }
    reason = arrays["reason"]
    counts = {REASON_NAMES[c]: int((reason == c).sum()) for c in REASON_NAMES}
    ref = store.write_artifact(
        run_dir, "topup", key, arrays,
        params={"spacing_mm": spacing_mm, "scan_distance_mm": scan_distance_mm, "sphere_radius_mm": sphere_radius_mm,
                "seed": seed},
        inputs={"part": part["hash"], "seeds": seeds["hash"], "poses": poses["hash"], "validity": validity["hash"],
                "chunks": "".join(c["hash"] for c in chunks)},
        attrs={"count": int(arrays["seed_index"].size), "unmeasured_faces": int(unmeasured.size), "topup_candidates": int(extra.size),
               "topup_valid": int(extra_valid.size), "first_round_candidates": first,
               "valid_initial": int(v["valid_index"].size), "counts": counts, **sw.attrs()},
        chunks={"poses": (4096, 4, 4)},
    )
    ref["meta"] = {"valid": int(arrays["valid_index"].size), "valid_initial": int(v["valid_index"].size),
                   "topup_valid": int(extra_valid.size), "counts": counts}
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


@stage_task("visibility")
def assemble_visibility_task(
    run_dir: str, part: dict, validity: dict, chunks: list[dict], reach: dict | None = None
) -> dict:
    """The measurability matrix, reduced: faces with the same measuring viewpoints merged into elements.

    Streams over the chunks (never holding the faces x viewpoints matrix) with
    `viewplan.coverage.reduction.reduce_chunks`.  Arrays: ``element_indptr`` (p+1,),
    ``element_indices`` (nnz_e,) int32 (the (e, p) element matrix, CSC; column j is
    valid viewpoint j, i.e. candidate ``viewpoint_candidate[j]``),
    ``face_element`` (f,) int32 (-1: no viewpoint measures the face),
    ``element_area`` (e,) mm^2 (exact sums of quantized face areas),
    ``element_face`` (e,) (lowest face of each element), ``viewpoint_candidate``
    (p,), ``measurable_face`` (f,) bool.  The unreduced matrix is
    ``M[f, j] = E[face_element[f], j]`` (`tasks._io.load_measurable`).

    With a ``reach`` artifact (a robot cell, `tasks.robot.reach_task`) the rows of valid
    viewpoints the arm cannot reach are dropped while streaming: every column is then a
    reachable viewpoint, and ``viewpoint_candidate`` names reachable candidates only.
    """
    key = current_key()
    mesh = load_mesh(part)
    with Stopwatch() as sw:
        area = np.asarray(mesh.area_faces, dtype=np.float64)
        stream = _chunk_stream(chunks)
        valid_index = store.read_artifact(validity, ["valid_index"])["valid_index"]
        nnz = None
        if reach is not None:
            keep = store.read_artifact(reach, ["reachable"])["reachable"]
            if keep.size != valid_index.size:
                raise RuntimeError(f"reach covers {keep.size} viewpoints, validity {valid_index.size}")
            stream = _keep_rows(stream, keep)
            valid_index = valid_index[keep]
            nnz = int(sum(ind.size for _, ind in stream()))
        red = reduce_chunks(stream, faces=len(mesh.faces), face_area=area)
        if valid_index.size != red.matrix.shape[1]:
            raise RuntimeError(f"chunks hold {red.matrix.shape[1]} viewpoints, validity {valid_index.size}")
        seen = red.face_element >= 0
    chunk_attrs = [store.read_attrs(c)["attrs"] for c in chunks]
    stats = {
        "rays_cast": int(sum(a["candidates"] for a in chunk_attrs)),
        "test_seconds": float(sum(a["test_seconds"] for a in chunk_attrs)),
        "cast_seconds": float(sum(a["cast_seconds"] for a in chunk_attrs)),
        "chunk_seconds": float(sum(a["seconds"] for a in chunk_attrs)),
        "span_seconds": float(max(a["finished"] for a in chunk_attrs) - min(a["started"] for a in chunk_attrs)),
    }
    m = red.matrix
    ref = store.write_artifact(
        run_dir, "visibility", key,
        {"element_indptr": m.indptr.astype(np.int64), "element_indices": m.indices.astype(np.int32),
         "face_element": red.face_element, "element_area": red.element_area, "element_face": red.representative,
         "viewpoint_candidate": valid_index, "measurable_face": seen},
        params={}, inputs={"part": part["hash"], "validity": validity["hash"], "chunks": "".join(c["hash"] for c in chunks)},
        attrs={"faces": int(len(mesh.faces)), "viewpoints": int(m.shape[1]),
               "nnz": int(sum(a["measurable"] for a in chunk_attrs)) if nnz is None else nnz,
               "elements": int(m.shape[0]), "element_nnz": int(m.nnz),
               "measurable_area_mm2": float(area[seen].sum()), "area_mm2": float(area.sum()), **stats, **sw.attrs()},
        chunks={"element_indices": (1 << 20,)},
    )
    ref["meta"] = {"viewpoints": int(m.shape[1]), "elements": int(m.shape[0]),
                   "measurable_area_fraction": float(area[seen].sum() / area.sum())}
    return ref
