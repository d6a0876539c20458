"""Part setups and placement: the poses the part can rest in on the
table, one viewpoint selection across setups, and a search for the part's place on the table.

Pure functions (numpy, scipy, trimesh); the reach and the cycle time they need come in as data
(coverage matrices) or as a callback (``evaluate``), so nothing here runs the arm itself.

* :func:`candidate_setups` - the part as given (setup 0), its stable resting poses
  (``trimesh.poses.compute_stable_poses`` on a bounded convex hull) and their turns about the
  table's normal, as :class:`SetupPose` (rotation part frame -> resting frame, roll/pitch/yaw
  as :func:`viewplan.robot.config.pose_from_xyz_rpy` reads them);
* :func:`rpy_from_matrix` - the inverse of that convention;
* :func:`select_across_setups` - which setups to open and which of their candidates to take:
  measured area first, then viewpoints x ``viewpoint_cost`` + ``setup_cost`` per extra setup;
* :func:`search_placement` - a deterministic grid, then pattern, search of the part's position
  and yaw, never worse than the default placement.

Glossary: u coverage units, c_k candidates (columns) of setup k, o open setups, e evaluations.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import scipy.sparse as sp
import scipy.spatial
import trimesh

from viewplan.robot.config import pose_from_xyz_rpy
from viewplan.selection.greedy import select_greedy

__all__ = [
    "SetupPose",
    "SetupSelection",
    "PlacementTrial",
    "PlacementResult",
    "candidate_setups",
    "rpy_from_matrix",
    "select_across_setups",
    "search_placement",
    "DEFAULT_YAW_TURNS_DEG",
    "MIN_STABLE_PROBABILITY",
]

# --- constants (one place) -----------------------------------------------------------------
#: turns of each resting pose about the table's normal (deg) offered as setups
DEFAULT_YAW_TURNS_DEG = (0.0, 90.0, 180.0, 270.0)
#: stable poses less probable than this are not offered (the as-given pose always is)
MIN_STABLE_PROBABILITY = 0.02
#: the convex hull handed to compute_stable_poses keeps at most the support points of this many
#: directions (its cost is ~0.3 ms per hull face: 80 k faces took 30 s, 1 k take 0.3 s)
STABLE_HULL_DIRECTIONS = 400
#: parts with more vertices than this keep one per cell of a grid HULL_GRID_CELLS across the part
#: before the hull (an inner hull within 1/HULL_GRID_CELLS of the part's size)
HULL_EXACT_MAX_VERTICES = 50_000
HULL_GRID_CELLS = 64
#: points per block when finding the support points (memory bound)
SUPPORT_CHUNK = 4096
#: resting poses whose up directions are within this angle are one pose (deg): a smooth part's
#: hull rests on several facets near one pole (an ellipsoid's at 2 and 9 deg from its axis)
SAME_REST_DEG = 10.0
#: decimals kept in roll/pitch/yaw (deg): 90.00000000000001 reads 90.0, -0.0 reads 0.0
RPY_DECIMALS = 9
#: |sin(pitch)| above 1 - this is gimbal lock: roll is set to 0 and yaw carries the rotation
GIMBAL_EPS = 1e-9
#: two setup sets whose areas differ by at most this fraction of the total area measure "the same"
SETUP_AREA_TIE_FRACTION = 1e-9
#: most sets of setups whose union area is computed; above it only the setups with the largest
#: area beyond setup 0 are combined (a work limit)
MAX_SETUP_SUBSETS = 2048
#: most equal-area sets of setups for which a selection is built and costed (a work limit)
MAX_SETUP_SETS_COSTED = 16
#: two placements whose areas differ by at most this fraction of the best area tie on area
PLACEMENT_AREA_TIE_FRACTION = 1e-3
#: share of the evaluation budget spent on the grid (the rest on refinement)
PLACEMENT_GRID_SHARE = 0.75
#: refinement halves its step down to this fraction of ``step_mm``
PLACEMENT_MIN_STEP_FRACTION = 0.25
#: positions closer than this (mm) are the same placement (never evaluated twice)
PLACEMENT_SAME_MM = 1e-6


# --- setups: the part's resting poses ------------------------------------------------------


@dataclass(frozen=True)
class SetupPose:
    """One way the part rests on the table.

    Attributes
    ----------
    rotation : (3, 3) float
        Part frame -> resting frame (table normal = +z); the placement's anchor then sets the
        translation (``part_anchor = "bottom"`` puts the rotated part on the table).
    part_rpy_deg : (3,) float
        Roll, pitch, yaw (deg) of ``rotation`` as ``pose_from_xyz_rpy`` reads them, i.e. the
        ``robot.part_rpy_deg`` that places the part so.
    probability : float
        Quasi-static probability of the resting pose (trimesh); 0.0 when the pose as given is
        not a stable pose (a fixture holds it).
    label : str
        ``"as given"``, ``"as given, turned 90 deg"``, ``"stable pose 2"``, ``"stable pose 2, turned 90 deg"``.
    """

    rotation: np.ndarray
    part_rpy_deg: tuple[float, float, float]
    probability: float
    label: str


def rpy_from_matrix(rotation) -> np.ndarray:
    """Roll, pitch, yaw (deg) of a rotation ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

    The inverse of :func:`viewplan.robot.config.pose_from_xyz_rpy`: pitch in [-90, 90],
    roll and yaw in (-180, 180]; at gimbal lock (pitch = +-90) roll is 0.

    Parameters
    ----------
    rotation : (3, 3) float
        A rotation matrix (or the (4, 4) pose holding one).

    Returns
    -------
    (3,) float
        ``(roll, pitch, yaw)``, deg, rounded to ``RPY_DECIMALS``.
    """
    R = np.asarray(rotation, float)
    if R.shape == (4, 4):
        R = R[:3, :3]
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"rotation must be a finite (3, 3) matrix, got shape {R.shape}")
    s = float(np.clip(-R[2, 0], -1.0, 1.0))
    pitch = math.asin(s)
    if abs(s) > 1.0 - GIMBAL_EPS:
        roll, yaw = 0.0, math.atan2(-R[0, 1], R[1, 1])
    else:
        roll, yaw = math.atan2(R[2, 1], R[2, 2]), math.atan2(R[1, 0], R[0, 0])
    out = np.round(np.degrees([roll, pitch, yaw]), RPY_DECIMALS) + 0.0
    out[out <= -180.0] += 360.0
    return out


def _rotation_z(yaw_deg: float) -> np.ndarray:
    return pose_from_xyz_rpy((0.0, 0.0, 0.0), (0.0, 0.0, yaw_deg))[:3, :3]


def _support_index(points: np.ndarray, n_directions: int) -> np.ndarray:
    """Indices (<= n_directions,) of the points farthest along each of ``n_directions`` fixed,
    evenly spread directions (a Fibonacci sphere): corners of the points' convex hull."""
    i = np.arange(n_directions) + 0.5
    z = 1.0 - 2.0 * i / n_directions
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(1.0 - z * z)
    directions = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])  # (d, 3)
    best = np.full(n_directions, -np.inf)
    best_index = np.zeros(n_directions, np.int64)
    for lo in range(0, len(points), SUPPORT_CHUNK):
        reach = directions @ points[lo:lo + SUPPORT_CHUNK].T  # (d, chunk)
        j = np.argmax(reach, axis=1)
        value = reach[np.arange(n_directions), j]
        better = value > best
        best[better], best_index[better] = value[better], j[better] + lo
    return np.unique(best_index)


