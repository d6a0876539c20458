"""Why faces are not covered: a reason for every face no valid candidate measures.

A face is measured when some valid candidate passes, for it, the frustum, depth of
view (DoV) and glance tests and the ray from the camera reaches it
(`viewplan.coverage.visibility`).  For a face that no valid candidate measures, the
diagnosis examines the *most promising* poses for it and reports the latest test
that stops them, in the order

    frustum (1) < depth of view (2) < glance (3) < occlusion (4) < pose collides (5)
    < the arm cannot take the pose (6..10, with a robot cell: tool_collides, unreachable,
      joint_limits, singular, arm_collides; `viewplan.constants.DIAGNOSIS_OF_ROBOT_REASON`)
    < measurable only from poses in a sealed void (11: a closed inner cavity's wall)

The poses examined per uncovered face are

- its ``neighbours`` nearest valid candidates by origin to the face centroid, and
  as many nearest to the face's own would-be origin (centroid + d * normal);
- as many nearest candidates dropped because their camera sphere collides or their
  origin is inside the part: if one of them would measure the face (passes every
  test and the ray is free), the face is "5: its nearby poses collide";
- with a robot cell, as many nearest candidates the arm cannot take: if one of them
  would measure the face, the face gets that candidate's reach reason (6..10);
- the face's own would-be pose (the pose it would get if it had been a seed): if
  the scanning distance is inside the DoV, that pose passes the geometric tests by
  construction, so if it collides or is inside the part the face is "5"; if it is
  free but its ray is blocked, "4: occluded"; if it is free and its ray is clear,
  the face is uncovered only because it was not sampled as a seed and no
  neighbouring candidate reaches it: the neighbours decide, and
  ``detail["own_pose_sees"]`` flags it (see `what_would_help`).

A face none of these poses gets past the frustum test (e.g. no valid candidate at
all) is "1: outside every frustum".

`what_would_help` re-runs the cheap tests with one camera setting changed (wider
DoV, larger glance limit, wider field of view) on the same pairs plus a ray cast,
and re-checks the colliding candidates with a smaller sphere: every figure it
reports is computed on those pairs, hence a lower bound of the real gain (a
candidate outside the examined neighbourhood could measure a face too).

Glossary: f faces, s candidate poses, u uncovered faces, r (face, candidate) pairs.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Mapping

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from viewplan.constants import (
    DIAGNOSIS_COLLISION,
    DIAGNOSIS_ENCLOSED,
    DIAGNOSIS_COVERED,
    DIAGNOSIS_DOV,
    DIAGNOSIS_FRUSTUM,
    DIAGNOSIS_GLANCE,
    DIAGNOSIS_NAMES,
    DIAGNOSIS_OCCLUDED,
    DIAGNOSIS_OF_ROBOT_REASON,
    DIAGNOSIS_SLUGS,
    REASON_COLLISION,
    REASON_INSIDE,
    REASON_ENCLOSED,
    REASON_OCCLUDED,
    REASON_VALID,
    diagnosis_tol,
    tol,
)
from viewplan.geometry.raycast import PartScene
from viewplan.coverage.viewpoints import check_pose_validity, compute_poses
from viewplan.coverage.visibility import CODE_DOV, CODE_FRUSTUM, CODE_GLANCE, CODE_PASS, ViewCriteria, criteria_codes
from viewplan._text import fmt_pct

__all__ = ["diagnose_uncovered", "summarise_diagnosis", "what_would_help"]

# a pair's geometric code is used as its diagnosis code: the two numberings must agree
if (CODE_FRUSTUM, CODE_DOV, CODE_GLANCE) != (DIAGNOSIS_FRUSTUM, DIAGNOSIS_DOV, DIAGNOSIS_GLANCE):  # pragma: no cover
    raise ImportError("viewplan.coverage.visibility CODE_* and viewplan.constants DIAGNOSIS_* disagree")

#: marks "no pose" in best-candidate arrays; the face's own would-be pose is -2
NO_CANDIDATE = -1
OWN_POSE = -2


# ---------------------------------------------------------------- pair kernels


def _pair_codes(
    poses: np.ndarray, centroids: np.ndarray, normals: np.ndarray,
    cand: np.ndarray, face: np.ndarray, criteria: ViewCriteria,
) -> np.ndarray:
    """First geometric test each (candidate, face) pair fails; (r,) uint8 `CODE_*`.

    Pairs are grouped by candidate so that the compiled `criteria_codes` (the same
    tests as the visibility stage, boundaries included) runs once per candidate.
    """
    out = np.empty(cand.size, dtype=np.uint8)
    if cand.size == 0:
        return out
    order = np.argsort(cand, kind="stable")
    sorted_cand = cand[order]
    starts = np.flatnonzero(np.r_[True, sorted_cand[1:] != sorted_cand[:-1]])
    ends = np.r_[starts[1:], sorted_cand.size]
    for a, b in zip(starts.tolist(), ends.tolist()):
        idx = order[a:b]  # pairs of candidate sorted_cand[a]
        fi = face[idx]
        out[idx] = criteria_codes(poses[sorted_cand[a]][None], centroids[fi], normals[fi], criteria)[0]
    return out


def _pair_visible(
    scene: PartScene, origins: np.ndarray, centroids: np.ndarray, cand: np.ndarray, face: np.ndarray
) -> np.ndarray:
    """Whether the ray from each candidate's origin reaches its face's centroid; (r,) bool.

    The same test, in the same float32 arithmetic, as `cast_visibility_chunk`.
    """
    if cand.size == 0:
        return np.zeros(0, dtype=bool)
    ray_origin = origins.astype(np.float32)[cand]  # (r, 3)
    ray = centroids.astype(np.float32)[face] - ray_origin
    dist = np.sqrt(np.einsum("ij,ij->i", ray, ray))
    ray /= dist[:, None]
    t_hit, hit_face = scene.cast(ray_origin, ray)
    return (hit_face == face) | (t_hit >= dist * (1.0 - tol.occlusion_rel) - tol.ray_hit_eps)


def _neighbour_pairs(
    origins: np.ndarray, pool: np.ndarray, queries: list[np.ndarray], face_of_query: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """(face, candidate) pairs: the k candidates of ``pool`` nearest to each query point.

    Returns unique pairs, face-major: face (r,) int64, candidate (r,) int64.
    """
    if pool.size == 0 or k < 1 or face_of_query.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    k = min(k, pool.size)
    tree = cKDTree(origins[pool])
    faces, cands = [], []
    for q in queries:
        _, nn = tree.query(q, k=k)  # (u, k)
        nn = np.asarray(nn).reshape(q.shape[0], k)
        faces.append(np.repeat(face_of_query, k))
        cands.append(pool[nn.ravel()])
    face = np.concatenate(faces)
    cand = np.concatenate(cands)
    key = np.unique(face * np.int64(origins.shape[0]) + cand)
    return key // origins.shape[0], key % origins.shape[0]


# ---------------------------------------------------------------- the diagnosis


def _checked_inputs(
    f: int,
    candidate_poses: np.ndarray,
    candidate_reason: np.ndarray,
    seed_index: np.ndarray,
    measurable_face: np.ndarray,
    neighbours: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`diagnose_uncovered`'s inputs as arrays, shapes checked against f faces and s candidates.

    Returns poses (s, 4, 4) float64, candidate_reason (s,) uint8, measurable_face (f,) bool.
    """
    poses = np.asarray(candidate_poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"candidate_poses must be (s, 4, 4), got {poses.shape}")
    s = poses.shape[0]
    candidate_reason = np.asarray(candidate_reason, dtype=np.uint8)
    seed_index = np.asarray(seed_index, dtype=np.int64)
    if candidate_reason.shape != (s,):
        raise ValueError(f"candidate_reason must be (s,) = ({s},), got {candidate_reason.shape}")
    if seed_index.shape != (s,):
        raise ValueError(f"seed_index must be (s,) = ({s},), got {seed_index.shape}")
    measurable_face = np.asarray(measurable_face, dtype=bool)
    if measurable_face.shape != (f,):
        raise ValueError(f"measurable_face must be (f,) = ({f},), got {measurable_face.shape}")
    if neighbours < 1:
        raise ValueError(f"neighbours must be >= 1, got {neighbours}")
    return poses, candidate_reason, measurable_face


