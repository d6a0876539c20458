"""Self-collision on the links' own meshes: which link pairs to check, and the exact test for them.

Which pairs, as MoveIt's setup assistant computes an SRDF's disabled collisions: over
``SAMPLES`` seeded random configurations within the joint limits (and the default one), a
pair of links with collision meshes is left unchecked when it is *adjacent* (fewer than two
movable joints apart), collides in the default configuration (*default*: each joint at 0, or
mid-range where 0 is outside its limits, as MoveIt's default state), collides in at least
``ALWAYS_FRACTION`` of the samples (*always*) or in none of them (*never*).  Every other pair is
checked.

How: the links' capsules (:mod:`viewplan.robot.envelopes`, the whole surface inside) are the
broad phase; where the capsules of a checked pair overlap, the meshes decide (`meshes_collide`):
two closed triangle meshes intersect when an edge of one crosses the other's surface
(edges cast as rays of their own length on an Open3D RaycastingScene) or when one lies
inside the other (a vertex of it inside the other, by Open3D's occupancy).  The camera body
(a capsule) against a link: the link's mesh decides too (`mesh_capsule_collide`).  Envelopes
alone reject free states: on the Panda the capsules of link 5 against link 7 and the hand
overlapped in 30 % and 16 % of random configurations, their meshes in 7 % and 8 % (both pairs
touch in the default state and are left out); the UR5's base against its upper arm, 78 % and 3 %.

Deterministic: the samples come from ``numpy.random.default_rng(seed)``; the ray casts are
exact per ray.  Lengths in metres, as the URDF's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np

from viewplan._open3d import o3d
from viewplan.robot.envelopes import unique_edges

__all__ = ["SAMPLES", "ALWAYS_FRACTION", "STATES_PER_CAST", "CAPSULE_STEP_M", "LinkMeshes", "meshes_collide",
           "mesh_capsule_collide", "classify_link_pairs", "link_meshes_of_chain"]

#: random configurations the pair classification samples (MoveIt's setup assistant offers 10,000 by default;
#: here fewer, since every plan builds its model)
SAMPLES = 2000
#: a pair colliding in at least this share of the samples always collides (the setup assistant's default, 95 %)
ALWAYS_FRACTION = 0.95
#: configurations whose edges one ray cast takes (memory bound only; results do not depend on it)
STATES_PER_CAST = 512
#: spacing of the points along a capsule's segment tested against a link's mesh, m
CAPSULE_STEP_M = 0.002


@dataclass(frozen=True, eq=False)
class LinkMeshes:
    """The collision meshes of an arm's links, each fixed in the model frame it moves with.

    Attributes
    ----------
    names : (l,) tuple of str, the links
    frame : (l,) tuple of int, the frame of :func:`viewplan.robot.kinematics.fk_frames` each moves with
    T_frame_link : (l, 4, 4) float, m, the link in that frame
    vertices : (l,) tuple of (v, 3) float, m, in the link's frame
    faces : (l,) tuple of (f, 3) int
    checked : tuple of (int, int), the link pairs (indices into ``names``) checked on their meshes
    classes : tuple of (str, str, str), every other pair of links and why it is not checked
        ('adjacent', 'default', 'always', 'never')
    capsule_link : tuple of int, the link (index into ``names``) each of the model's link capsules envelops
    """

    names: tuple[str, ...]
    frame: tuple[int, ...]
    T_frame_link: np.ndarray
    vertices: tuple[np.ndarray, ...]
    faces: tuple[np.ndarray, ...]
    checked: tuple[tuple[int, int], ...] = ()
    classes: tuple[tuple[str, str, str], ...] = ()
    capsule_link: tuple[int, ...] = ()
    _scenes: dict = field(default_factory=dict, init=False, compare=False, repr=False)

    def __getstate__(self):  # Open3D scenes do not pickle: they are rebuilt on first use
        state = dict(self.__dict__)
        state["_scenes"] = {}
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)

    def scene(self, i: int):
        """Link ``i``'s RaycastingScene, in its own frame (built once)."""
        got = self._scenes.get(i)
        if got is None:
            got = o3d.t.geometry.RaycastingScene()
            got.add_triangles(o3d.core.Tensor(np.ascontiguousarray(self.vertices[i], np.float32)),
                              o3d.core.Tensor(np.ascontiguousarray(self.faces[i], np.uint32)))
            self._scenes[i] = got
        return got

    def edges(self, i: int) -> np.ndarray:
        """(e, 2) int: link ``i``'s unique edges."""
        key = ("edges", i)
        got = self._scenes.get(key)
        if got is None:
            got = self._scenes[key] = unique_edges(self.faces[i])
        return got

    def box(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(3,), (3,) m: link ``i``'s bounding box in its own frame, grown by 1 um."""
        V = np.asarray(self.vertices[i], np.float64)
        return V.min(axis=0) - 1e-6, V.max(axis=0) + 1e-6

    def link_poses(self, F_base_frame: np.ndarray) -> np.ndarray:
        """(n, l, 4, 4) m: every link in the base frame, from the model frames (n, d + 1, 4, 4) m."""
        return F_base_frame[:, list(self.frame)] @ self.T_frame_link[None]


@numba.njit(cache=True, nogil=True)
def _posed_near_edges(V, E, R, t, lo, hi, P, near):  # pragma: no cover - compiled
    """P (s, v, 3) <- the vertices V (v, 3) posed by R (s, 3, 3), t (s, 3); near (s, e) <- edge e's box meets [lo, hi]."""
    for k in range(R.shape[0]):
        for i in range(V.shape[0]):
            for r in range(3):
                P[k, i, r] = R[k, r, 0] * V[i, 0] + R[k, r, 1] * V[i, 1] + R[k, r, 2] * V[i, 2] + t[k, r]
        for e in range(E.shape[0]):
            a, b = E[e, 0], E[e, 1]
            ok = True
            for r in range(3):
                if min(P[k, a, r], P[k, b, r]) > hi[r] or max(P[k, a, r], P[k, b, r]) < lo[r]:
                    ok = False
                    break
            near[k, e] = ok


def _edges_cross(meshes: LinkMeshes, a: int, b: int, T_b_a: np.ndarray) -> np.ndarray:
    """(n,) bool: an edge of link ``a`` posed at ``T_b_a`` (n, 4, 4) in ``b``'s frame crosses ``b``'s surface,
    or ``a`` lies inside ``b``.  Only the edges whose own box meets ``b``'s are cast (a far edge cannot cross)."""
    V = np.ascontiguousarray(meshes.vertices[a], np.float64)
    E = np.ascontiguousarray(meshes.edges(a))
    scene = meshes.scene(b)
    lo, hi = meshes.box(b)
    out = np.zeros(T_b_a.shape[0], bool)
    for s0 in range(0, T_b_a.shape[0], STATES_PER_CAST):
        T = np.ascontiguousarray(T_b_a[s0 : s0 + STATES_PER_CAST])
        P = np.empty((T.shape[0], V.shape[0], 3))
        near = np.empty((T.shape[0], E.shape[0]), np.bool_)
        _posed_near_edges(V, E, np.ascontiguousarray(T[:, :3, :3]), np.ascontiguousarray(T[:, :3, 3]), lo, hi, P, near)
        near_s, near_e = np.nonzero(near)
        if near_s.size:
            o = P[near_s, E[near_e, 0]]
            d = P[near_s, E[near_e, 1]] - o  # rays of the edges' own length
            rays = np.ascontiguousarray(np.hstack([o, d]), np.float32)
            t_hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
            out[s0 + np.unique(near_s[t_hit <= 1.0])] = True
        # a inside b: a vertex of a inside b (only where it lies in b's box)
        first = P[:, 0]
        maybe = np.flatnonzero(np.all((first >= lo) & (first <= hi), axis=1) & ~out[s0 : s0 + T.shape[0]])
        if maybe.size:
            occ = scene.compute_occupancy(o3d.core.Tensor(np.ascontiguousarray(first[maybe], np.float32)), nsamples=3)
            out[s0 + maybe[occ.numpy() > 0.5]] = True
    return out


def meshes_collide(meshes: LinkMeshes, a: int, b: int, T_base_a: np.ndarray, T_base_b: np.ndarray) -> np.ndarray:
    """(n,) bool: the meshes of links ``a`` and ``b`` at poses (n, 4, 4) m in the base frame intersect.

    Exact for closed meshes: an edge of either crosses the other's surface, or one lies inside the other.
    """
    T_base_a = np.asarray(T_base_a, np.float64).reshape(-1, 4, 4)
    T_base_b = np.asarray(T_base_b, np.float64).reshape(-1, 4, 4)
    if T_base_a.shape[0] == 0:
        return np.zeros(0, bool)
    T_b_a = np.linalg.inv(T_base_b) @ T_base_a
    hit = _edges_cross(meshes, a, b, T_b_a)
    rest = np.flatnonzero(~hit)
    if rest.size:
        hit[rest] = _edges_cross(meshes, b, a, np.linalg.inv(T_b_a[rest]))
    return hit


def mesh_capsule_collide(meshes: LinkMeshes, i: int, T_base_link: np.ndarray, a_m: np.ndarray, b_m: np.ndarray,
                         radius_m: float) -> np.ndarray:
    """(n,) bool: link ``i``'s mesh at poses (n, 4, 4) m comes within ``radius_m`` of the segments a, b (n, 3) m.

    A capsule (the camera body) against a link's closed mesh: the signed distance of points along the
    segment, ``CAPSULE_STEP_M`` apart, below the radius plus half that step (so never a miss: a segment
    point lies within half a step of a sample; inside the mesh the distance is negative).
    """
    T = np.asarray(T_base_link, np.float64).reshape(-1, 4, 4)
    if T.shape[0] == 0:
        return np.zeros(0, bool)
    Ti = np.linalg.inv(T)
    a = np.einsum("nij,nj->ni", Ti[:, :3, :3], np.asarray(a_m, float)) + Ti[:, :3, 3]  # in the link's frame
    b = np.einsum("nij,nj->ni", Ti[:, :3, :3], np.asarray(b_m, float)) + Ti[:, :3, 3]
    k = max(2, int(np.ceil(float(np.max(np.linalg.norm(b - a, axis=1))) / CAPSULE_STEP_M)) + 1)
    w = np.linspace(0.0, 1.0, k)[None, :, None]
    pts = a[:, None] + w * (b - a)[:, None]  # (n, k, 3)
    d = meshes.scene(i).compute_signed_distance(o3d.core.Tensor(np.ascontiguousarray(pts.reshape(-1, 3), np.float32)),
                                                nsamples=3).numpy().reshape(T.shape[0], k)
    step = float(np.max(np.linalg.norm(b - a, axis=1))) / (k - 1)
    return (d < radius_m + step / 2).any(axis=1)


def classify_link_pairs(meshes: LinkMeshes, fk_frames, q_min_rad, q_max_rad, *, broad=None, samples: int = SAMPLES,
                        seed: int = 0) -> tuple[tuple[tuple[int, int], ...], tuple[tuple[str, str, str], ...]]:
    """The link pairs to check and why the others are not (see the module).

    Parameters
    ----------
    meshes : LinkMeshes
    fk_frames : callable, (n, d) rad -> (n, d + 1, 4, 4) m, the model frames
    q_min_rad, q_max_rad : (d,) joint limits
    broad : callable, optional, ``(i, j, F) -> (n,) bool``: False where links i and j certainly do not
        touch (their envelopes are apart), so their meshes need no test
    samples, seed : the random configurations

    Returns
    -------
    checked : tuple of (i, j), i < j
    classes : tuple of (name_i, name_j, why) for the pairs left unchecked
    """
    lo, hi = np.asarray(q_min_rad, float), np.asarray(q_max_rad, float)
    rng = np.random.default_rng(seed)
    default = np.where((lo <= 0.0) & (hi >= 0.0), 0.0, (lo + hi) / 2)  # MoveIt's default state
    q = np.vstack([default[None], lo + (hi - lo) * rng.random((int(samples), lo.size))])
    F = fk_frames(q)
    T = meshes.link_poses(F)  # (n, l, 4, 4)
    checked, classes = [], []
    n_links = len(meshes.names)
    for i in range(n_links):
        for j in range(i + 1, n_links):
            why = ""
            if abs(meshes.frame[i] - meshes.frame[j]) < 2:
                why = "adjacent"
            else:
                near = np.ones(q.shape[0], bool) if broad is None else np.asarray(broad(i, j, F), bool)
                hit = np.zeros(q.shape[0], bool)
                idx = np.flatnonzero(near)
                hit[idx] = meshes_collide(meshes, i, j, T[idx, i], T[idx, j])
                if hit[0]:
                    why = "default"
                elif hit[1:].mean() >= ALWAYS_FRACTION:
                    why = "always"
                elif not hit[1:].any():
                    why = "never"
            if why:
                classes.append((meshes.names[i], meshes.names[j], why))
            else:
                checked.append((i, j))
    return tuple(checked), tuple(classes)


def link_meshes_of_chain(chain, frame_of_link: np.ndarray, T_frame_link: dict) -> LinkMeshes:
    """The collision meshes of a URDF chain's links (`viewplan.robot.urdf.UrdfChain.geometry`), unclassified.

    ``frame_of_link`` (k + 1,) int: the model frame each chain link moves with; ``T_frame_link`` maps a
    link's name to its (4, 4) pose in that frame (m).
    """
    import trimesh

    index = {name: i for i, name in enumerate(chain.link_names)}
    geoms = list(chain.geometry)
    merged = [trimesh.Trimesh(np.asarray(g.vertices_m, np.float64), np.asarray(g.faces, np.int64), process=True)
              for g in geoms]  # shared vertices: each edge once
    return LinkMeshes(
        names=tuple(g.link for g in geoms),
        frame=tuple(int(frame_of_link[index[g.link]]) for g in geoms),
        T_frame_link=np.stack([np.asarray(T_frame_link[g.link], float) for g in geoms]) if geoms else np.zeros((0, 4, 4)),
        vertices=tuple(np.asarray(m.vertices, np.float64) for m in merged),
        faces=tuple(np.asarray(m.faces, np.int64) for m in merged),
    )