def _bounded_hull(vertices: np.ndarray) -> trimesh.Trimesh:
    """The convex hull, exact up to ``STABLE_HULL_DIRECTIONS`` corners, else the hull of the corners
    extreme along that many fixed directions (an inner hull: deterministic, bounded cost). Over
    ``HULL_EXACT_MAX_VERTICES`` vertices, one vertex (the first) per cell of a grid ``HULL_GRID_CELLS`` cells
    across the part (qhull on the 160 k points of an ellipsoid took 5 s)."""
    if len(vertices) > HULL_EXACT_MAX_VERTICES:
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        cell = max(float((hi - lo).max()) / HULL_GRID_CELLS, np.finfo(float).tiny)
        ijk = np.floor((vertices - lo) / cell).astype(np.int64)  # (v, 3) in [0, HULL_GRID_CELLS]
        _, first = np.unique((ijk[:, 0] * (HULL_GRID_CELLS + 1) + ijk[:, 1]) * (HULL_GRID_CELLS + 1) + ijk[:, 2],
                             return_index=True)
        vertices = vertices[np.sort(first)]
    corners = vertices[scipy.spatial.ConvexHull(vertices).vertices]  # (h, 3) hull corners (qhull)
    if len(corners) > STABLE_HULL_DIRECTIONS:
        corners = corners[_support_index(corners, STABLE_HULL_DIRECTIONS)]
    return trimesh.convex.convex_hull(corners)


