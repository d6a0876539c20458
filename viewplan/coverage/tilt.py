"""Tilted candidate views: cameras leaning away from a seed's normal, still aimed at its point.

A seed's own candidate looks straight down its normal (`viewpoints.compute_poses`).
Where that pose is invalid (its camera sphere touches a wall, the view is occluded
by an overhang), a camera tilted away from the normal by up to ``tilt_deg`` and
aimed at the same surface point often sees it.  This module draws those tilted
directions on rings of a cone around the normal, turns them into poses with the
same roll convention as `compute_poses`, and keeps the valid ones per point
(`rescue_poses`), smallest tilt first.

The camera looks at the point along the direction, so the glance angle of the
point's own face is exactly the tilt: ``tilt_deg <= glance_max_deg`` keeps the
point itself measurable by the glance test.

Glossary: k surface points (seeds), m = rings * azimuths directions per point,
n kept poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from viewplan.constants import REASON_VALID
from viewplan.coverage.viewpoints import check_pose_validity, rotation_to_axis
from viewplan.geometry.raycast import PartScene

__all__ = ["RescueStats", "tilt_directions", "tilted_poses", "rescue_poses"]

#: points per validation batch in `rescue_poses` (k * m poses of 128 bytes at most per batch)
_BATCH_POINTS = 16384


@dataclass(frozen=True)
class RescueStats:
    """What `rescue_poses` did.

    Attributes
    ----------
    points : int
        Points offered.
    tried : int
        Tilted poses validated (poses of points already served are not tried).
    valid : int
        Tried poses found valid.
    rescued : int
        Points that received at least one pose.
    """

    points: int
    tried: int
    valid: int
    rescued: int


def _check_tilt(tilt_deg: float, rings: int, azimuths: int) -> None:
    """Refuse a tilt outside (0, 90] degrees or fewer than one ring or azimuth."""
    if not 0.0 < float(tilt_deg) <= 90.0:
        raise ValueError(f"tilt_deg must lie in (0, 90], got {tilt_deg}")
    if int(rings) < 1 or int(rings) != rings:
        raise ValueError(f"rings must be an integer >= 1, got {rings}")
    if int(azimuths) < 1 or int(azimuths) != azimuths:
        raise ValueError(f"azimuths must be an integer >= 1, got {azimuths}")


def _unit_normals(normals: np.ndarray) -> np.ndarray:
    """(k, 3) normals checked finite and non-zero, returned unit length (float64)."""
    normals = np.asarray(normals, dtype=np.float64)
    if normals.ndim != 2 or normals.shape[1] != 3:
        raise ValueError(f"normals must be (k, 3), got {normals.shape}")
    length = np.linalg.norm(normals, axis=1)
    if not np.all(np.isfinite(length)) or np.any(length <= 0):
        raise ValueError("normals must be finite and non-zero")
    return normals / length[:, None]


def _tangent_frame(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A deterministic right-handed frame (u, v, normal) per unit normal.

    ``u`` is the part axis least aligned with the normal (the first such axis on
    ties: X before Y before Z) projected onto the tangent plane and normalised, and
    ``v = normal x u``.  That axis is at least 54.7 deg from the normal, so the
    projection never degenerates, normals parallel to an axis included.

    Parameters
    ----------
    normals : (k, 3) float64, unit

    Returns
    -------
    u, v : (k, 3) float64, unit, orthogonal to each other and to the normal
    """
    axis = np.argmin(np.abs(normals), axis=1)  # (k,) first minimum on ties
    ref = np.eye(3)[axis]  # (k, 3)
    u = ref - np.einsum("ij,ij->i", ref, normals)[:, None] * normals
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(normals, u)
    return u, v


def _phases(count: int, *, azimuths: int, seed: int | None) -> np.ndarray:
    """(count,) float64 radians in [0, 2 pi / azimuths): point i's phase is draw i of ``default_rng(seed).random``."""
    return np.random.default_rng(seed).random(count) * (2.0 * np.pi / azimuths)