def _empty_detail(uncovered_index: np.ndarray) -> dict[str, Any]:
    """`diagnose_uncovered`'s detail before any pair is examined (u uncovered faces, no pairs)."""
    u = uncovered_index.size
    empty = np.zeros(0, np.int64)
    return {
        "uncovered_index": uncovered_index,
        "best_candidate": np.full(u, NO_CANDIDATE, np.int64),
        "own_pose_sees": np.zeros(u, bool),
        "own_pose_reason": np.zeros(u, np.uint8),
        "pair_face": empty, "pair_candidate": empty, "pair_valid": np.zeros(0, bool), "pair_robot": np.zeros(0, bool),
        "pair_code": np.zeros(0, np.uint8), "pair_visible": np.zeros(0, bool),
        "stats": {"pairs": 0, "rays": 0, "inconsistent": 0, "seconds": 0.0},
    }


def _robot_codes() -> np.ndarray:
    """(256,) uint8: the `DIAGNOSIS_*` code of each reach reason (4..8), 0 for every other reason."""
    robot_code = np.zeros(256, np.uint8)
    for r_, d_ in DIAGNOSIS_OF_ROBOT_REASON.items():
        robot_code[r_] = d_
    return robot_code


def _examined_pairs(
    origins: np.ndarray,
    candidate_reason: np.ndarray,
    robot_code: np.ndarray,
    queries: list[np.ndarray],
    uncovered_index: np.ndarray,
    neighbours: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The (face, candidate) pairs examined: nearby valid, colliding and arm-rejected candidates.

    Returns pair_face, pair_cand (r,) int64 (valid pairs first, then colliding, then
    arm-rejected), pair_valid (r,) bool and pair_robot (r,) bool.
    """
    # (r,) pairs with nearby valid candidates, and with nearby candidates dropped for collision
    valid_pool = np.flatnonzero(candidate_reason == REASON_VALID)
    blocked_pool = np.flatnonzero((candidate_reason == REASON_COLLISION) | (candidate_reason == REASON_INSIDE))
    # with a robot cell: candidates the camera could take but the arm cannot (reach reasons 4..8)
    robot_pool = np.flatnonzero(robot_code[candidate_reason] > 0)
    vf, vc = _neighbour_pairs(origins, valid_pool, queries, uncovered_index, neighbours)
    bf, bc = _neighbour_pairs(origins, blocked_pool, queries, uncovered_index, neighbours)
    rf, rc = _neighbour_pairs(origins, robot_pool, queries, uncovered_index, neighbours)
    pair_face = np.concatenate([vf, bf, rf])
    pair_cand = np.concatenate([vc, bc, rc])
    pair_valid = np.r_[np.ones(vf.size, bool), np.zeros(bf.size + rf.size, bool)]
    pair_robot = np.r_[np.zeros(vf.size + bf.size, bool), np.ones(rf.size, bool)]
    return pair_face, pair_cand, pair_valid, pair_robot


def _pair_stages(
    code: np.ndarray, visible: np.ndarray, pair_valid: np.ndarray, pair_robot: np.ndarray, pair_robot_code: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The diagnosis stage each pair reaches, (r,) uint8, and the inconsistent pairs, (r,) bool.

    ``pair_robot_code`` (r,) uint8 is the `DIAGNOSIS_*` code of each pair's reach reason
    (`_robot_codes`).  Inconsistent pairs: a valid candidate that would measure its face.
    """
    passes = code == CODE_PASS
    # stage each pair reaches: 1-3 geometric, 4 passes but ray blocked, 5 would measure but pose collides
    stage = code.astype(np.uint8)
    stage[passes] = DIAGNOSIS_OCCLUDED
    inconsistent_pair = passes & visible & pair_valid
    stage[passes & visible & ~pair_valid] = DIAGNOSIS_COLLISION
    # ... or would measure but the arm cannot take the pose: the reach stage's reason
    robot_sees = passes & visible & pair_robot
    stage[robot_sees] = pair_robot_code[robot_sees]
    # a colliding candidate that fails a test, or whose ray is blocked, says nothing about this face
    stage[~pair_valid & ~(passes & visible)] = 0
    return stage, inconsistent_pair


def _best_pair_per_face(
    stage: np.ndarray, pair_face: np.ndarray, pair_cand: np.ndarray, uncovered_index: np.ndarray, f: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per uncovered face, the highest stage of its pairs, (u,) uint8, and that pair's candidate, (u,) int64.

    Ties go to the first pair, i.e. the lowest candidate id; ``NO_CANDIDATE`` where no pair gets past 0.
    """
    u = uncovered_index.size
    # position of each uncovered face in uncovered_index
    slot = np.full(f, -1, np.int64)
    slot[uncovered_index] = np.arange(u)
    best_stage = np.zeros(u, np.uint8)
    best_cand = np.full(u, NO_CANDIDATE, np.int64)
    if stage.size:
        # per face, the pair with the highest stage (ties: the first, i.e. the lowest candidate id)
        ps = slot[pair_face]
        order = np.lexsort((pair_cand, -stage.astype(np.int64), ps))
        first = np.r_[True, ps[order][1:] != ps[order][:-1]]
        top = order[first]
        best_stage[ps[top]] = stage[top]
        best_cand[ps[top]] = np.where(stage[top] > 0, pair_cand[top], NO_CANDIDATE)
    return best_stage, best_cand


def _own_pose_stages(
    mesh: trimesh.Trimesh,
    scene: PartScene,
    uncovered_index: np.ndarray,
    criteria: ViewCriteria,
    *,
    scan_distance_mm: float,
    sphere_radius_mm: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The faces' own would-be poses (as if each had been a seed): how far each gets.

    Returns own_stage (u,) uint8 `DIAGNOSIS_*` (0: no verdict), own_reason (u,)
    `REASON_*` of the pose, own_sees (u,) bool (valid, and the face is in its DoV).
    """
    own_poses = compute_poses(mesh, uncovered_index, scan_distance_mm=scan_distance_mm)
    own_reason = check_pose_validity(scene, mesh, own_poses, uncovered_index, sphere_radius_mm=sphere_radius_mm)
    own_in_dov = criteria.dov_min_mm <= scan_distance_mm <= criteria.dov_max_mm  # head-on: depth = distance = d
    own_stage = np.zeros(uncovered_index.size, np.uint8)
    if own_in_dov:
        own_stage[(own_reason == REASON_COLLISION) | (own_reason == REASON_INSIDE)] = DIAGNOSIS_COLLISION
        own_stage[own_reason == REASON_OCCLUDED] = DIAGNOSIS_OCCLUDED
        own_stage[own_reason == REASON_ENCLOSED] = DIAGNOSIS_ENCLOSED  # a cavity's wall: only a pose in the void sees it
    else:
        own_stage[own_reason == REASON_VALID] = DIAGNOSIS_DOV
    own_sees = own_in_dov & (own_reason == REASON_VALID)
    return own_stage, own_reason, own_sees


def diagnose_uncovered(
    mesh: trimesh.Trimesh,
    scene: PartScene,
    candidate_poses: np.ndarray,
    candidate_reason: np.ndarray,
    seed_index: np.ndarray,
    measurable_face: np.ndarray,
    criteria: ViewCriteria,
    *,
    sphere_radius_mm: float,
    scan_distance_mm: float,
    neighbours: int = diagnosis_tol.neighbours,
) -> tuple[np.ndarray, dict[str, Any]]:
    """The reason each face no valid candidate measures is not covered.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The part, mm, f faces, outward normals.
    scene : PartScene
        Ray-casting scene of ``mesh``.
    candidate_poses : (s, 4, 4) float
        Every candidate pose (valid or not), part frame, mm, +Z optical axis.
    candidate_reason : (s,) uint8
        `viewplan.constants.REASON_*` of each candidate (0 valid); with a robot cell the
        reach stage's reason (4..8) for candidates the arm cannot take: the nearest of them
        are examined too, and a face one of them would measure gets that reason (6..10).
    seed_index : (s,) int
        Seed face of each candidate.
    measurable_face : (f,) bool
        Faces some valid candidate measures (the ``visibility`` stage's).
    criteria : ViewCriteria
        The camera the visibility stage used.
    sphere_radius_mm, scan_distance_mm : float
        Camera sphere radius and scanning distance, mm (for the faces' own would-be poses).
    neighbours : int
        Valid candidates examined per face nearest to its centroid, and as many
        nearest to its would-be origin (and the same for colliding candidates).

    Returns
    -------
    reason : (f,) uint8
        `viewplan.constants.DIAGNOSIS_*`: 0 for measurable faces.
    detail : dict
        ``uncovered_index`` (u,) int64; ``best_candidate`` (u,) int64, the candidate
        that got furthest (``OWN_POSE`` = -2 for the face's own would-be pose,
        ``NO_CANDIDATE`` = -1); ``own_pose_sees`` (u,) bool, the own pose is valid
        and measures the face (uncovered only for want of a seed there);
        ``own_pose_reason`` (u,) uint8 (`REASON_*` of the own pose);
        ``pair_face``, ``pair_candidate`` (r,) int64 and ``pair_valid`` (r,) bool,
        the pairs examined; ``pair_code`` (r,) uint8 their geometric codes;
        ``pair_visible`` (r,) bool, ray clear (only meaningful where code is 0);
        and ``stats``: pairs, rays, inconsistent (faces a valid neighbour would
        measure although ``measurable_face`` says not: float-borderline cases,
        labelled occluded), seconds.
    """
    t0 = time.perf_counter()
    f = len(mesh.faces)
    poses, candidate_reason, measurable_face = _checked_inputs(
        f, candidate_poses, candidate_reason, seed_index, measurable_face, neighbours
    )
    reason = np.zeros(f, dtype=np.uint8)
    uncovered_index = np.flatnonzero(~measurable_face).astype(np.int64)
    u = uncovered_index.size
    detail = _empty_detail(uncovered_index)
    if u == 0:
        detail["stats"]["seconds"] = time.perf_counter() - t0
        return reason, detail

    centroids = np.asarray(mesh.triangles_center, dtype=np.float64)  # (f, 3)
    normals = np.asarray(mesh.face_normals, dtype=np.float64)  # (f, 3)
    origins = np.ascontiguousarray(poses[:, :3, 3])  # (s, 3)
    own_origin = centroids[uncovered_index] + scan_distance_mm * normals[uncovered_index]  # (u, 3)
    queries = [centroids[uncovered_index], own_origin]

    # (r,) pairs with nearby valid, colliding and (with a robot cell) arm-rejected candidates
    robot_code = _robot_codes()
    pair_face, pair_cand, pair_valid, pair_robot = _examined_pairs(
        origins, candidate_reason, robot_code, queries, uncovered_index, neighbours
    )
    code = _pair_codes(poses, centroids, normals, pair_cand, pair_face, criteria)  # (r,)
    passes = code == CODE_PASS
    visible = np.zeros(code.size, bool)
    visible[passes] = _pair_visible(scene, origins, centroids, pair_cand[passes], pair_face[passes])

    # the stage each pair reaches, and per face the furthest; then the faces' own would-be poses
    stage, inconsistent_pair = _pair_stages(
        code, visible, pair_valid, pair_robot, robot_code[candidate_reason[pair_cand]]
    )
    best_stage, best_cand = _best_pair_per_face(stage, pair_face, pair_cand, uncovered_index, f)
    own_stage, own_reason, own_sees = _own_pose_stages(
        mesh, scene, uncovered_index, criteria, scan_distance_mm=scan_distance_mm, sphere_radius_mm=sphere_radius_mm
    )
    take_own = own_stage > best_stage
    best_stage = np.maximum(best_stage, own_stage)
    best_cand[take_own] = OWN_POSE
    best_stage[best_stage == DIAGNOSIS_COVERED] = DIAGNOSIS_FRUSTUM  # nothing gets past the frustum

    reason[uncovered_index] = best_stage
    inconsistent = np.unique(pair_face[inconsistent_pair]).size
    detail.update(
        best_candidate=best_cand,
        own_pose_sees=own_sees,
        own_pose_reason=own_reason.astype(np.uint8),
        pair_face=pair_face, pair_candidate=pair_cand, pair_valid=pair_valid, pair_robot=pair_robot,
        pair_code=code, pair_visible=visible,
        stats={
            "pairs": int(code.size),
            "rays": int(passes.sum() + u),
            "inconsistent": int(inconsistent),
            "seconds": time.perf_counter() - t0,
        },
    )
    return reason, detail


# ---------------------------------------------------------------- summaries


def _fmt(x: float) -> str:
    return f"{x:g}"


def _region_words(point: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> str:
    """Where a point lies in the bounding box, by thirds per axis: e.g. "+x, -z side" or "centre"."""
    words = []
    for axis, name in enumerate("xyz"):
        span = hi[axis] - lo[axis]
        if span <= 0:
            continue
        t = (point[axis] - lo[axis]) / span
        if t < 1 / 3:
            words.append(f"-{name}")
        elif t > 2 / 3:
            words.append(f"+{name}")
    return ", ".join(words) + " side" if words else "centre"


def summarise_diagnosis(
    reason: np.ndarray,
    face_area: np.ndarray,
    centroids: np.ndarray,
    *,
    labels: np.ndarray | None = None,
    label_names: Mapping[int, str] | None = None,
    cells: int = diagnosis_tol.location_cells,
) -> list[dict[str, Any]]:
    """Area and whereabouts of each reason, largest first.

    Where: the part's bounding box is cut into cubes of side (largest extent /
    ``cells``); ``near_mm`` is the area-weighted centroid of the reason's faces in the
    cube holding most of its area, ``near_share`` that cube's share of the reason's
    area, ``region`` the cube's place in the bounding box by thirds per axis.  This is
    a coarse pointer, not a segmentation: a reason spread over the part has a small
    share.

    Parameters
    ----------
    reason : (f,) uint8, `DIAGNOSIS_*`
    face_area : (f,) float, mm^2
    centroids : (f, 3) float, mm
    labels : (f,) int, optional
        A region per face (e.g. body index); the dominant one is reported.
    label_names : mapping int -> str, optional
        Words for the labels (default "body <i>").
    cells : int
        Cubes along the largest extent.

    Returns
    -------
    list of dict, one per uncovered reason present: ``code``, ``slug``, ``name``,
    ``faces``, ``area_mm2``, ``area_pct`` (of the whole surface), ``centroid_mm``
    (all its faces), ``near_mm``, ``near_share``, ``region``, and with labels
    ``label``, ``label_share``; ``sentence``.
    """
    reason = np.asarray(reason)
    area = np.asarray(face_area, dtype=np.float64)
    centroids = np.asarray(centroids, dtype=np.float64)
    f = reason.shape[0]
    if reason.ndim != 1 or area.shape != (f,) or centroids.shape != (f, 3):
        raise ValueError("reason (f,), face_area (f,) and centroids (f, 3) must agree")
    if labels is not None and np.shape(labels) != (f,):
        raise ValueError(f"labels must be (f,) = ({f},), got {np.shape(labels)}")
    total = float(area.sum())
    if f == 0 or total <= 0:
        return []
    lo, hi = centroids.min(axis=0), centroids.max(axis=0)
    side = max(float((hi - lo).max()), 1e-9) / max(1, cells)
    cell = np.floor((centroids - lo) / side).astype(np.int64)  # (f, 3)
    cell_id = (cell[:, 0] * (cells + 1) + cell[:, 1]) * (cells + 1) + cell[:, 2]
    out = []
    for code in sorted(int(c) for c in np.unique(reason) if c != DIAGNOSIS_COVERED):
        mask = reason == code
        a = area[mask]
        a_sum = float(a.sum())
        w = a / a_sum if a_sum > 0 else np.full(a.size, 1.0 / a.size)
        ids, inv = np.unique(cell_id[mask], return_inverse=True)
        per_cell = np.bincount(inv, weights=w)
        top = int(per_cell.argmax())
        in_top = inv == top
        near = (centroids[mask][in_top] * w[in_top, None]).sum(axis=0) / w[in_top].sum()
        item: dict[str, Any] = {
            "code": code,
            "slug": DIAGNOSIS_SLUGS.get(code, f"reason_{code}"),
            "name": DIAGNOSIS_NAMES.get(code, f"reason {code}"),
            "faces": int(mask.sum()),
            "area_mm2": a_sum,
            "area_pct": 100.0 * a_sum / total,
            "centroid_mm": [float(x) for x in (centroids[mask] * w[:, None]).sum(axis=0)],
            "near_mm": [float(x) for x in near],
            "near_share": float(per_cell[top]),
            "region": _region_words(near, lo, hi),
        }
        where = (f"{100 * item['near_share']:.0f} % of it near "
                 f"({near[0]:.1f}, {near[1]:.1f}, {near[2]:.1f}) mm ({item['region']})")
        if labels is not None:
            lab = np.asarray(labels)[mask]
            lab_ids, lab_inv = np.unique(lab, return_inverse=True)
            share = np.bincount(lab_inv, weights=w)
            j = int(share.argmax())
            key = int(lab_ids[j])
            item["label"] = (label_names or {}).get(key, f"body {key}")
            item["label_share"] = float(share[j])
            where += f", {100 * item['label_share']:.0f} % on {item['label']}"
        item["sentence"] = f"{fmt_pct(item['area_pct'])} % of the surface is {item['name']}, {where}"
        out.append(item)
    out.sort(key=lambda d: -d["area_mm2"])
    return out


# ---------------------------------------------------------------- what would help


def _help_entry(
    change: str, value: Any, faces: np.ndarray, phrase: str, area: np.ndarray, total: float, bound: str = "lower"
) -> dict[str, Any]:
    """One `what_would_help` entry: the faces (r,) gained (repeats allowed), their area, a sentence.

    ``area`` (f,) is the faces' area, mm^2, ``total`` its sum.
    """
    faces = np.unique(faces)
    n, a = int(faces.size), float(area[faces].sum())
    pct = 100.0 * a / total
    more = "up to " if bound == "upper" else ""
    return {"change": change, "value": value, "faces": n, "area_mm2": a, "area_pct": pct, "bound": bound,
            "sentence": f"{phrase} would cover {more}{fmt_pct(pct)} % more of the surface"}


def _camera_changes(
    c: ViewCriteria, dov_widen_mm: float, glance_widen_deg: float, fov_widen_deg: float
) -> list[tuple[str, Any, ViewCriteria, str]]:
    """The camera settings `what_would_help` tests, each widened alone.

    Returns (change, value, changed criteria, phrase) for the depth of view, then the
    glance limit (unless already 90 deg) and the fields of view (unless both at the 179 deg cap).
    """
    dov = ViewCriteria(c.fov_h_deg, c.fov_v_deg, max(0.0, c.dov_min_mm - dov_widen_mm), c.dov_max_mm + dov_widen_mm,
                       c.glance_max_deg, c.radial)
    out = [("camera.dov_min_mm/dov_max_mm", [dov.dov_min_mm, dov.dov_max_mm], dov,
            f"a depth of view of [{_fmt(dov.dov_min_mm)}, {_fmt(dov.dov_max_mm)}] mm")]
    if c.glance_max_deg < 90:
        g = dataclasses.replace(c, glance_max_deg=min(90.0, c.glance_max_deg + glance_widen_deg))
        out.append(("camera.glance_max_deg", g.glance_max_deg, g, f"a glance limit of {_fmt(g.glance_max_deg)} deg"))
    fov_cap = 179.0
    if c.fov_h_deg < fov_cap or c.fov_v_deg < fov_cap:
        fv = dataclasses.replace(c, fov_h_deg=min(fov_cap, c.fov_h_deg + fov_widen_deg),
                                 fov_v_deg=min(fov_cap, c.fov_v_deg + fov_widen_deg))
        out.append(("camera.fov_h_deg/fov_v_deg", [fv.fov_h_deg, fv.fov_v_deg], fv,
                    f"fields of view of {_fmt(fv.fov_h_deg)} x {_fmt(fv.fov_v_deg)} deg"))
    return out


def _faces_measured_with(
    scene: PartScene,
    poses: np.ndarray,
    centroids: np.ndarray,
    normals: np.ndarray,
    origins: np.ndarray,
    face: np.ndarray,
    cand: np.ndarray,
    code0: np.ndarray,
    vis0: np.ndarray,
    changed: ViewCriteria,
) -> np.ndarray:
    """Faces a valid nearby candidate measures under the changed camera.

    ``face``, ``cand`` (r,) are the valid pairs, ``code0`` (r,) uint8 and ``vis0`` (r,)
    bool their codes and rays under the original camera (a ray already cast is reused).
    Returns (g,) int64 face indices, with repeats.
    """
    code = _pair_codes(poses, centroids, normals, cand, face, changed)
    passes = code == CODE_PASS
    known = passes & (code0 == CODE_PASS)  # ray already cast
    vis = np.zeros(code.size, bool)
    vis[known] = vis0[known]
    new = passes & ~known
    vis[new] = _pair_visible(scene, origins, centroids, cand[new], face[new])
    return face[passes & vis]


def _smaller_sphere_faces(
    scene: PartScene,
    mesh: trimesh.Trimesh,
    poses: np.ndarray,
    candidate_reason: np.ndarray,
    seed_index: np.ndarray,
    pf: np.ndarray,
    pc: np.ndarray,
    pv: np.ndarray,
    code0: np.ndarray,
    vis0: np.ndarray,
    sphere_radius_mm: float,
    sphere_factors: tuple[float, ...],
) -> list[tuple[float, np.ndarray]]:
    """Per tested sphere radius (mm), the faces (with repeats) nearby colliding candidates would then measure.

    Only candidates dropped for collision whose pair passes every test with a clear ray
    are re-checked (`check_pose_validity` with the smaller radius).
    """
    would = ~pv & (code0 == CODE_PASS) & vis0
    cand = np.unique(pc[would])
    cand = cand[np.asarray(candidate_reason)[cand] == REASON_COLLISION]
    seeds = np.asarray(seed_index, dtype=np.int64)
    out = []
    for factor in sphere_factors:
        radius = float(sphere_radius_mm) * float(factor)
        ok = np.zeros(poses.shape[0], bool)
        if cand.size:
            r = check_pose_validity(scene, mesh, poses[cand], seeds[cand], sphere_radius_mm=radius)
            ok[cand[r == REASON_VALID]] = True
        out.append((radius, pf[would & ok[pc]]))
    return out


def what_would_help(
    mesh: trimesh.Trimesh,
    scene: PartScene,
    candidate_poses: np.ndarray,
    candidate_reason: np.ndarray,
    seed_index: np.ndarray,
    detail: Mapping[str, Any],
    criteria: ViewCriteria,
    *,
    sphere_radius_mm: float,
    dov_widen_mm: float = diagnosis_tol.dov_widen_mm,
    glance_widen_deg: float = diagnosis_tol.glance_widen_deg,
    fov_widen_deg: float = diagnosis_tol.fov_widen_deg,
    sphere_factors: tuple[float, ...] = diagnosis_tol.sphere_factors,
    own_pose_ok: np.ndarray | None = None,
) -> list[dict[str, Any]]:
    """What one change of the camera would add, computed on the diagnosis's pairs.

    Each change is tested alone against the same (uncovered face, nearby candidate)
    pairs `diagnose_uncovered` examined: the cheap tests with the changed camera and
    a ray cast for the pairs that newly pass.  A smaller sphere is tested by
    re-checking the nearby candidates dropped for collision (`check_pose_validity`
    with the smaller radius) and counting the faces they would then measure.  The
    figures are lower bounds (farther candidates are not examined) and do not add
    up (one face can be gained by several changes).  ``own_pose_sees`` gives an
    upper bound for denser seeding (each such face, made a seed, measures itself).

    Parameters
    ----------
    mesh, scene, candidate_poses, candidate_reason, seed_index, criteria
        As given to `diagnose_uncovered`.
    detail : dict
        Its second result.
    sphere_radius_mm : float
        The camera sphere radius used, mm.
    dov_widen_mm, glance_widen_deg, fov_widen_deg : float
        How much each setting is widened (DoV at both ends, mm; degrees).
    sphere_factors : tuple of float
        Sphere radii tested, as fractions of ``sphere_radius_mm``.
    own_pose_ok : (u,) bool, optional
        A further condition on the uncovered faces' own poses for the seeding entry (with
        a robot cell: the arm can take the pose, `viewplan.robot.reach`).

    Returns
    -------
    list of dict: ``change`` (which setting), ``value`` (the tested value),
    ``faces``, ``area_mm2``, ``area_pct`` (of the whole surface) gained, ``bound``
    ("lower" or "upper") and ``sentence``; largest gain first.
    """
    poses = np.asarray(candidate_poses, dtype=np.float64)
    area = np.asarray(mesh.area_faces, dtype=np.float64)
    total = float(area.sum())
    uncovered = np.asarray(detail["uncovered_index"], dtype=np.int64)
    if uncovered.size == 0 or total <= 0:
        return []
    centroids = np.asarray(mesh.triangles_center, dtype=np.float64)
    normals = np.asarray(mesh.face_normals, dtype=np.float64)
    origins = np.ascontiguousarray(poses[:, :3, 3])
    pf = np.asarray(detail["pair_face"], dtype=np.int64)
    pc = np.asarray(detail["pair_candidate"], dtype=np.int64)
    pv = np.asarray(detail["pair_valid"], dtype=bool)
    code0 = np.asarray(detail["pair_code"], dtype=np.uint8)
    vis0 = np.asarray(detail["pair_visible"], dtype=bool)
    out: list[dict[str, Any]] = []

    # wider depth of view, glance limit, fields of view: the valid pairs re-tested
    for change, value, changed, phrase in _camera_changes(criteria, dov_widen_mm, glance_widen_deg, fov_widen_deg):
        faces = _faces_measured_with(scene, poses, centroids, normals, origins, pf[pv], pc[pv], code0[pv], vis0[pv],
                                     changed)
        out.append(_help_entry(change, value, faces, phrase, area, total))

    # smaller sphere: colliding nearby candidates that would measure a face, re-checked
    for radius, faces in _smaller_sphere_faces(scene, mesh, poses, candidate_reason, seed_index, pf, pc, pv, code0,
                                               vis0, sphere_radius_mm, sphere_factors):
        phrase = f"a camera sphere radius of {_fmt(radius)} mm"
        out.append(_help_entry("camera.sphere_radius_mm", radius, faces, phrase, area, total))

    own = np.asarray(detail["own_pose_sees"], dtype=bool)
    if own_pose_ok is not None:
        own = own & np.asarray(own_pose_ok, dtype=bool)
    out.append(_help_entry(
        "sampling.seed_fraction", "more seeds", uncovered[own],
        "seeding the uncovered faces whose own pose is free (sampling.topup = true; under the study's rule, "
        "a larger sampling.seed_fraction)", area, total, bound="upper"))
    out.sort(key=lambda d: -d["area_mm2"])
    return out
