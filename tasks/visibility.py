"""Tasks: measurable faces per chunk of viewpoints, and the assembled matrix."""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_mesh, load_scene
from tasks._prefect import current_key, run_logger, stage_task
from viewplan.visibility import ViewCriteria, assemble_measurable, build_face_blocks, cast_visibility_chunk

__all__ = ["visibility_chunks", "cast_visibility_chunk_task", "assemble_visibility_task"]


def visibility_chunks(count: int, chunk: int) -> list[list[int]]:
    """[start, stop) ranges of valid viewpoints, one per mapped task."""
    return [[s, min(s + chunk, count)] for s in range(0, count, chunk)] or [[0, 0]]


_BLOCKS: dict[str, object] = {}


def _blocks(part: dict):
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
        indptr, indices, stats = cast_visibility_chunk(scene, pose, blocks, ViewCriteria(**criteria))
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


@stage_task("visibility")
def assemble_visibility_task(run_dir: str, part: dict, validity: dict, chunks: list[dict]) -> dict:
    """The (f, p) measurability matrix as CSC arrays ``indptr`` (p+1,), ``indices`` (nnz,).

    Column j is valid viewpoint j, i.e. candidate ``viewpoint_candidate[j]``.
    """
    key = current_key()
    mesh = load_mesh(part)
    with Stopwatch() as sw:
        parts = [store.read_artifact(c, ["indptr", "indices"]) for c in chunks]
        m = assemble_measurable([(p["indptr"], p["indices"]) for p in parts], len(mesh.faces))
        valid_index = store.read_artifact(validity, ["valid_index"])["valid_index"]
        area = np.asarray(mesh.area_faces)
        seen = np.zeros(m.shape[0], dtype=bool)
        seen[m.indices] = True
    chunk_attrs = [store.read_attrs(c)["attrs"] for c in chunks]
    stats = {
        "rays_cast": int(sum(a["candidates"] for a in chunk_attrs)),
        "test_seconds": float(sum(a["test_seconds"] for a in chunk_attrs)),
        "cast_seconds": float(sum(a["cast_seconds"] for a in chunk_attrs)),
        "chunk_seconds": float(sum(a["seconds"] for a in chunk_attrs)),
        "span_seconds": float(max(a["finished"] for a in chunk_attrs) - min(a["started"] for a in chunk_attrs)),
    }
    ref = store.write_artifact(
        run_dir, "visibility", key,
        {"indptr": m.indptr.astype(np.int64), "indices": m.indices.astype(np.int32), "viewpoint_candidate": valid_index,
         "measurable_face": seen},
        params={}, inputs={"part": part["hash"], "validity": validity["hash"], "chunks": "".join(c["hash"] for c in chunks)},
        attrs={"faces": int(m.shape[0]), "viewpoints": int(m.shape[1]), "nnz": int(m.nnz),
               "measurable_area_mm2": float(area[seen].sum()), "area_mm2": float(area.sum()), **stats, **sw.attrs()},
        chunks={"indices": (1 << 20,)},
    )
    ref["meta"] = {"viewpoints": int(m.shape[1]), "measurable_area_fraction": float(area[seen].sum() / area.sum())}
    return ref