def _centre_of_mass(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """(3,) centre of mass of the closed surface at uniform density (divergence theorem: signed
    tetrahedra from the origin), or None when it encloses no volume."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))  # (f, 3) each
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0  # (f,) signed
    total = float(volume.sum())
    if not abs(total) > np.finfo(float).eps * float(np.abs(volume).sum()):
        return None
    return (volume[:, None] * (a + b + c)).sum(axis=0) / (4.0 * total)


def _stable_rests(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stable resting rotations (r, 3, 3) and their probabilities (r,), most probable first.

    ``compute_stable_poses`` with sigma 0 and one sample (no randomness) on the bounded hull,
    about the part's centre of mass (uniform density; the hull's when the part's is not strictly
    inside the hull, e.g. an open surface). Empty when neither is (trimesh would loop forever).
    """
    empty = np.zeros((0, 3, 3)), np.zeros(0)
    try:
        hull = _bounded_hull(vertices)
    except (scipy.spatial.QhullError, ValueError):  # a flat or degenerate part: only the given pose
        return empty
    centres = [c for c in (_centre_of_mass(vertices, faces), hull.center_mass) if c is not None]
    inside = [c for c in centres if np.all(np.einsum("ij,ij->i", c - hull.triangles_center, hull.face_normals) < 0)]
    if not inside or hull.volume <= 0:
        return empty
    transforms, probs = trimesh.poses.compute_stable_poses(hull, center_mass=inside[0], sigma=0.0, n_samples=1, seed=0)
    if len(probs) == 0:
        return empty
    rotations = np.asarray(transforms)[:, :3, :3]
    probs = np.asarray(probs, float)
    up = np.round(rotations[:, 2, :], 6)  # (r, 3) part-frame direction turned to the table's +z
    order = np.lexsort((up[:, 2], up[:, 1], up[:, 0], -np.round(probs, 12)))
    kept: list[int] = []  # merge each pose into a more probable one within SAME_REST_DEG
    merged = probs.copy()
    for i in order:
        near = [k for k in kept if rotations[k, 2] @ rotations[i, 2] >= math.cos(math.radians(SAME_REST_DEG))]
        if near:
            merged[near[0]] += probs[i]
        else:
            kept.append(int(i))
    kept.sort(key=lambda k: (-round(merged[k], 12), tuple(up[k])))
    return rotations[kept], merged[kept]


def candidate_setups(
    vertices_mm,
    faces,
    *,
    max_candidates: int,
    given_rpy_deg: Sequence[float] = (0.0, 0.0, 0.0),
    yaw_turns_deg: Sequence[float] = DEFAULT_YAW_TURNS_DEG,
    min_probability: float = MIN_STABLE_PROBABILITY,
) -> list[SetupPose]:
    """The setups the planner may use: the part as given, its stable resting poses, their turns.

    Setup 0 is always the part as given (``given_rpy_deg``, the configured ``part_rpy_deg``;
    the main pipeline's plan), unturned. The stable poses come from
    ``trimesh.poses.compute_stable_poses`` on the convex hull (bounded: at most
    ``STABLE_HULL_DIRECTIONS`` corners, see ``_bounded_hull``, so a 1 M-face part costs about what
    a small one does, ~1 s), with sigma 0 and one sample: deterministic. Resting poses within
    ``SAME_REST_DEG`` of a more probable one are merged into it (probabilities added). The
    resting pose nearest the part as given, if within ``SAME_REST_DEG`` (up directions), is the
    given pose and lends it its probability (else 0.0). Each resting pose is offered turned by
    every ``yaw_turns_deg`` about the table's normal (``Rz(turn) @ rotation``). Order: setup 0,
    then turn-major: every other resting pose unturned (by probability descending, ties by their
    up direction), then every resting pose (the given one first) at the next turn, and so on, so
    that a short list favours new resting faces (what shows the bottom) over turns (what helps
    reach). Stable poses less probable than ``min_probability`` are left out; the list is cut
    at ``max_candidates``.

    Parameters
    ----------
    vertices_mm : (v, 3) float
        The part's vertices in its own frame, mm.
    faces : (f, 3) int
        Its triangles.
    max_candidates : int
        Most setups returned, setup 0 included (each costs a reach run); >= 1.
    given_rpy_deg : (3,) float
        Roll, pitch, yaw (deg) of the part as given on the table.
    yaw_turns_deg : sequence of float
        Turns about the table's normal (deg); 0 is the pose itself.
    min_probability : float
        Stable poses less probable than this are not offered.

    Returns
    -------
    list of SetupPose
        ``1 <= len <= max_candidates``; element 0 is the part as given.
    """
    v = np.asarray(vertices_mm, float)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or not np.all(np.isfinite(v)):
        raise ValueError(f"vertices_mm must be finite (v >= 4, 3), got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"faces must be (f, 3) indices into vertices_mm, got shape {f.shape}")
    if max_candidates < 1:
        raise ValueError(f"max_candidates must be >= 1, got {max_candidates}")
    given = pose_from_xyz_rpy((0.0, 0.0, 0.0), tuple(given_rpy_deg))[:3, :3]
    rotations, probs = _stable_rests(v, f.astype(np.int64))
    # (r,) angle between each stable pose's up direction (part frame) and the given one's
    cos = rotations[:, 2, :] @ given[2, :]
    same = np.zeros(len(probs), bool)
    if len(probs) and cos.max() >= math.cos(math.radians(SAME_REST_DEG)):
        same[int(np.argmax(cos))] = True  # the nearest resting pose is the given one
    given_prob = float(probs[same].sum())
    rests = [(given_prob, given, "as given")]  # then the other stable poses, most probable first
    rests += [(float(p), R, f"stable pose {r + 2}") for r, (R, p) in enumerate(zip(rotations[~same], probs[~same]))
              if p >= min_probability]
    out = [SetupPose(given, tuple(float(a) for a in given_rpy_deg), given_prob, "as given")]
    for turn, (prob, R, name) in itertools.product([float(t) for t in yaw_turns_deg] or [0.0], rests):
        if turn % 360.0 == 0.0 and name == "as given":
            continue  # setup 0, already in
        turned = _rotation_z(turn) @ R
        label = name if turn % 360.0 == 0.0 else f"{name}, turned {turn:g} deg"
        out.append(SetupPose(turned, tuple(float(a) for a in rpy_from_matrix(turned)), prob, label))
    return out[:max_candidates]


# --- one selection across setups -----------------------------------------------------------


@dataclass(frozen=True)
class SetupSelection:
    """The viewpoints of every setup and what they measure.

    Attributes
    ----------
    setup_index : (o,) int
        The setups used, in opening order: 0, then each by the area it adds (largest first).
    columns : tuple of (k_s,) int
        Per setup (``len(covers)`` entries, empty when unused), its selected columns, ascending.
    area_added : (o,) float
        Area each setup of ``setup_index`` adds to those before it; sums to ``measured_area``.
    unmeasured_index : (w,) int
        Units no selected column measures, ascending.
    measured_area : float
        Weight of the measured units.
    cost : float
        ``viewpoint_cost * viewpoints + setup_cost * (o - 1)``.
    """

    setup_index: np.ndarray
    columns: tuple[np.ndarray, ...]
    area_added: np.ndarray
    unmeasured_index: np.ndarray
    measured_area: float
    cost: float


def _check_covers(covers, weight) -> tuple[list[sp.csc_matrix], np.ndarray]:
    w = np.asarray(weight, float)
    if w.ndim != 1 or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("weight must be a finite, non-negative (u,) array")
    if len(covers) == 0:
        raise ValueError("covers is empty: setup 0 is needed")
    out = []
    for k, cover in enumerate(covers):
        if cover.ndim != 2 or cover.shape[0] != len(w):
            raise ValueError(f"covers[{k}] must be (u={len(w)}, c), got shape {cover.shape}")
        out.append(sp.csc_matrix(cover, dtype=bool))
    return out, w


def _greedy_cover(matrix: sp.csc_matrix, weight: np.ndarray, covered: np.ndarray) -> list[int]:
    """Weighted greedy max coverage of the units not yet ``covered`` (u,): `select_greedy` on their rows
    (columns by the unmeasured weight they add, largest first, ties by lowest index, until none adds any)."""
    rest = ~np.asarray(covered, bool)
    return [int(j) for j in select_greedy(sp.csc_array(matrix[rest]), np.asarray(weight, float)[rest]).selected_index]


def _drop_redundant(matrix: sp.csc_matrix, chosen: list[int], fixed: int) -> list[int]:
    """Drop, last chosen first, every column whose units all stay measured by the others; the
    first ``fixed`` columns of ``chosen`` are kept whatever they cover."""
    counts = np.zeros(matrix.shape[0], np.int64)
    for j in chosen:
        counts[matrix.indices[matrix.indptr[j]:matrix.indptr[j + 1]]] += 1
    keep = list(chosen)
    for position in range(len(chosen) - 1, fixed - 1, -1):
        rows = matrix.indices[matrix.indptr[chosen[position]]:matrix.indptr[chosen[position] + 1]]
        if np.all(counts[rows] >= 2):
            counts[rows] -= 1
            keep.pop(position)
    return keep


def _setup_sets(coverable: np.ndarray, weight: np.ndarray, *, max_setups: int,
                threshold: float) -> list[tuple[int, ...]]:
    """Sets of setups (0 first, ascending) measuring the most area, each extra setup adding at least
    ``threshold`` (and > 0) that the others of its set cannot measure; smallest sets first, at most
    ``MAX_SETUP_SETS_COSTED``. ``coverable`` is (n, u) bool: the units each setup can measure."""
    beyond = (coverable[1:] & ~coverable[0]) @ weight  # (n - 1,) area each adds to setup 0 alone
    eligible = [k + 1 for k in np.argsort(-beyond, kind="stable") if beyond[k] >= threshold and beyond[k] > 0]
    size = min(max_setups - 1, len(eligible))
    while len(eligible) > size and sum(math.comb(len(eligible), j) for j in range(size + 1)) > MAX_SETUP_SUBSETS:
        eligible.pop()  # work limit: combine only the setups adding the most to setup 0
    scored = []
    for extra in itertools.chain.from_iterable(itertools.combinations(sorted(eligible), j) for j in range(size + 1)):
        members = (0, *extra)
        union = coverable[list(members)].any(axis=0)
        area = float(weight[union].sum())
        least = max(threshold, np.finfo(float).tiny)  # each extra setup adds this much the others cannot
        unique_ok = all(area - float(weight[coverable[[m for m in members if m != k]].any(axis=0)].sum()) >= least
                        for k in extra)
        if unique_ok:
            scored.append((area, members))
    best = max(area for area, _ in scored)
    tie = SETUP_AREA_TIE_FRACTION * max(float(weight.sum()), np.finfo(float).tiny)
    sets = sorted((members for area, members in scored if area >= best - tie), key=lambda m: (len(m), m))
    return sets[:MAX_SETUP_SETS_COSTED]


def _select_in(covers, weight, members, first_selection) -> list[np.ndarray]:
    """Greedy selection plus redundancy elimination over the columns of ``members`` (setup 0 first,
    its ``first_selection`` fixed); per member, its selected columns."""
    matrix = sp.hstack([covers[k] for k in members], format="csc")
    offsets = np.cumsum([0] + [covers[k].shape[1] for k in members])
    fixed = [] if first_selection is None else [int(j) for j in first_selection]
    covered = np.zeros(len(weight), bool)
    for j in fixed:
        covered[matrix.indices[matrix.indptr[j]:matrix.indptr[j + 1]]] = True
    chosen = fixed + _greedy_cover(matrix, weight, covered)  # a fixed column adds nothing: never chosen again
    kept = np.asarray(_drop_redundant(matrix, chosen, len(fixed)), np.int64)
    return [np.sort(kept[(kept >= lo) & (kept < hi)] - lo) for lo, hi in zip(offsets[:-1], offsets[1:])]


def _opening_order(covers, weight, picks: dict[int, np.ndarray]) -> tuple[list[int], list[float], np.ndarray]:
    """Setups used (0 first, then by the area each adds, largest first, ties by index), that area,
    and the (u,) measured mask."""
    masks = {k: np.asarray(covers[k][:, cols].sum(axis=1)).ravel() > 0 for k, cols in picks.items()}
    measured = masks[0].copy()
    order, added = [0], [float(weight[masks[0]].sum())]
    rest = sorted(k for k, cols in picks.items() if k != 0 and len(cols))
    while rest:
        gains = [float(weight[masks[k] & ~measured].sum()) for k in rest]
        k = rest.pop(int(np.argmax(gains)))
        order.append(k)
        added.append(max(gains))
        measured |= masks[k]
    return order, added, measured


def select_across_setups(
    covers: Sequence[sp.spmatrix],
    weight,
    *,
    setup_cost: float,
    viewpoint_cost: float = 1.0,
    max_setups: int,
    min_gain_fraction: float,
    first_selection=None,
) -> SetupSelection:
    """One viewpoint selection across setups: the most area, then the fewest viewpoints and setups.

    Semantics, lexicographic. (1) Coverage first: the setups used are a set of at most
    ``max_setups`` (setup 0 always in) measuring the largest union area (what their columns can
    measure), where every setup but 0 must add at least ``min_gain_fraction`` of the total area
    (``weight.sum()``) that the others of the set cannot measure; a setup adding less is never
    opened, however cheap. The sets are enumerated exactly (work-limited by
    ``MAX_SETUP_SUBSETS``). (2) Among the sets that measure that area (within
    ``SETUP_AREA_TIE_FRACTION``), the one with the least ``viewpoint_cost * viewpoints +
    setup_cost * (setups - 1)`` is taken: that is the only place ``setup_cost`` acts, trading a
    setup against viewpoints (two setups of 4 viewpoints against one of 10), never against area.
    Within a set, the columns come from a weighted greedy cover (largest unmeasured area first,
    ties by setup then column index) of everything the set can measure, then a redundancy
    elimination (last chosen first, a column goes when all its units stay measured); a setup
    left without columns is closed. Deterministic.

    Parameters
    ----------
    covers : sequence of (u, c_k) bool sparse
        Per setup k (0 = the part as given), which units each of its reachable candidates measures.
    weight : (u,) float
        Area of each unit, mm^2 (>= 0).
    setup_cost : float
        Cost of each setup beyond the first (e.g. the re-clamping time, s).
    viewpoint_cost : float
        Cost of each viewpoint (e.g. the time per stop, s).
    max_setups : int
        Most setups used, setup 0 included; >= 1.
    min_gain_fraction : float
        Least area fraction a setup must add to be opened, in [0, 1).
    first_selection : (k_0,) int, optional
        Setup 0's columns already selected (the main pipeline's exact cover): kept, never
        dropped; the greedy adds columns of any setup for what they leave.

    Returns
    -------
    SetupSelection
    """
    covers, w = _check_covers(covers, weight)
    if max_setups < 1:
        raise ValueError(f"max_setups must be >= 1, got {max_setups}")
    if not 0.0 <= min_gain_fraction < 1.0:
        raise ValueError(f"min_gain_fraction must be in [0, 1), got {min_gain_fraction}")
    if setup_cost < 0 or viewpoint_cost < 0:
        raise ValueError("setup_cost and viewpoint_cost must be >= 0")
    if first_selection is not None:
        first_selection = np.unique(np.asarray(first_selection, np.int64))
        if len(first_selection) and (first_selection.min() < 0 or first_selection.max() >= covers[0].shape[1]):
            raise ValueError(f"first_selection must index setup 0's {covers[0].shape[1]} columns")
    coverable = np.stack([np.diff(c.tocsr().indptr) > 0 for c in covers])  # (n, u) bool
    best = None
    for members in _setup_sets(coverable, w, max_setups=max_setups, threshold=min_gain_fraction * float(w.sum())):
        per_setup = _select_in(covers, w, members, first_selection)
        used = [k for k, cols in zip(members, per_setup) if k == 0 or len(cols)]
        cost = viewpoint_cost * sum(len(c) for c in per_setup) + setup_cost * (len(used) - 1)
        if best is None or cost < best[0]:
            best = (cost, dict(zip(members, per_setup)))
    cost, picks = best
    order, added, measured = _opening_order(covers, w, picks)
    none = np.zeros(0, np.int64)
    columns = tuple(picks[k] if k in order else none for k in range(len(covers)))
    return SetupSelection(np.asarray(order, np.int64), columns, np.asarray(added, float),
                          np.flatnonzero(~measured).astype(np.int64), float(w[measured].sum()), float(cost))


# --- placement search -----------------------------------------------------------------------


@dataclass(frozen=True)
class PlacementTrial:
    """One evaluated placement: position (mm, base frame), yaw (deg), its figures and the search
    stage that asked for it (``"default"``, ``"grid"``, ``"refine"``)."""

    position_mm: tuple[float, float, float]
    yaw_deg: float
    area: float
    cycle_time_s: float
    stage: str


@dataclass(frozen=True)
class PlacementResult:
    """The search's answer: ``best`` and ``default`` (both in ``trials``), and every trial in the
    order evaluated (e = ``len(trials)`` <= ``max_evaluations``)."""

    best: PlacementTrial
    default: PlacementTrial
    trials: tuple[PlacementTrial, ...]


def _best_trial(trials: Sequence[PlacementTrial]) -> PlacementTrial:
    """Most area (ties within ``PLACEMENT_AREA_TIE_FRACTION`` of the best area), then least cycle
    time, then the earliest evaluated (the default first)."""
    top = max(t.area for t in trials)
    tie = PLACEMENT_AREA_TIE_FRACTION * abs(top)
    return min((t for t in trials if t.area >= top - tie), key=lambda t: t.cycle_time_s)


def _axis(lo_hi: Sequence[float], step: float) -> np.ndarray:
    """Grid positions along one axis, ``step`` apart, centred in ``[lo, hi]``."""
    lo, hi = float(lo_hi[0]), float(lo_hi[1])
    n = int(math.floor((hi - lo) / step + 1e-9)) + 1
    return lo + (hi - lo - (n - 1) * step) / 2.0 + step * np.arange(n)


class _Evaluator:
    """Calls ``evaluate`` once per distinct placement, within a budget, and keeps the table."""

    def __init__(self, evaluate, z_mm: float, budget: int):
        self.evaluate, self.z_mm, self.budget = evaluate, z_mm, budget
        self.trials: list[PlacementTrial] = []
        self.seen: set[tuple[int, int, float]] = set()

    def __call__(self, x: float, y: float, yaw: float, stage: str) -> bool:
        """Evaluate one placement unless already seen; False when the budget is spent."""
        key = (round(x / PLACEMENT_SAME_MM), round(y / PLACEMENT_SAME_MM), float(yaw) % 360.0)
        if key in self.seen:
            return True
        if len(self.trials) >= self.budget:
            return False
        self.seen.add(key)
        position = (float(x), float(y), self.z_mm)
        area, time_s = (float(a) for a in self.evaluate(position, float(yaw)))
        if not math.isfinite(area) or math.isnan(time_s):
            raise ValueError(f"evaluate{position, yaw} returned area {area}, cycle time {time_s}: area must be finite")
        self.trials.append(PlacementTrial(position, float(yaw), area, time_s, stage))
        return True


def _refine(run: _Evaluator, x_range, y_range, step: float, min_step: float) -> None:
    """Pattern search around the best trial: its 8 neighbours ``h`` away (inside the ranges, same
    yaw); move to a better one, else halve ``h``, down to ``min_step`` or the budget."""
    h = step / 2.0
    while h >= min_step - 1e-12:
        centre = _best_trial(run.trials)
        for dx, dy in itertools.product((-1, 0, 1), repeat=2):
            x = min(max(centre.position_mm[0] + dx * h, x_range[0]), x_range[1])
            y = min(max(centre.position_mm[1] + dy * h, y_range[0]), y_range[1])
            if not run(x, y, centre.yaw_deg, "refine"):
                return
        if _best_trial(run.trials) is centre:
            h /= 2.0


def search_placement(
    evaluate: Callable[[tuple[float, float, float], float], tuple[float, float]],
    *,
    default_position_mm: Sequence[float],
    default_yaw_deg: float,
    x_range_mm: Sequence[float],
    y_range_mm: Sequence[float],
    step_mm: float,
    yaws_deg: Sequence[float],
    max_evaluations: int,
) -> PlacementResult:
    """Where to put the part on the table: the most measured area, then the least cycle time.

    The default placement is evaluated first; then a grid over ``x_range_mm`` x ``y_range_mm``
    (``step_mm`` apart, centred; the step doubles until the grid fits ``PLACEMENT_GRID_SHARE`` of
    the budget, and a grid still too large is cut in its order: yaw, then x, then y) at every
    ``yaws_deg``; then a pattern search around the best (same yaw, steps ``step/2`` down to
    ``PLACEMENT_MIN_STEP_FRACTION * step_mm``) with what the budget leaves. The best is the most
    area, areas within ``PLACEMENT_AREA_TIE_FRACTION`` of the best tying, then the least cycle
    time, then the earliest evaluated: never worse than the default, which wins ties. No
    placement is evaluated twice. Deterministic when ``evaluate`` is.

    Parameters
    ----------
    evaluate : callable
        ``evaluate(position_mm, yaw_deg) -> (measured_area, cycle_time_s)``; ``position_mm`` is
        the part's anchor (x, y, z) in the base frame, z that of the default; the area must be
        finite, the time may be ``inf`` (nothing reachable).
    default_position_mm : (3,) float
        The default placement's position, mm.
    default_yaw_deg : float
        The default placement's yaw, deg.
    x_range_mm, y_range_mm : (2,) float
        ``(lo, hi)`` of the searched rectangle in the base frame, mm (in front of the arm).
    step_mm : float
        Grid step, mm (> 0).
    yaws_deg : sequence of float
        Yaws tried at every grid position, deg.
    max_evaluations : int
        Most calls of ``evaluate`` (the default's included), >= 1: the work limit.

    Returns
    -------
    PlacementResult
    """
    if max_evaluations < 1 or not step_mm > 0:
        raise ValueError(f"max_evaluations must be >= 1 and step_mm > 0, got {max_evaluations}, {step_mm}")
    for name, (lo, hi) in (("x_range_mm", x_range_mm), ("y_range_mm", y_range_mm)):
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"{name} must be finite (lo, hi) with lo <= hi, got {(lo, hi)}")
    position = np.asarray(default_position_mm, float)
    if position.shape != (3,) or not np.all(np.isfinite(position)):
        raise ValueError(f"default_position_mm must be a finite (3,), got {default_position_mm}")
    run = _Evaluator(evaluate, float(position[2]), max_evaluations)
    run(position[0], position[1], default_yaw_deg, "default")
    default = run.trials[0]
    grid_budget = max(int((max_evaluations - 1) * PLACEMENT_GRID_SHARE), 1)
    step = float(step_mm)
    yaws = [float(y) for y in yaws_deg]
    while len(_axis(x_range_mm, step)) * len(_axis(y_range_mm, step)) * len(yaws) > grid_budget and (
            len(_axis(x_range_mm, step)) > 1 or len(_axis(y_range_mm, step)) > 1):
        step *= 2.0
    for yaw, x, y in itertools.product(yaws, _axis(x_range_mm, step), _axis(y_range_mm, step)):
        if len(run.trials) >= 1 + grid_budget or not run(x, y, yaw, "grid"):
            break
    _refine(run, x_range_mm, y_range_mm, step, PLACEMENT_MIN_STEP_FRACTION * step_mm)
    return PlacementResult(_best_trial(run.trials), default, tuple(run.trials))
