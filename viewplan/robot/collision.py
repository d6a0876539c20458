"""The robot cell's geometry and the one validity checker used by reach, tour legs and replanning.

Obstacles (all in the arm's base frame, millimetres):

* the part, a closed mesh in the part frame placed by ``T_base_part`` (optionally turned by a
  turntable), queried through Open3D's RaycastingScene (:class:`viewplan.geometry.raycast.PartScene`);
* the table, the half-space below ``z = table_z_mm`` (the base capsule, mounted on it, is exempt);
* keep-out boxes, axis-aligned in the base frame.

Moving solids: the link capsules of the model (:mod:`viewplan.robot.models`) and the camera
body, a capsule of radius ``body_radius_mm`` from the flange origin to a point
``body_front_offset_mm`` behind the camera's optical centre on its -Z axis (default: the
radius, so the rounded front ends at the optical centre, which the candidate stage already
keeps ``camera.sphere_radius_mm`` clear of the part).  Every radius is inflated by
``clearance_mm``.

How each test is done (library choice).  Capsule against the part: points sampled along
the capsule axis at most ``sample_spacing_mm`` apart; a capsule collides if a sample is
closer to the surface than radius + half the actual spacing (conservative: no point of the
axis can be closer than radius without a sample flagging it), or if a sample lies inside
the part.  Distances in two levels: a grid around the part (at most 80 nodes per axis,
built once per cell without any distance query: a Euclidean distance transform of the
nodes nearest to dense surface samples) bounds every sample's distance from both sides (the
distance is 1-Lipschitz) and knows on which side of the surface each node away from it
lies; only samples whose bounds straddle their threshold get an exact query from Open3D's
RaycastingScene (Embree, viewplan's ray engine; batched over all cores), and those clear
of the surface inside the part's bounding box get Open3D's occupancy (majority of rays).
Capsule against boxes: the exact segment-box distance (convex along the segment;
golden-section search to 1e-9 of the segment).  Capsule against the table and capsule
against capsule (self-collision): exact closed forms (Ericson, Real-Time Collision
Detection, 5.1.9).

Why not python-fcl or coal: they test one pair per Python call.  Measured here (python-fcl
0.7.0.11, bunny 45k faces, loaded 2-core machine): 114 us per capsule-mesh ``collide``,
6.9 ms per ``distance``; the reach stage's ~275,000 configurations x 7 solids would take
minutes, whereas the batched queries above take about 2-3 s of CPU for all of them.

``state_reasons(cell, q)`` is the StateValidityChecker; ``motion_valid(cell, q0, q1)`` the
MotionValidator (joint interpolation checked at ``resolution_deg`` per joint, at most 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from viewplan.constants import (  # the reason codes (uint8), continuing REASON_* 0..3
    REASON_ARM_COLLIDES,
    REASON_JOINT_LIMITS,
    REASON_SINGULAR,
    REASON_TOOL_COLLIDES,
    REASON_UNREACHABLE,
    REASON_VALID,
    ROBOT_REASON_NAMES,
)
from viewplan.robot import kinematics as kin
from viewplan.robot.self_collision import mesh_capsule_collide, meshes_collide
from viewplan.robot.models import RobotModel

__all__ = [
    "REASON_VALID",
    "REASON_UNREACHABLE",
    "REASON_JOINT_LIMITS",
    "REASON_SINGULAR",
    "REASON_ARM_COLLIDES",
    "REASON_TOOL_COLLIDES",
    "ROBOT_REASON_NAMES",
    "Box",
    "Tool",
    "Turntable",
    "Cell",
    "transform_points",
    "T_base_part_at",
    "tool_capsule_mm",
    "arm_capsules_mm",
    "capsules_hit_environment",
    "tool_objects_hit",
    "tool_object_capsules_mm",
    "capsules_self_collide",
    "segment_segment_distance",
    "segment_box_distance",
    "state_reasons",
    "state_valid",
    "motion_valid",
    "interpolate_joints",
]

@dataclass(frozen=True)
class Box:
    """A keep-out box, axis-aligned in the base frame: corners ``min_mm`` and ``max_mm`` (3,)."""

    min_mm: tuple[float, float, float]
    max_mm: tuple[float, float, float]
    name: str = "box"


@dataclass(frozen=True)
class Tool:
    """The camera on the flange.

    Attributes
    ----------
    T_flange_cam : (4, 4) float, translation mm; camera +Z = optical axis
    body_radius_mm : float
    body_front_offset_mm : float
        The body capsule's front end lies this far behind the optical centre (on -Z_cam);
        its back end is the flange origin.
    """

    T_flange_cam: np.ndarray
    body_radius_mm: float
    body_front_offset_mm: float


@dataclass(frozen=True)
class Turntable:
    """A rotary table under the part: axis through ``point_mm`` along ``axis`` (base frame).

    ``angles_deg`` are the discrete angles the reach stage tries; the axis turns at
    ``speed_deg_s`` with ``accel_deg_s2`` between stops, within ``min_deg``..``max_deg``.
    """

    point_mm: tuple[float, float, float]
    axis: tuple[float, float, float]
    angles_deg: tuple[float, ...]
    min_deg: float
    max_deg: float
    speed_deg_s: float
    accel_deg_s2: float


@dataclass(frozen=True)
class Cell:
    """Everything the checks need; frozen (build with :func:`viewplan.robot.config.build_cell`).

    Attributes
    ----------
    model : URModel, OPWModel or ChainModel
    T_base_part : (4, 4) float, translation mm (at turntable angle 0)
    part_scene : PartScene or None (the part mesh in the part frame, mm)
    part_min_mm, part_max_mm : (3,) float, the part's bounding box in the part frame
    table_z_mm : float or None
    boxes : tuple of Box
    tool : Tool
    q_min_rad, q_max_rad : (d,) float, joint limits in force (d = ``model.dof``)
    manipulability_min : float, dimensionless (see kinematics.manipulability)
    sample_spacing_mm : float
    clearance_mm : float
    resolution_deg : float, motion check step per joint
    turntable : Turntable or None
    part_vertices_mm, part_faces : (v, 3) float, (f, 3) int, the part mesh (part frame)
    objects : tuple of CellObject (:mod:`viewplan.robot.objects`): fixtures, walls, tooling
    """

    model: RobotModel
    T_base_part: np.ndarray
    part_scene: object | None
    part_min_mm: np.ndarray
    part_max_mm: np.ndarray
    table_z_mm: float | None
    boxes: tuple[Box, ...]
    tool: Tool
    q_min_rad: np.ndarray
    q_max_rad: np.ndarray
    manipulability_min: float = 1e-3
    sample_spacing_mm: float = 10.0
    clearance_mm: float = 0.0
    resolution_deg: float = 1.0
    turntable: Turntable | None = None
    part_vertices_mm: np.ndarray | None = None
    part_faces: np.ndarray | None = None
    objects: tuple = ()
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def n_capsules(self) -> int:
        """Link capsules + the tool capsule."""
        return len(self.model.link_capsules) + 1

    @property
    def radii_mm(self) -> np.ndarray:
        """(m,) capsule radii incl. clearance, mm (last = tool)."""
        r = [c.radius_m * 1000.0 for c in self.model.link_capsules] + [self.tool.body_radius_mm]
        return np.asarray(r) + self.clearance_mm


def transform_points(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply (..., 4, 4) transforms to (..., 3) points (broadcasting)."""
    return np.einsum("...ij,...j->...i", T[..., :3, :3], p) + T[..., :3, 3]


