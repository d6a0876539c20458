"""Ray casting and distance queries against the part, through Open3D's Embree scene.

One `PartScene` is built per mesh and shared by every stage that casts rays
(collision, occlusion, visibility, masks).  Open3D works in float32; part
coordinates are in mm and stay well within float32's exact range for parts up to
metres across.
"""

from __future__ import annotations

import numpy as np
import trimesh

from viewplan._open3d import o3d

__all__ = ["PartScene"]


class PartScene:
    """An Open3D RaycastingScene holding the part.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed part, mm.
    threads : int
        Threads per query (0: all cores).
    """

    def __init__(self, mesh: trimesh.Trimesh, *, threads: int = 0) -> None:
        self.scene = o3d.t.geometry.RaycastingScene()
        vertices = o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, dtype=np.float32))
        triangles = o3d.core.Tensor(np.ascontiguousarray(mesh.faces, dtype=np.uint32))
        self.geometry_id = self.scene.add_triangles(vertices, triangles)
        self.threads = int(threads)
        self.rays_cast = 0

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First hit of each ray.

        Parameters
        ----------
        origins : (r, 3) float, mm
        directions : (r, 3) float, unit vectors

        Returns
        -------
        t_hit : (r,) float32, mm (inf where nothing is hit)
        face_index : (r,) int64, the face hit (-1 where nothing is hit)
        """
        origins = np.asarray(origins, dtype=np.float32).reshape(-1, 3)
        directions = np.asarray(directions, dtype=np.float32).reshape(-1, 3)
        if origins.shape[0] == 0:
            return np.zeros(0, np.float32), np.zeros(0, np.int64)
        rays = o3d.core.Tensor(np.ascontiguousarray(np.hstack([origins, directions])))
        ans = self.scene.cast_rays(rays, nthreads=self.threads)
        t_hit = ans["t_hit"].numpy()
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        prim[~np.isfinite(t_hit)] = -1
        self.rays_cast += origins.shape[0]
        return t_hit, prim

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance (mm) from each point to the surface; (q, 3) -> (q,) float32."""
        points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        if points.shape[0] == 0:
            return np.zeros(0, np.float32)
        return self.scene.compute_distance(o3d.core.Tensor(np.ascontiguousarray(points)), nthreads=self.threads).numpy()

    def inside(self, points: np.ndarray, *, votes: int = 5) -> np.ndarray:
        """Whether each point is inside the closed part.

        Decided by a majority of ``votes`` rays in different directions, never by
        one ray's parity (edge double hits make single rays unreliable).

        Parameters
        ----------
        points : (q, 3) float, mm
        votes : int, odd

        Returns
        -------
        (q,) bool
        """
        points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        if points.shape[0] == 0:
            return np.zeros(0, bool)
        occ = self.scene.compute_occupancy(
            o3d.core.Tensor(np.ascontiguousarray(points)), nthreads=self.threads, nsamples=int(votes)
        ).numpy()
        return occ > 0.5
