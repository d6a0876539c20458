"""Candidate viewpoints: surface samples, seed faces, 6-DoF poses and their validity.

Steps 1-5 of the study's generation pipeline (3.2.1): sample a uniform point
cloud on the surface, keep the unique faces the samples lie on (seed faces), put
one camera per seed at the scanning distance along the face normal looking back
at the face centroid, and drop poses whose camera sphere collides with the part,
whose origin is inside it, or whose seed face is hidden from the camera.

Glossary: f faces, s seed faces (= candidate poses), p valid viewpoints.
"""

from __future__ import annotations

import numpy as np
import trimesh

from viewplan.constants import (
    REASON_COLLISION,
    REASON_ENCLOSED,
    REASON_INSIDE,
    REASON_OCCLUDED,
    REASON_VALID,
    tol,
)
from viewplan.geometry.mesh import body_labels
from viewplan.geometry.raycast import PartScene

__all__ = [
    "sample_surface_points",
    "select_seed_faces",
    "rotation_to_axis",
    "compute_poses",
    "seed_points_of",
    "check_pose_validity",
    "in_sealed_void",
]


def sample_surface_points(
    mesh: trimesh.Trimesh, count: int, *, seed: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Sample points uniformly by area on the surface.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
    count : int
        Number of points (the study: a fraction of the face count).
    seed : int, optional

    Returns
    -------
    points : (n, 3) float64, mm
    face_index : (n,) int64, the face each point lies on (its closest face)
    """
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    rng = np.random.default_rng(seed)
    area = np.asarray(mesh.area_faces, dtype=np.float64)
    cdf = np.cumsum(area)
    if not np.isfinite(cdf[-1]) or cdf[-1] <= 0:
        raise ValueError("mesh has no surface area to sample")
    face_index = np.searchsorted(cdf, rng.random(count) * cdf[-1], side="right")
    face_index = np.minimum(face_index, len(area) - 1).astype(np.int64)
    # (n, 2) barycentric pair folded into the triangle
    uv = rng.random((count, 2))
    fold = uv.sum(axis=1) > 1.0
    uv[fold] = 1.0 - uv[fold]
    tri = np.asarray(mesh.triangles, dtype=np.float64)[face_index]  # (n, 3, 3)
    points = tri[:, 0] + uv[:, :1] * (tri[:, 1] - tri[:, 0]) + uv[:, 1:] * (tri[:, 2] - tri[:, 0])
    return points, face_index


def select_seed_faces(face_index: np.ndarray) -> np.ndarray:
    """Unique seed faces from the faces of the samples, in increasing order.

    Parameters
    ----------
    face_index : (n,) int

    Returns
    -------
    (s,) int64
    """
    return np.unique(np.asarray(face_index, dtype=np.int64))


def _skew(r: np.ndarray) -> np.ndarray:
    """(m, 3) -> (m, 3, 3) cross-product matrices [r]_x."""
    z = np.zeros(r.shape[0])
    return np.stack(
        [
            np.stack([z, -r[:, 2], r[:, 1]], axis=1),
            np.stack([r[:, 2], z, -r[:, 0]], axis=1),
            np.stack([-r[:, 1], r[:, 0], z], axis=1),
        ],
        axis=1,
    )


def rotation_to_axis(goal_z: np.ndarray) -> np.ndarray:
    """Rotations that turn the part's +Z onto each goal direction (Kundu et al.).

    ``M = I + [r]_x + [r]_x^2 / (1 + p . q)`` with ``r = p x q``, p the initial
    axis (0, 0, 1) and q the goal.  Where q is (anti)parallel to -Z the formula
    divides by zero; the half turn about X is used there.

    Parameters
    ----------
    goal_z : (m, 3) float, unit vectors

    Returns
    -------
    (m, 3, 3) float64, proper rotations with ``M @ (0, 0, 1) == goal_z``; the
    columns are the camera's X, Y, Z axes in the part frame.
    """
    q = np.asarray(goal_z, dtype=np.float64).reshape(-1, 3)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    p = np.broadcast_to(np.array([0.0, 0.0, 1.0]), q.shape)
    r = np.cross(p, q)
    c = q[:, 2]  # p . q
    antiparallel = c < -1.0 + tol.antiparallel
    denom = np.where(antiparallel, 1.0, 1.0 + c)
    k = _skew(r)
    m = np.eye(3)[None] + k + (k @ k) / denom[:, None, None]
    m[antiparallel] = np.diag([1.0, -1.0, -1.0])
    return m


def compute_poses(
    mesh: trimesh.Trimesh,
    seed_index: np.ndarray,
    *,
    scan_distance_mm: float,
    seed_point: np.ndarray | None = None,
) -> np.ndarray:
    """One camera pose per seed face (study 3.2.1 step 3).

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm, outward normals
    seed_index : (s,) int
    scan_distance_mm : float
    seed_point : (s, 3) float, mm, optional
        The point on each seed face the camera looks at (default: the face
        centroid, the study's rule; the surface-density rule passes its samples).

    Returns
    -------
    (s, 4, 4) float64 homogeneous poses: origin = seed point + d * normal,
    optical axis +Z = -normal.
    """
    seed_index = np.asarray(seed_index, dtype=np.int64)
    if seed_index.ndim != 1:
        raise ValueError("seed_index must be (s,)")
    if scan_distance_mm <= 0:
        raise ValueError(f"scan_distance_mm must be positive, got {scan_distance_mm}")
    centroid = seed_points_of(mesh, seed_index, seed_point)
    normal = np.asarray(mesh.face_normals, dtype=np.float64)[seed_index]
    poses = np.zeros((seed_index.size, 4, 4))
    poses[:, :3, :3] = rotation_to_axis(-normal)
    poses[:, :3, 3] = centroid + scan_distance_mm * normal
    poses[:, 3, 3] = 1.0
    return poses


def seed_points_of(mesh: trimesh.Trimesh, seed_index: np.ndarray, seed_point: np.ndarray | None = None) -> np.ndarray:
    """The point each candidate looks at: ``seed_point`` if given, else the seed faces' centroids.

    Returns
    -------
    (s, 3) float64, mm
    """
    seed_index = np.asarray(seed_index, dtype=np.int64)
    if seed_point is None:
        return np.asarray(mesh.triangles_center, dtype=np.float64)[seed_index]
    seed_point = np.asarray(seed_point, dtype=np.float64)
    if seed_point.shape != (seed_index.size, 3):
        raise ValueError(f"seed_point must be (s, 3) with s = {seed_index.size}, got {seed_point.shape}")
    return seed_point


def check_pose_validity(
    scene: PartScene,
    mesh: trimesh.Trimesh,
    poses: np.ndarray,
    seed_index: np.ndarray,
    *,
    sphere_radius_mm: float,
    seed_point: np.ndarray | None = None,
) -> np.ndarray:
    """Why each pose is dropped, or that it is valid (study 3.2.1 steps 4-5).

    Parameters
    ----------
    scene : PartScene of ``mesh``
    mesh : trimesh.Trimesh, mm
    poses : (s, 4, 4) float
    seed_index : (s,) int
    sphere_radius_mm : float
        Radius of the camera's collision sphere.
    seed_point : (s, 3) float, mm, optional
        The point each pose looks at (default: the seed face's centroid).

    Returns
    -------
    (s,) uint8 reason codes (`viewplan.constants.REASON_*`): valid, the camera
    sphere reaches the surface, the origin is inside the part, the origin is in a
    sealed void (`in_sealed_void`: no path from outside reaches it), or the segment
    from the origin to the seed centroid hits another face first.
    """
    poses = np.asarray(poses, dtype=np.float64)
    origin = poses[:, :3, 3]  # (s, 3)
    reason = np.full(origin.shape[0], REASON_VALID, dtype=np.uint8)
    if origin.shape[0] == 0:
        return reason
    collides = scene.distance(origin) < sphere_radius_mm
    inside = scene.inside(origin) & ~collides
    reason[collides] = REASON_COLLISION
    reason[inside] = REASON_INSIDE
    free = reason == REASON_VALID
    reason[np.flatnonzero(free)[in_sealed_void(mesh, origin[free])]] = REASON_ENCLOSED
    # occlusion of the seed: first hit along the ray must be the seed face itself
    target = seed_points_of(mesh, seed_index, seed_point)
    ray = target - origin
    dist = np.linalg.norm(ray, axis=1)
    t_hit, hit_face = scene.cast(origin, ray / dist[:, None])
    reached = (hit_face == seed_index) | (t_hit >= dist * (1.0 - tol.occlusion_rel) - tol.ray_hit_eps)
    reason[(reason == REASON_VALID) & ~reached] = REASON_OCCLUDED
    return reason


def in_sealed_void(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Whether each point outside the material lies in a sealed void (a closed inner cavity).

    A cleaned part's cavities are its bodies of negative volume (wound inward,
    `viewplan.geometry.mesh.load_part`).  A point outside the material is in a void
    when the solid bodies alone (cavities left out) enclose it: then no path from the
    outside air reaches it, so neither a camera nor a tour can get there.  A part
    without cavities (the usual case) costs one pass over its faces.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed part, mm, every body outward and every cavity inward.
    points : (q, 3) float, mm
        Points outside the material (``PartScene.inside`` False).

    Returns
    -------
    (q,) bool
        Inside a solid body's outer shell, i.e. in one of its cavities.  Decided by
        the parity of the solid bodies, so a void inside a solid inside a void
        inside a solid (three levels of nesting) is not recognised.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(points), dtype=bool)
    if len(points) == 0 or len(mesh.faces) == 0:
        return out
    shells = _solid_shells(mesh)
    return out if shells is None else shells.inside(points)


#: `_solid_shells` of the last meshes asked (the top-up validates its tilted poses slot by slot, up to 24 calls
#: on one mesh: on the 199k-face turbine blade the bodies cost 0.15 s a call)
_SHELLS: dict[tuple, PartScene | None] = {}


def _solid_shells(mesh: trimesh.Trimesh) -> PartScene | None:
    """A scene of the solid bodies of a part that has cavities, else None; kept for the same mesh (same arrays)."""
    key = (id(mesh), hash(mesh.faces), hash(mesh.vertices))
    if key in _SHELLS:
        return _SHELLS[key]
    faces = np.asarray(mesh.faces, dtype=np.int64)
    labels = body_labels(faces)
    nb = int(labels.max()) + 1
    shells = None
    if nb > 1:
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        tri = vertices[faces] - vertices.min(axis=0)  # (f, 3, 3)
        per_face = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0
        volume = np.bincount(labels, weights=per_face, minlength=nb)  # (b,) mm^3, cavities negative
        if (volume < 0).any():
            solid = (volume > 0)[labels]  # (f,) faces of the solid bodies
            shells = PartScene(trimesh.Trimesh(vertices, faces[solid], process=False))
    if len(_SHELLS) >= 2:
        _SHELLS.pop(next(iter(_SHELLS)))
    _SHELLS[key] = shells
    return shells