def _rot_axis(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.asarray(angle, dtype=np.float64)[..., None, None]
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * (K @ K)


def T_base_part_at(cell: Cell, turn_rad: np.ndarray | None) -> np.ndarray:
    """Part pose in the base frame at turntable angles ``turn_rad`` (...,) -> (..., 4, 4), mm."""
    if turn_rad is None or cell.turntable is None:
        return cell.T_base_part if turn_rad is None else np.broadcast_to(cell.T_base_part, np.shape(turn_rad) + (4, 4))
    tt = cell.turntable
    R = _rot_axis(np.asarray(tt.axis, float), turn_rad)
    c = np.asarray(tt.point_mm, float)
    T_turn = np.zeros(R.shape[:-2] + (4, 4))
    T_turn[..., :3, :3] = R
    T_turn[..., :3, 3] = c - np.einsum("...ij,j->...i", R, c)
    T_turn[..., 3, 3] = 1.0
    return T_turn @ cell.T_base_part


def tool_capsule_mm(cell: Cell, T_base_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The camera body capsule from camera poses: (n, 4, 4) mm -> ends a, b (n, 3) mm (a = front)."""
    front = transform_points(T_base_cam, np.array([0.0, 0.0, -cell.tool.body_front_offset_mm]))
    T_cam_flange = np.linalg.inv(cell.tool.T_flange_cam)
    back = transform_points(T_base_cam, T_cam_flange[:3, 3])
    return front, back


def arm_capsules_mm(cell: Cell, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All capsules (links, then tool) of configurations ``q`` (n, d) -> ends a, b (n, m, 3) mm."""
    frames = kin.fk_frames(cell.model, q)
    caps = cell.model.link_capsules
    fixed = np.array([c.frame >= 0 for c in caps])
    la = np.empty(frames.shape[:-3] + (len(caps), 3))
    lb = np.empty_like(la)
    if not fixed.all():  # between skeleton points
        pts = kin.skeleton_points(cell.model, q) * 1000.0  # (n, k, 3) mm
        sk = np.flatnonzero(~fixed)
        la[..., sk, :] = pts[..., [caps[i].a for i in sk], :]
        lb[..., sk, :] = pts[..., [caps[i].b for i in sk], :]
    if fixed.any():  # envelopes fixed in chain frames
        fx = np.flatnonzero(fixed)
        F = frames[..., [caps[i].frame for i in fx], :, :]  # (n, c, 4, 4) m
        la[..., fx, :] = transform_points(F, np.asarray([caps[i].a_local_m for i in fx])) * 1000.0
        lb[..., fx, :] = transform_points(F, np.asarray([caps[i].b_local_m for i in fx])) * 1000.0
    T_base_flange = frames[..., -1, :, :].copy()
    T_base_flange[..., :3, 3] *= 1000.0
    T_base_cam = T_base_flange @ cell.tool.T_flange_cam
    fa, fb = tool_capsule_mm(cell, T_base_cam)
    a = np.concatenate([la, fa[..., None, :]], axis=-2)
    b = np.concatenate([lb, fb[..., None, :]], axis=-2)
    return a, b


# ----------------------------------------------------------------------------- distances


def segment_segment_distance(p1, q1, p2, q2) -> np.ndarray:
    """Exact distance between segments [p1, q1] and [p2, q2] (..., 3) -> (...,) (Ericson 5.1.9)."""
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = np.einsum("...i,...i", d1, d1)
    e = np.einsum("...i,...i", d2, d2)
    f = np.einsum("...i,...i", d2, r)
    c = np.einsum("...i,...i", d1, r)
    b = np.einsum("...i,...i", d1, d2)
    eps = 1e-12
    denom = a * e - b * b
    s = np.where(denom > eps * np.maximum(a * e, eps), np.clip((b * f - c * e) / np.where(denom > 0, denom, 1.0), 0, 1), 0.0)
    s = np.where(a <= eps, 0.0, s)
    t = np.where(e > eps, (b * s + f) / np.where(e > eps, e, 1.0), 0.0)
    # clamp t and recompute s
    t_lo = t < 0
    t_hi = t > 1
    t = np.clip(t, 0, 1)
    s = np.where(t_lo & (a > eps), np.clip(-c / np.where(a > eps, a, 1.0), 0, 1), s)
    s = np.where(t_hi & (a > eps), np.clip((b - c) / np.where(a > eps, a, 1.0), 0, 1), s)
    c1 = p1 + d1 * s[..., None]
    c2 = p2 + d2 * t[..., None]
    return np.linalg.norm(c1 - c2, axis=-1)


def _point_box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    d = np.maximum(np.maximum(lo - p, 0.0), p - hi)
    return np.linalg.norm(d, axis=-1)


def segment_box_distance(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Exact distance (to 1e-9 of the segment) from segments [a, b] (..., 3) to the box [lo, hi] (3,).

    The distance to a convex set is convex along a segment: golden-section search in t.
    """
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    g = (math.sqrt(5) - 1) / 2
    t0 = np.zeros(a.shape[:-1])
    t1 = np.ones(a.shape[:-1])
    d = b - a

    def f(t):
        return _point_box_distance(a + d * t[..., None], lo, hi)

    x1 = t1 - g * (t1 - t0)
    x2 = t0 + g * (t1 - t0)
    f1, f2 = f(x1), f(x2)
    for _ in range(45):  # 0.618^45 < 1e-9
        left = f1 < f2
        t1 = np.where(left, x2, t1)
        t0 = np.where(left, t0, x1)
        keep = np.where(left, x1, x2)  # the interior point that stays
        fkeep = np.where(left, f1, f2)
        xnew = np.where(left, t1 - g * (t1 - t0), t0 + g * (t1 - t0))
        fnew = f(xnew)
        x1 = np.where(left, xnew, keep)
        f1 = np.where(left, fnew, fkeep)
        x2 = np.where(left, keep, xnew)
        f2 = np.where(left, fkeep, fnew)
    return np.minimum.reduce([f(t0), f(t1), f((t0 + t1) / 2), f(np.zeros_like(t0)), f(np.ones_like(t0))])


#: the distance grid around the part has at most this many nodes per axis
_GRID_NODES_PER_AXIS = 80
#: at most this many extra surface samples mark the grid (beyond the vertices)
_GRID_SAMPLES_MAX = 4_000_000


def _surface_samples(v: np.ndarray, f: np.ndarray, spacing: float) -> tuple[np.ndarray, float]:
    """Points on the surface such that every surface point is within ``delta`` of one.

    The vertices plus, on faces longer than ``spacing``, a barycentric grid; ``delta`` is the
    largest sub-triangle edge (any point of a triangle is within its longest edge of a corner).
    """
    tri = v[f]  # (f, 3, 3)
    edge = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)  # (f,)
    k = np.maximum(np.ceil(edge / spacing).astype(np.int64), 1)
    while np.sum(np.where(k >= 2, (k + 1) * (k + 2) // 2, 0)) > _GRID_SAMPLES_MAX:
        spacing *= 1.5  # bound the memory: a coarser sampling only loosens the bounds
        k = np.maximum(np.ceil(edge / spacing).astype(np.int64), 1)
    pts = [v]
    for kk in np.unique(k[k >= 2]):
        sel = tri[k == kk]
        i, j = np.meshgrid(np.arange(kk + 1), np.arange(kk + 1), indexing="ij")
        keep = (i + j) <= kk
        u = (i[keep] / kk)[None, :, None]
        w = (j[keep] / kk)[None, :, None]
        pts.append((sel[:, None, 0] + u * (sel[:, None, 1] - sel[:, None, 0]) + w * (sel[:, None, 2] - sel[:, None, 0])).reshape(-1, 3))
    delta = float(np.max(edge / k)) if f.shape[0] else 0.0
    return np.concatenate(pts), delta


def _distance_grid(cell: Cell, margin_mm: float):
    """Bounds of the part's distance, and its side, at the nodes of a grid (cached per cell).

    Returns ``(origin_mm (3,), h_mm, lower (nx, ny, nz), upper, side)``: ``lower <= distance
    <= upper`` at every node; ``side`` is 1 outside, 2 inside, 0 unknown (near the surface).
    Built without any distance query: surface samples (every surface point within
    ``delta <= h / 4`` of one) mark their nearest node, a Euclidean distance transform gives
    each node's distance ``e`` to the nearest marked node, and ``e - h sqrt(3)/2 - delta <=
    distance <= e + h sqrt(3)/2``.  Sides: the nodes outside the marked set grown by one node
    (26-neighbourhood; no surface crossing can pass between two of them) form connected
    components, each on one side, decided by Open3D's occupancy (majority of rays) at up to
    five of its nodes.  The grid covers the part's bounding box grown by ``margin_mm``
    (rebuilt if a larger margin is asked for).
    """
    got = cell._cache.get("grid")
    if got is not None and got[-1] >= margin_mm:
        return got[:-1]
    if cell.part_vertices_mm is None or cell.part_faces is None:
        raise ValueError("a cell with a part scene needs part_vertices_mm and part_faces (use build_cell)")
    from scipy import ndimage

    lo = cell.part_min_mm - margin_mm
    hi = cell.part_max_mm + margin_mm
    h = max(float(np.max(hi - lo)) / (_GRID_NODES_PER_AXIS - 1), 0.5)
    shape = tuple(int(x) for x in np.ceil((hi - lo) / h).astype(np.int64) + 1)
    v = np.asarray(cell.part_vertices_mm, dtype=np.float64)
    f = np.asarray(cell.part_faces, dtype=np.int64)
    samples, delta = _surface_samples(v, f, h / 4)
    ijk = np.clip(np.rint((samples - lo) / h).astype(np.int64), 0, np.asarray(shape) - 1)
    marked = np.zeros(shape, bool)
    marked[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    e = ndimage.distance_transform_edt(~marked, sampling=h)
    half = h * math.sqrt(3.0) / 2.0
    lower = e - half - delta
    upper = e + half
    band = ndimage.binary_dilation(marked, structure=np.ones((3, 3, 3), bool))
    labels, count = ndimage.label(~band)
    side = np.zeros(shape, np.uint8)
    if count:
        flat = labels.ravel()
        order = np.argsort(flat, kind="stable")
        starts = np.searchsorted(flat[order], np.arange(1, count + 1))
        probes, owner = [], []
        for lab, st in enumerate(starts, start=1):
            idx = order[st : st + 5]
            idx = idx[flat[idx] == lab]
            probes.append(idx)
            owner.append(np.full(idx.size, lab))
        probes = np.concatenate(probes)
        owner = np.concatenate(owner)
        pts = lo + h * np.stack(np.unravel_index(probes, shape), axis=1)
        inside = cell.part_scene.inside(pts)
        votes_in = np.bincount(owner, weights=inside.astype(float), minlength=count + 1)
        votes = np.bincount(owner, minlength=count + 1)
        comp_side = np.where(votes_in * 2 > votes, 2, 1).astype(np.uint8)
        comp_side[0] = 0
        side = comp_side[labels]
    cell._cache["grid"] = (lo, h, lower, upper, side, margin_mm)
    return lo, h, lower, upper, side


def _points_hit_part(cell: Cell, pts: np.ndarray, thr: np.ndarray, margin_mm: float) -> np.ndarray:
    """(q, 3) points in the part frame, (q,) thresholds mm -> (q,) bool: within thr of the surface or inside.

    The coarse grid clears points far from the surface (and tells their side); only the rest
    get Open3D's exact distance, and those of them clear of the surface but inside the
    part's bounding box get Open3D's occupancy (majority of rays).
    """
    hit = np.zeros(pts.shape[0], bool)
    if pts.shape[0] == 0:
        return hit
    origin, h, lower_n, upper_n, side_n = _distance_grid(cell, margin_mm)
    shape = np.asarray(lower_n.shape)
    base = np.floor((pts - origin) / h).astype(np.int64)  # (q, 3) lower corner of the cell
    in_grid = np.all((base >= 0) & (base < shape - 1), axis=1)
    base = np.clip(base, 0, shape - 2)
    lower = np.full(pts.shape[0], -np.inf)
    upper = np.full(pts.shape[0], np.inf)
    side = np.zeros(pts.shape[0], np.uint8)
    for corner in np.ndindex(2, 2, 2):
        ijk = base + np.asarray(corner)
        gap = np.linalg.norm(pts - (origin + h * ijk), axis=1)
        lb = lower_n[ijk[:, 0], ijk[:, 1], ijk[:, 2]] - gap  # 1-Lipschitz bounds
        better = lb > lower
        side = np.where(better, side_n[ijk[:, 0], ijk[:, 1], ijk[:, 2]], side)
        lower = np.maximum(lower, lb)
        upper = np.minimum(upper, upper_n[ijk[:, 0], ijk[:, 1], ijk[:, 2]] + gap)
    # far: no surface within thr, on the known side of the node that proves it (lower > 0)
    cleared = in_grid & (lower >= thr) & (side > 0)
    hit[cleared] = side[cleared] == 2
    # near: some surface point is within upper < thr
    surely = in_grid & ~cleared & (upper < thr)
    hit[surely] = True
    cleared |= surely
    mi = np.flatnonzero(~cleared)
    if mi.size:
        d = cell.part_scene.distance(pts[mi]).astype(np.float64)
        near = d < thr[mi]
        hit[mi[near]] = True
        far = mi[~near]
        far = far[_point_box_distance(pts[far], cell.part_min_mm, cell.part_max_mm) <= 0.0]
        if far.size:
            hit[far] = cell.part_scene.inside(pts[far])
    return hit


def _part_hits(cell: Cell, a: np.ndarray, b: np.ndarray, r: np.ndarray, T_part_base: np.ndarray) -> np.ndarray:
    """(n, m) capsules (ends in base mm, radii (m,)) against the part; T_part_base (n, 4, 4) or (4, 4)."""
    n, m = a.shape[:2]
    hit = np.zeros((n, m), bool)
    if cell.part_scene is None or n == 0:
        return hit
    Tpb = np.broadcast_to(T_part_base, (n, 4, 4))
    ap = transform_points(Tpb[:, None], a)  # (n, m, 3) part frame
    bp = transform_points(Tpb[:, None], b)
    lo, hi = cell.part_min_mm, cell.part_max_mm
    length = np.linalg.norm(bp - ap, axis=-1)  # (n, m)
    ns = np.maximum(np.ceil(length.max(axis=0) / cell.sample_spacing_mm).astype(int) + 1, 2)  # (m,)
    # grid margin: the largest threshold any capsule of the cell can have, so one grid serves all calls
    margin = float(np.max(cell.radii_mm)) + cell.sample_spacing_mm
    margin = max(margin, float(np.max(r + length.max(axis=0) / (ns - 1) / 2)))
    for j in range(m):
        spacing = length[:, j] / (ns[j] - 1)
        thr = r[j] + spacing / 2  # (n,) conservative: every axis point is within spacing/2 of a sample
        mid = (ap[:, j] + bp[:, j]) / 2
        near = _point_box_distance(mid, lo, hi) < length[:, j] / 2 + thr
        idx = np.flatnonzero(near)
        if idx.size == 0:
            continue
        t = np.linspace(0.0, 1.0, ns[j])
        pts = ap[idx, j, None, :] + (bp[idx, j] - ap[idx, j])[:, None, :] * t[None, :, None]  # (c, s, 3)
        thr_i = np.broadcast_to(thr[idx][:, None], pts.shape[:2])
        cand = _point_box_distance(pts, lo, hi) < thr_i  # (c, s): only these can be near or inside
        sel = np.flatnonzero(cand.ravel())
        if sel.size == 0:
            continue
        row = np.zeros(cand.size, bool)
        row[sel] = _points_hit_part(cell, pts.reshape(-1, 3)[sel], thr_i.ravel()[sel], margin)
        hit[idx, j] = row.reshape(cand.shape).any(axis=1)
    return hit


def _object_hits(cell: Cell, a: np.ndarray, b: np.ndarray, r: np.ndarray, T_base_part: np.ndarray) -> np.ndarray:
    """(n, m) capsules (base frame, mm) against the cell's base- and part-frame objects.

    A capsule hits when a sample of its axis (at most ``sample_spacing_mm`` apart) is within
    radius + half the spacing of the object's surface, or inside it.
    """
    n, m = a.shape[:2]
    hit = np.zeros((n, m), bool)
    for obj in cell.objects:
        if obj.on_tool:
            continue
        T_base_obj = (T_base_part @ obj.T_frame_obj) if obj.frame == "part" else obj.T_frame_obj
        T_obj_base = np.broadcast_to(np.linalg.inv(T_base_obj), (n, 4, 4))
        ao = transform_points(T_obj_base[:, None], a)
        bo = transform_points(T_obj_base[:, None], b)
        lo, hi = obj.vertices_mm.min(axis=0), obj.vertices_mm.max(axis=0)
        length = np.linalg.norm(bo - ao, axis=-1)
        for j in range(m):
            ns = max(int(np.ceil(length[:, j].max() / cell.sample_spacing_mm)) + 1, 2)
            thr = r[j] + length[:, j] / (ns - 1) / 2  # (n,)
            t = np.linspace(0.0, 1.0, ns)
            pts = ao[:, j, None, :] + (bo[:, j] - ao[:, j])[:, None, :] * t[None, :, None]  # (n, s, 3)
            thr_s = np.broadcast_to(thr[:, None], pts.shape[:2])
            box_d = _point_box_distance(pts, lo, hi)
            cand = np.flatnonzero((box_d < thr_s).ravel())
            if cand.size == 0:
                continue
            flat = pts.reshape(-1, 3)[cand]
            d = obj.scene().distance(flat).astype(np.float64)
            near = d < thr_s.ravel()[cand]
            inner = ~near & (box_d.ravel()[cand] <= 0.0)
            if inner.any():
                near[inner] = obj.scene().inside(flat[inner])
            row = np.zeros(pts.shape[0] * pts.shape[1], bool)
            row[cand[near]] = True
            hit[:, j] |= row.reshape(pts.shape[:2]).any(axis=1)
    return hit


def tool_object_capsules_mm(cell: Cell, T_base_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Envelopes of the objects on the tool: (n, 4, 4) camera poses -> ends a, b (n, t, 3) mm, radii (t,) mm.

    Radii include the clearance.
    """
    objs = [o for o in cell.objects if o.on_tool]
    n = T_base_cam.shape[0]
    if not objs:
        return np.zeros((n, 0, 3)), np.zeros((n, 0, 3)), np.zeros(0)
    T_base_flange = T_base_cam @ np.linalg.inv(cell.tool.T_flange_cam)
    a, b, r = [], [], []
    for o in objs:
        T = (T_base_cam if o.frame == "camera" else T_base_flange) @ o.T_frame_obj
        ea, eb, er = o.envelope_mm
        a.append(transform_points(T, np.asarray(ea)))
        b.append(transform_points(T, np.asarray(eb)))
        r.append(er + cell.clearance_mm)
    return np.stack(a, axis=1), np.stack(b, axis=1), np.asarray(r)


def tool_objects_hit(cell: Cell, T_base_cam: np.ndarray, *, turn_rad: np.ndarray | None = None) -> np.ndarray:
    """(n, 4, 4) camera poses (base, mm) -> (n,) bool: an object on the tool hits the environment."""
    a, b, r = tool_object_capsules_mm(cell, np.asarray(T_base_cam, float).reshape(-1, 4, 4))
    if r.size == 0:
        return np.zeros(a.shape[0], bool)
    return capsules_hit_environment(cell, a, b, r, turn_rad=turn_rad).any(axis=1)


def capsules_hit_environment(
    cell: Cell,
    a: np.ndarray,
    b: np.ndarray,
    radii_mm: np.ndarray,
    *,
    turn_rad: np.ndarray | None = None,
    table_exempt: np.ndarray | None = None,
) -> np.ndarray:
    """Capsules against the part, the table and the keep-out boxes.

    Parameters
    ----------
    a, b : (n, m, 3) float, capsule ends in the base frame, mm
    radii_mm : (m,) float
    turn_rad : (n,) float, optional turntable angle per row
    table_exempt : (m,) bool, capsules not tested against the table

    Returns
    -------
    (n, m) bool, True where the capsule collides
    """
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    n, m = a.shape[:2]
    r = np.asarray(radii_mm, float)
    hit = np.zeros((n, m), bool)
    if cell.table_z_mm is not None:
        zmin = np.minimum(a[..., 2], b[..., 2]) - r
        tab = zmin < cell.table_z_mm
        if table_exempt is not None:
            tab &= ~np.asarray(table_exempt)[None, :]
        hit |= tab
    for box in cell.boxes:
        hit |= segment_box_distance(a, b, np.asarray(box.min_mm), np.asarray(box.max_mm)) < r
    if cell.part_scene is not None or cell.objects:
        T_base_part = T_base_part_at(cell, turn_rad)
    if cell.part_scene is not None:
        T_part_base = np.linalg.inv(T_base_part)
        hit |= _part_hits(cell, a, b, r, T_part_base)
    if any(not o.on_tool for o in cell.objects):
        hit |= _object_hits(cell, a, b, r, np.broadcast_to(T_base_part, (n, 4, 4)))
    return hit


def capsules_self_collide(cell: Cell, a: np.ndarray, b: np.ndarray, *, q: np.ndarray | None = None,
                          decided: np.ndarray | None = None) -> np.ndarray:
    """(n, m, 3) capsule ends (links + tool), mm -> (n,) bool: any listed pair closer than its radii.

    With the model's ``link_meshes`` and the configurations ``q`` (n, d) rad, a pair of link capsules
    (or a link's and the camera body's) that overlap is a broad-phase hit only: the links' meshes decide
    (`viewplan.robot.self_collision.meshes_collide`), in the states not already ``decided`` (n,) bool
    (colliding for another reason; they stay colliding).
    """
    pairs = np.asarray(cell.model.self_collision_pairs, dtype=np.int64)
    if pairs.size == 0:
        return np.zeros(a.shape[0], bool)
    r = cell.radii_mm
    d = segment_segment_distance(a[:, pairs[:, 0]], b[:, pairs[:, 0]], a[:, pairs[:, 1]], b[:, pairs[:, 1]])
    over = d < r[pairs[:, 0]] + r[pairs[:, 1]]  # (n, P) the capsules overlap
    meshes = cell.model.link_meshes
    if meshes is None or q is None:
        return over.any(axis=1)
    link_of = np.r_[np.asarray(meshes.capsule_link, np.int64), -2]  # -2: the tool capsule (the camera body)
    la, lb = link_of[pairs[:, 0]], link_of[pairs[:, 1]]
    on_mesh = (la >= 0) & ((lb >= 0) | (lb == -2))
    hit = over[:, ~on_mesh].any(axis=1)
    pending = over[:, on_mesh].any(axis=1) & ~hit
    if decided is not None:
        hit |= pending & decided
        pending &= ~decided
    idx = np.flatnonzero(pending)
    if idx.size == 0:
        return hit
    poses = meshes.link_poses(kin.fk_frames(cell.model, np.asarray(q, float)[idx]))  # (s, l, 4, 4) m
    sub = over[idx][:, on_mesh]
    link_pairs = np.stack([la, np.where(lb == -2, -1, lb)], axis=1)[on_mesh]  # (link, link or -1 the tool)
    link_pairs = np.where((link_pairs[:, 1:] >= 0) & (link_pairs[:, :1] > link_pairs[:, 1:]), link_pairs[:, ::-1],
                          link_pairs)
    found = np.zeros(idx.size, bool)
    for i, j in sorted(set(map(tuple, link_pairs.tolist()))):
        s = np.flatnonzero(sub[:, (link_pairs[:, 0] == i) & (link_pairs[:, 1] == j)].any(axis=1) & ~found)
        if s.size:
            if j < 0:  # a link against the camera body (the tool capsule)
                ta, tb = a[idx[s], -1] / 1000.0, b[idx[s], -1] / 1000.0
                found[s] = mesh_capsule_collide(meshes, i, poses[s, i], ta, tb, float(r[-1]) / 1000.0)
            else:
                found[s] = meshes_collide(meshes, i, j, poses[s, i], poses[s, j])
    hit[idx] = found
    return hit


def _tool_objects_hit_links(cell: Cell, a: np.ndarray, b: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """(n,) bool: an object on the tool against a link the camera body is checked against."""
    tool = cell.n_capsules - 1
    links = sorted({i for i, j in cell.model.self_collision_pairs if j == tool})
    oa, ob, orad = tool_object_capsules_mm(cell, T_base_cam)
    if not links or orad.size == 0:
        return np.zeros(a.shape[0], bool)
    r = cell.radii_mm
    hit = np.zeros(a.shape[0], bool)
    for k in range(orad.size):
        d = segment_segment_distance(a[:, links], b[:, links], oa[:, k, None], ob[:, k, None])  # (n, l)
        hit |= np.any(d < r[links] + orad[k], axis=1)
    return hit


def _table_exempt(cell: Cell) -> np.ndarray:
    ex = np.zeros(cell.n_capsules, bool)
    ex[0] = True  # the base stands on the table
    for i, c in enumerate(cell.model.link_capsules):
        ex[i] |= c.frame in (0, 1)  # envelopes of the base and of the link turning on it
    return ex


def state_reasons(
    cell: Cell, q: np.ndarray, *, turn_rad: np.ndarray | None = None, check_tool: bool = True
) -> np.ndarray:
    """The StateValidityChecker: why each configuration is not free.

    Parameters
    ----------
    q : (n, d) float, rad (d = ``cell.model.dof``)
    turn_rad : (n,) float, optional turntable angles
    check_tool : bool
        False skips the camera body against the environment (the reach stage has checked
        it per camera pose already); it is still tested against the links.

    Returns
    -------
    (n,) uint8: REASON_VALID, REASON_JOINT_LIMITS, REASON_TOOL_COLLIDES (camera body against
    part, table or boxes) or REASON_ARM_COLLIDES (a link against them, or any self-collision
    including links against the camera body), checked in that order.
    """
    q = np.asarray(q, float).reshape(-1, cell.model.dof)
    n = q.shape[0]
    reason = np.full(n, REASON_VALID, np.uint8)
    if n == 0:
        return reason
    lim = kin.within_limits(cell.model, q, q_min_rad=cell.q_min_rad, q_max_rad=cell.q_max_rad)
    if cell.turntable is not None and turn_rad is not None:
        tr = np.asarray(turn_rad, float).reshape(n)
        lim &= (tr >= math.radians(cell.turntable.min_deg) - 1e-12) & (tr <= math.radians(cell.turntable.max_deg) + 1e-12)
    reason[~lim] = REASON_JOINT_LIMITS
    idx = np.flatnonzero(lim)
    if idx.size == 0:
        return reason
    a, b = arm_capsules_mm(cell, q[idx])
    tr = None if turn_rad is None else np.asarray(turn_rad, float).reshape(n)[idx]
    m = cell.n_capsules if check_tool else cell.n_capsules - 1
    env = capsules_hit_environment(
        cell, a[:, :m], b[:, :m], cell.radii_mm[:m], turn_rad=tr, table_exempt=_table_exempt(cell)[:m]
    )
    tool = env[:, -1] if check_tool else np.zeros(idx.size, bool)
    arm = env[:, : cell.n_capsules - 1].any(axis=1)
    arm |= capsules_self_collide(cell, a, b, q=q[idx], decided=arm | tool)
    if any(o.on_tool for o in cell.objects):
        T_base_cam = kin.fk(cell.model, q[idx]).copy()
        T_base_cam[:, :3, 3] *= 1000.0
        T_base_cam = T_base_cam @ cell.tool.T_flange_cam
        if check_tool:
            tool |= tool_objects_hit(cell, T_base_cam, turn_rad=tr)
        arm |= _tool_objects_hit_links(cell, a, b, T_base_cam)
    reason[idx[arm]] = REASON_ARM_COLLIDES
    reason[idx[tool]] = REASON_TOOL_COLLIDES
    return reason


def state_valid(cell: Cell, q: np.ndarray, *, turn_rad: np.ndarray | None = None) -> np.ndarray:
    """(n, d) rad -> (n,) bool: :func:`state_reasons` is REASON_VALID."""
    return state_reasons(cell, q, turn_rad=turn_rad) == REASON_VALID


def interpolate_joints(q0: np.ndarray, q1: np.ndarray, resolution_deg: float) -> np.ndarray:
    """States along the straight joint-space motion, no joint moving more than ``resolution_deg`` between two.

    (d,), (d,) -> (s, d) including both ends (the arm's joints, and a turntable's axis last, all rad).
    """
    q0 = np.asarray(q0, float)
    q1 = np.asarray(q1, float)
    step = math.radians(resolution_deg)
    steps = max(1, int(math.ceil(np.max(np.abs(q1 - q0)) / step - 1e-12)))
    t = np.linspace(0.0, 1.0, steps + 1)
    return q0[None, :] + (q1 - q0)[None, :] * t[:, None]


def motion_valid(
    cell: Cell, q0: np.ndarray, q1: np.ndarray, *, resolution_deg: float | None = None
) -> tuple[bool, np.ndarray]:
    """The MotionValidator: is the straight joint-space motion q0 -> q1 free at the resolution?

    Parameters
    ----------
    q0, q1 : (d,) or (d + 1,) float, rad (d = ``cell.model.dof``; the extra one the turntable angle)
    resolution_deg : float, at most 1 (default: the cell's)

    Returns
    -------
    valid : bool
    reasons : (s,) uint8, per interpolated state (ends included)
    """
    res = cell.resolution_deg if resolution_deg is None else float(resolution_deg)
    if not 0 < res <= 1.0:
        raise ValueError(f"resolution_deg must be in (0, 1], got {res}")
    states = interpolate_joints(q0, q1, res)
    arm = cell.model.dof
    turn = states[:, arm] if states.shape[1] == arm + 1 else None
    reasons = state_reasons(cell, states[:, :arm], turn_rad=turn)
    return bool(np.all(reasons == REASON_VALID)), reasons