def _directions_from(normals: np.ndarray, phase: np.ndarray, *, tilt_deg: float, rings: int, azimuths: int) -> np.ndarray:
    """(k, m, 3) unit directions on the rings around unit normals, given each point's phase (radians)."""
    u, v = _tangent_frame(normals)
    polar = np.radians(float(tilt_deg)) * np.arange(1, rings + 1) / rings  # (rings,)
    azimuth = phase[:, None] + 2.0 * np.pi * np.arange(azimuths)[None] / azimuths  # (k, azimuths)
    # (k, azimuths, 3) unit tangents, then (k, rings, azimuths, 3) ring-major: index = ring * azimuths + azimuth
    tangent = np.cos(azimuth)[..., None] * u[:, None] + np.sin(azimuth)[..., None] * v[:, None]
    cos_p, sin_p = np.cos(polar)[None, :, None, None], np.sin(polar)[None, :, None, None]
    d = cos_p * normals[:, None, None] + sin_p * tangent[:, None]
    d = d.reshape(normals.shape[0], rings * azimuths, 3)
    return d / np.linalg.norm(d, axis=2, keepdims=True)


def tilt_directions(
    normals: np.ndarray, *, tilt_deg: float, rings: int, azimuths: int, seed: int | None
) -> np.ndarray:
    """View directions (point -> camera) on rings of the cone of half-angle ``tilt_deg`` around each normal.

    Direction ``j = r * azimuths + a`` of point i lies at polar angle
    ``tilt_deg * (r + 1) / rings`` from the normal and at azimuth
    ``phase_i + 360 * a / azimuths`` deg in the point's tangent frame ``(u, v)``:
    ``u`` is the part axis least aligned with the normal (X before Y before Z on
    ties) projected onto the tangent plane, ``v = normal x u``.  The phase
    ``phase_i`` in ``[0, 360 / azimuths)`` deg is draw i of
    ``np.random.default_rng(seed).random``, so it depends only on the seed and on
    i (appending points leaves earlier phases unchanged).  The normal itself is
    never among the directions.

    Parameters
    ----------
    normals : (k, 3) float
        Outward surface normals (normalised here; must be non-zero).
    tilt_deg : float
        Half-angle of the cone, deg, in (0, 90].
    rings : int
        Rings of equal polar step, >= 1.
    azimuths : int
        Directions per ring, evenly spaced, >= 1.
    seed : int or None
        Seed of the azimuth phases (None: fresh entropy, not reproducible).

    Returns
    -------
    (k, m, 3) float64, unit vectors, m = rings * azimuths, ring-major.
    """
    _check_tilt(tilt_deg, rings, azimuths)
    normals = _unit_normals(normals)
    phase = _phases(normals.shape[0], azimuths=int(azimuths), seed=seed)
    return _directions_from(normals, phase, tilt_deg=tilt_deg, rings=int(rings), azimuths=int(azimuths))


def _poses_from(points: np.ndarray, directions: np.ndarray, scan_distance_mm: float) -> np.ndarray:
    """(k, m, 4, 4) poses at ``point + d * direction`` with +Z along ``-direction`` (`rotation_to_axis` roll)."""
    k, m = directions.shape[:2]
    flat = directions.reshape(-1, 3)
    poses = np.zeros((k * m, 4, 4))
    poses[:, :3, :3] = rotation_to_axis(-flat)
    poses[:, :3, 3] = np.repeat(points, m, axis=0) + scan_distance_mm * flat
    poses[:, 3, 3] = 1.0
    return poses.reshape(k, m, 4, 4)


