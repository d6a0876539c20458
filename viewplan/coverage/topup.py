"""The top-up: a candidate of its own for every point no first-round candidate measures.

After the first round of visibility, the points (faces' centroids, or coverage
samples) that no candidate measures are thinned to a spacing; each gets its
study-rule pose (the point plus the scanning distance along its normal, aimed
back at it).  Where that pose is invalid (its camera sphere collides, its origin
is inside the part or a sealed void, its point is occluded) and ``tilt_deg`` is
above zero, poses aimed at the same point from directions inside a cone about
the normal are tried (`viewplan.coverage.tilt.rescue_poses`: seeded,
deterministic azimuths), and the first that passes the same validity tests is
kept beside the invalid normal pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from viewplan.constants import REASON_VALID
from viewplan.coverage import viewpoints as vp
from viewplan.coverage.candidate_points import thin_points
from viewplan.geometry.raycast import PartScene

__all__ = ["TopUp", "topup_candidates"]


@dataclass(frozen=True)
class TopUp:
    """The top-up's candidates, in the layouts of the seeds, poses and validity artifacts.

    Attributes
    ----------
    seed_index : (t,) int64, the face each candidate looks at
    seed_point : (t, 3) float64, mm, the point it is aimed at
    poses : (t, 4, 4) float64
    reason : (t,) uint8, `viewplan.constants.REASON_*`
    tilted : (t,) bool, a tilted pose (aimed at the point from off its normal)
    points : int, unmeasured points thinned to the spacing (one normal pose each)
    """

    seed_index: np.ndarray
    seed_point: np.ndarray
    poses: np.ndarray
    reason: np.ndarray
    tilted: np.ndarray
    points: int


def topup_candidates(
    scene: PartScene, mesh: trimesh.Trimesh, point: np.ndarray, normal: np.ndarray, face: np.ndarray, *,
    spacing_mm: float, scan_distance_mm: float, sphere_radius_mm: float, seed: int,
    tilt_deg: float = 0.0, glance_max_deg: float = 90.0, tilt_rings: int = 2, tilt_azimuths: int = 6,
) -> TopUp:
    """Candidates for the unmeasured points ``point`` (see the module).

    Parameters
    ----------
    scene, mesh : the part (mm)
    point : (m, 3) float, mm, the unmeasured points
    normal : (m, 3) float, their outward unit normals
    face : (m,) int, their faces
    spacing_mm : float, the top-up's Poisson-disk spacing
    scan_distance_mm, sphere_radius_mm : float, the camera's
    seed : int
    tilt_deg : float, deg, the cone's half angle (0: normal poses only)
    glance_max_deg : float, deg, the camera's glance limit (``tilt_deg`` may not exceed it)
    tilt_rings, tilt_azimuths : int, cone angles and azimuths tried per point

    Returns
    -------
    TopUp
    """
    point = np.asarray(point, dtype=np.float64).reshape(-1, 3)
    keep = np.flatnonzero(thin_points(point, spacing_mm, seed=seed))
    p, n, f = point[keep], np.asarray(normal, dtype=np.float64).reshape(-1, 3)[keep], np.asarray(face)[keep]
    f = f.astype(np.int64)
    pose = vp.compute_poses(mesh, f, scan_distance_mm=scan_distance_mm, seed_point=p)
    reason = vp.check_pose_validity(scene, mesh, pose, f, sphere_radius_mm=sphere_radius_mm, seed_point=p)
    parts = [(f, p, pose, reason, np.zeros(f.size, dtype=bool))]
    bad = np.flatnonzero(reason != REASON_VALID)
    if tilt_deg > 0 and bad.size:
        from viewplan.coverage.tilt import rescue_poses

        t_pose, owner = rescue_poses(
            scene, mesh, p[bad], n[bad], f[bad], scan_distance_mm=scan_distance_mm, sphere_radius_mm=sphere_radius_mm,
            tilt_deg=tilt_deg, glance_max_deg=glance_max_deg, rings=tilt_rings, azimuths=tilt_azimuths, seed=seed,
        )[:2]
        o = bad[np.asarray(owner, dtype=np.int64)]
        parts.append((f[o], p[o], np.asarray(t_pose, dtype=np.float64).reshape(-1, 4, 4),
                      np.full(o.size, REASON_VALID, dtype=np.uint8), np.ones(o.size, dtype=bool)))
    return TopUp(
        seed_index=np.concatenate([x[0] for x in parts]).astype(np.int64),
        seed_point=np.concatenate([x[1] for x in parts]).reshape(-1, 3),
        poses=np.concatenate([x[2] for x in parts]).reshape(-1, 4, 4),
        reason=np.concatenate([x[3] for x in parts]).astype(np.uint8),
        tilted=np.concatenate([x[4] for x in parts]),
        points=int(keep.size),
    )