def _check_points(points: np.ndarray, normals: np.ndarray, scan_distance_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Points and unit normals as float64, both (k, 3), and a positive scan distance, or ValueError."""
    points = np.asarray(points, dtype=np.float64)
    normals = _unit_normals(normals)
    if points.shape != normals.shape:
        raise ValueError(f"points must be (k, 3) like normals {normals.shape}, got {points.shape}")
    if not scan_distance_mm > 0:
        raise ValueError(f"scan_distance_mm must be positive, got {scan_distance_mm}")
    return points, normals


def _tilt_of(k: int, *, tilt_deg: float, rings: int, azimuths: int) -> np.ndarray:
    """(k * m,) float64 deg: the ring angle of every direction, in `tilt_directions` order."""
    ring = float(tilt_deg) * np.arange(1, rings + 1) / rings
    return np.tile(np.repeat(ring, azimuths), k)


def tilted_poses(
    points: np.ndarray,
    normals: np.ndarray,
    *,
    scan_distance_mm: float,
    tilt_deg: float,
    rings: int = 2,
    azimuths: int = 6,
    seed: int | None = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera poses on the `tilt_directions` of each point, aimed at the point.

    The camera sits at ``point + scan_distance_mm * direction`` with its optical
    axis +Z along ``-direction``, through the point.  Its rotation is
    `viewpoints.rotation_to_axis` of ``-direction``, the roll convention of
    `viewpoints.compute_poses` (the minimal rotation taking the part's +Z onto the
    optical axis), so a tilt tending to zero tends to the seed's own pose.

    Parameters
    ----------
    points : (k, 3) float, mm
        The surface points looked at.
    normals : (k, 3) float
        Their outward normals.
    scan_distance_mm : float
        Distance from the point to the camera origin, > 0.
    tilt_deg, rings, azimuths, seed
        As in `tilt_directions`.

    Returns
    -------
    poses : (k * m, 4, 4) float64
        Homogeneous poses in the part frame, point-major then ring then azimuth.
    owner : (k * m,) int64
        Index of the point each pose looks at.
    tilt : (k * m,) float64, deg
        Angle between the pose's view direction and its point's normal.
    """
    points, normals = _check_points(points, normals, scan_distance_mm)
    directions = tilt_directions(normals, tilt_deg=tilt_deg, rings=rings, azimuths=azimuths, seed=seed)
    k, m = directions.shape[:2]
    poses = _poses_from(points, directions, float(scan_distance_mm)).reshape(k * m, 4, 4)
    owner = np.repeat(np.arange(k, dtype=np.int64), m)
    return poses, owner, _tilt_of(k, tilt_deg=tilt_deg, rings=int(rings), azimuths=int(azimuths))


def _rescue_batch(
    scene: PartScene, mesh: trimesh.Trimesh, points: np.ndarray, faces: np.ndarray, poses: np.ndarray,
    *, sphere_radius_mm: float, max_per_point: int,
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Validate a batch's (b, m, 4, 4) poses slot by slot, in preference order, only for points still short.

    Returns
    -------
    kept : (q, 2) int64, (point in batch, slot) of the kept poses, sorted
    count : (b,) int64 poses kept per point
    tried, valid : int
    """
    b, m = poses.shape[:2]
    count = np.zeros(b, dtype=np.int64)
    kept, tried, valid = [], 0, 0
    for slot in range(m):
        short = np.flatnonzero(count < max_per_point)  # (t,) points still wanting a pose
        if short.size == 0:
            break
        reason = check_pose_validity(
            scene, mesh, poses[short, slot], faces[short], sphere_radius_mm=sphere_radius_mm, seed_point=points[short]
        )
        good = short[reason == REASON_VALID]
        tried, valid = tried + short.size, valid + good.size
        count[good] += 1
        kept.append(np.stack([good, np.full(good.size, slot, dtype=np.int64)], axis=1))
    kept = np.concatenate(kept) if kept else np.zeros((0, 2), dtype=np.int64)
    kept = kept[np.lexsort((kept[:, 1], kept[:, 0]))]
    return kept, count, tried, valid


def _check_rescue(
    points: np.ndarray, faces: np.ndarray, *, tilt_deg: float, glance_max_deg: float, max_per_point: int
) -> np.ndarray:
    """The seed faces as (k,) int64, after refusing a tilt beyond the glance limit or a bad count."""
    if float(tilt_deg) > float(glance_max_deg):
        raise ValueError(
            f"tilt_deg ({tilt_deg}) must not exceed glance_max_deg ({glance_max_deg}): "
            "a camera tilted past the glance limit cannot measure the point it is aimed at"
        )
    if int(max_per_point) < 1 or int(max_per_point) != max_per_point:
        raise ValueError(f"max_per_point must be an integer >= 1, got {max_per_point}")
    faces = np.asarray(faces)
    if faces.shape != (len(points),) or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must be (k,) integers with k = {len(points)}, got {faces.shape} {faces.dtype}")
    return faces.astype(np.int64)


def rescue_poses(
    scene: PartScene,
    mesh: trimesh.Trimesh,
    points: np.ndarray,
    normals: np.ndarray,
    faces: np.ndarray,
    *,
    scan_distance_mm: float,
    sphere_radius_mm: float,
    tilt_deg: float,
    glance_max_deg: float,
    rings: int = 2,
    azimuths: int = 6,
    seed: int | None = 0,
    max_per_point: int = 1,
) -> tuple[np.ndarray, np.ndarray, RescueStats]:
    """Valid tilted poses for points whose own (normal) pose is invalid, at most ``max_per_point`` each.

    Each point's `tilted_poses` are validated by `viewpoints.check_pose_validity`
    (camera sphere, origin inside, sealed void, occlusion of the point on its seed
    face) in preference order, smallest tilt first, then lowest azimuth index, and
    the first ``max_per_point`` valid ones are kept; a point's remaining poses are
    not tried once it is served.  Points are processed in batches of a fixed size,
    so memory is bounded whatever k; the result does not depend on the batching
    (the azimuth phases are drawn once for all points, as in `tilt_directions`).

    Parameters
    ----------
    scene : PartScene of ``mesh``
    mesh : trimesh.Trimesh, mm, outward normals
    points : (k, 3) float, mm
        The points to rescue, on their seed faces.
    normals : (k, 3) float
        Their outward normals.
    faces : (k,) int
        The seed face each point lies on (its occlusion target).
    scan_distance_mm, sphere_radius_mm : float, mm
    tilt_deg : float, deg
        Largest tilt, in (0, 90] and not above ``glance_max_deg`` (ValueError).
    glance_max_deg : float, deg
        The camera's glance-angle limit.
    rings, azimuths, seed
        As in `tilt_directions`.
    max_per_point : int
        Poses kept per point, >= 1.

    Returns
    -------
    poses : (n, 4, 4) float64
        Valid poses, sorted by owner then preference.
    owner : (n,) int64
        Index of the point each pose looks at (``faces[owner]`` is its seed face).
    stats : RescueStats
    """
    _check_tilt(tilt_deg, rings, azimuths)
    points, normals = _check_points(points, normals, scan_distance_mm)
    faces = _check_rescue(points, faces, tilt_deg=tilt_deg, glance_max_deg=glance_max_deg, max_per_point=max_per_point)
    rings, azimuths, k = int(rings), int(azimuths), points.shape[0]
    phase = _phases(k, azimuths=azimuths, seed=seed)
    out_poses, out_owner, tried, valid, rescued = [], [], 0, 0, 0
    for start in range(0, k, _BATCH_POINTS):
        part = slice(start, min(start + _BATCH_POINTS, k))
        directions = _directions_from(normals[part], phase[part], tilt_deg=tilt_deg, rings=rings, azimuths=azimuths)
        poses = _poses_from(points[part], directions, float(scan_distance_mm))  # (b, m, 4, 4)
        kept, count, t, v = _rescue_batch(
            scene, mesh, points[part], faces[part], poses,
            sphere_radius_mm=sphere_radius_mm, max_per_point=int(max_per_point),
        )
        out_poses.append(poses[kept[:, 0], kept[:, 1]])
        out_owner.append(kept[:, 0] + start)
        tried, valid, rescued = tried + t, valid + v, rescued + int(np.count_nonzero(count))
    stats = RescueStats(points=k, tried=tried, valid=valid, rescued=rescued)
    if not out_poses:
        return np.zeros((0, 4, 4)), np.zeros(0, dtype=np.int64), stats
    return np.concatenate(out_poses), np.concatenate(out_owner).astype(np.int64), stats
