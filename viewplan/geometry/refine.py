"""Refine a closed triangle mesh until no edge is longer than a limit.

Coverage is decided per face, so faces much larger than the camera's footprint make it
coarse, and CAD exports are full of long thin triangles.  ``refine_mesh`` repeats two
steps until every edge is short enough:

1. Delaunay edge flips between *coplanar* neighbours (a few passes): the fans of long
   slivers CAD tessellators put on planar faces become well-shaped triangles, with the
   surface unchanged.
2. Conforming longest-edge bisection: every edge that is longer than the limit and is
   the longest edge of one of its faces is split at its midpoint, all at once, and each
   face is re-triangulated by the template of its split edges (1 -> 2, 2 -> 3, 3 -> 4).
   A shared edge is split once for both its faces, so there are no T-junctions and a
   closed mesh stays closed; the new vertices lie on the old flat faces, so area and
   volume are unchanged up to rounding.

No vertex is moved, so curved surfaces keep exactly the facets they had (unlike
isotropic remeshing, which would have to project onto a surface it does not know).

Glossary: v vertices, f faces, e edges.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import trimesh

from viewplan.constants import mesh_tol

__all__ = ["refine_mesh", "default_max_edge_mm", "default_max_edge_for", "REFINE_METHOD"]

#: the name recorded in reports and lineage
REFINE_METHOD = "conforming longest-edge bisection with coplanar Delaunay flips"


def default_max_edge_mm(
    *,
    scan_distance_mm: float = 20.0,
    fov_h_deg: float = 120.0,
    fov_v_deg: float = 120.0,
    dov_min_mm: float = 18.0,
    dov_max_mm: float = 22.0,
) -> float:
    """Default refinement limit derived from the camera.

    ``min(0.6 * (dov_max - dov_min), 0.035 * footprint)``, where footprint is the
    smaller side of the field of view at the scanning distance, ``2 d tan(fov / 2)``.

    Why: a face counts as measured only if its centroid is inside the depth of view, so
    a face that straddles the near or far end of the depth of view is all in or all out;
    its size must stay well under the depth-of-view width for that decision to be
    right for most of its area.  The study remeshed its bunny to 1.6 mm edges with its
    4 mm wide depth of view (DoV [18, 22] mm, d 20 mm), i.e. a *mean* edge of 0.4 of
    the width.  ``refine_mesh`` limits the *longest* edge, and its bisection leaves a
    mean edge of about 0.68 of the limit (measured on the four NIST parts: 0.66-0.71),
    so the limit is 0.6 of the width: 2.4 mm for the study's camera, giving a mean edge
    of about 1.6 mm, and leaving the shared 1.68 mm isotropic bunny (longest edge
    2.35 mm) untouched, as the study's own mesh was.  The footprint term (2.42 mm for
    the study's 69 mm footprint) keeps faces small against what one camera sees when the
    depth of view is very deep, or zero wide.

    Parameters
    ----------
    scan_distance_mm : float
        Camera offset from its seed face (mm), > 0.
    fov_h_deg, fov_v_deg : float
        Angular fields of view (deg), in (0, 180).
    dov_min_mm, dov_max_mm : float
        Depth of view (mm), min <= max.

    Returns
    -------
    float
        Edge length limit (mm), > 0.
    """
    if not scan_distance_mm > 0:
        raise ValueError(f"scan_distance_mm must be > 0, got {scan_distance_mm}")
    if not (0 < fov_h_deg < 180 and 0 < fov_v_deg < 180):
        raise ValueError(f"fields of view must be in (0, 180) deg, got {fov_h_deg}, {fov_v_deg}")
    if dov_min_mm > dov_max_mm:
        raise ValueError(f"dov_min_mm ({dov_min_mm}) must not exceed dov_max_mm ({dov_max_mm})")
    footprint = 2.0 * scan_distance_mm * math.tan(math.radians(min(fov_h_deg, fov_v_deg)) / 2.0)
    by_footprint = mesh_tol.max_edge_footprint_fraction * footprint
    by_dov = mesh_tol.max_edge_dov_fraction * (dov_max_mm - dov_min_mm)
    return float(min(by_dov, by_footprint)) if by_dov > 0 else float(by_footprint)


def default_max_edge_for(camera: Any) -> float:
    """``default_max_edge_mm`` for a ``viewplan.config.CameraConfig``."""
    return default_max_edge_mm(
        scan_distance_mm=camera.scan_distance_mm,
        fov_h_deg=camera.fov_h_deg,
        fov_v_deg=camera.fov_v_deg,
        dov_min_mm=camera.dov_min_mm,
        dov_max_mm=camera.dov_max_mm,
    )


def _split_pass(vertices: np.ndarray, faces: np.ndarray, max_edge_mm: float) -> tuple[np.ndarray, np.ndarray, int]:
    """One pass: split long edges that are some face's longest; returns the number split."""
    f = len(faces)
    face_edges = faces[:, [0, 1, 1, 2, 2, 0]].reshape(f, 3, 2)  # (f, 3, 2): edge k = v_k -> v_k+1
    nv = len(vertices)
    lo = face_edges.min(axis=2)
    hi = face_edges.max(axis=2)
    keys = (lo * nv + hi).ravel()  # (3f,) int64, one per undirected edge
    unique_keys, edge_index = np.unique(keys, return_inverse=True)
    unique_edges = np.column_stack([unique_keys // nv, unique_keys % nv])  # (e, 2)
    edge_index = edge_index.reshape(f, 3)  # (f, 3) edge id of each face edge
    length = np.linalg.norm(vertices[unique_edges[:, 0]] - vertices[unique_edges[:, 1]], axis=1)
    # split only edges that are the longest of one of their faces (longest-edge
    # bisection): the short edges of a sliver are left alone, so it is cut across
    longest = np.zeros(len(unique_edges), dtype=bool)
    face_len = length[edge_index]  # (f, 3)
    longest[edge_index[np.arange(f), np.argmax(face_len, axis=1)]] = True
    long_edge = (length > max_edge_mm) & longest  # (e,)
    n_split = int(long_edge.sum())
    if n_split == 0:
        return vertices, faces, 0
    mid_index = np.full(len(unique_edges), -1, dtype=np.int64)
    mid_index[long_edge] = len(vertices) + np.arange(n_split)
    mids = 0.5 * (vertices[unique_edges[long_edge, 0]] + vertices[unique_edges[long_edge, 1]])
    vertices = np.concatenate([vertices, mids])

    split = long_edge[edge_index]  # (f, 3)
    mid = mid_index[edge_index]  # (f, 3)
    k = split.sum(axis=1)
    # rotation that brings each face to its canonical pattern
    roll = np.zeros(f, dtype=np.int64)
    one = k == 1
    roll[one] = np.argmax(split[one], axis=1)  # split edge becomes edge 0
    two = k == 2
    roll[two] = (np.argmin(split[two], axis=1) + 1) % 3  # unsplit edge becomes edge 2
    cols = (np.arange(3)[None, :] + roll[:, None]) % 3  # (f, 3)
    v = np.take_along_axis(faces, cols, axis=1)
    m = np.take_along_axis(mid, cols, axis=1)

    out = [faces[k == 0]]
    # one split edge (v0 v1 at m0)
    v1, m1 = v[one], m[one]
    out += [np.column_stack([v1[:, 0], m1[:, 0], v1[:, 2]]), np.column_stack([m1[:, 0], v1[:, 1], v1[:, 2]])]
    # two split edges (m0 on v0 v1, m1 on v1 v2): corner at v1, quad v0 m0 m1 v2 by its shorter diagonal
    v2, m2 = v[two], m[two]
    out.append(np.column_stack([m2[:, 0], v2[:, 1], m2[:, 1]]))
    d_a = np.linalg.norm(vertices[v2[:, 0]] - vertices[m2[:, 1]], axis=1)  # v0 - m1
    d_b = np.linalg.norm(vertices[m2[:, 0]] - vertices[v2[:, 2]], axis=1)  # m0 - v2
    use_a = d_a <= d_b
    va, ma = v2[use_a], m2[use_a]
    out += [np.column_stack([va[:, 0], ma[:, 0], ma[:, 1]]), np.column_stack([va[:, 0], ma[:, 1], va[:, 2]])]
    vb, mb = v2[~use_a], m2[~use_a]
    out += [np.column_stack([vb[:, 0], mb[:, 0], vb[:, 2]]), np.column_stack([mb[:, 0], mb[:, 1], vb[:, 2]])]
    # three split edges: 1 -> 4
    three = k == 3
    v3, m3 = faces[three], mid[three]
    out += [
        np.column_stack([v3[:, 0], m3[:, 0], m3[:, 2]]),
        np.column_stack([m3[:, 0], v3[:, 1], m3[:, 1]]),
        np.column_stack([m3[:, 2], m3[:, 1], v3[:, 2]]),
        np.column_stack([m3[:, 0], m3[:, 1], m3[:, 2]]),
    ]
    return vertices, np.concatenate(out).astype(np.int64), n_split


def _flip_pass(
    vertices: np.ndarray, faces: np.ndarray, *, cos_coplanar: float, max_edge_mm: float
) -> tuple[np.ndarray, int]:
    """Delaunay edge flips between coplanar neighbours; returns faces and flips made.

    An edge a-b shared by (a, b, c) and (b, a, d) lying in one plane is replaced by c-d,
    giving (c, a, d) and (c, d, b), when the angles at c and d add up to more than pi
    (the Delaunay criterion, which also implies the quad is convex).  Coplanar, so the
    surface does not change; each face takes part in at most one flip per pass.  Only
    edges of faces longer than ``max_edge_mm`` (those still to be split) are tried.
    """
    f = len(faces)
    nv = len(vertices)
    tri = vertices[faces]  # (f, 3, 3)
    side = tri[:, [1, 2, 0]] - tri  # (f, 3, 3): edge k = v_k -> v_k+1
    side2 = np.einsum("fkj,fkj->fk", side, side)  # (f, 3) squared lengths
    # only faces that will still be split are worth flipping
    long_face = np.flatnonzero(side2.max(axis=1) > max_edge_mm**2)
    if len(long_face) == 0:
        return faces, 0
    # corner k+2 is opposite edge k; only an obtuse corner can fail the Delaunay test:
    # (v_k - v_k+2) . (v_k+1 - v_k+2) < 0
    s_long = side[long_face]
    dot = -np.einsum("fkj,fkj->fk", s_long[:, [2, 0, 1]], s_long[:, [1, 2, 0]])
    fk = np.flatnonzero(dot.ravel() < 0)
    h1 = 3 * long_face[fk // 3] + fk % 3
    if len(h1) == 0:
        return faces, 0

    def unit_normal(index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = np.cross(side[index, 0], -side[index, 2])
        length = np.linalg.norm(n, axis=1)
        return n / np.where(length > 0, length, 1.0)[:, None], length > 0

    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)  # (3f, 2), half-edge h = 3 * face + k
    keys = directed[:, 0] * nv + directed[:, 1]
    order = np.argsort(keys)
    sorted_keys = keys[order]
    twin_key = directed[h1, 1] * nv + directed[h1, 0]
    pos = np.minimum(np.searchsorted(sorted_keys, twin_key), len(sorted_keys) - 1)
    has_twin = sorted_keys[pos] == twin_key
    h1, pos = h1[has_twin], pos[has_twin]
    h2 = order[pos]
    f1, k1 = h1 // 3, h1 % 3
    f2, k2 = h2 // 3, h2 % 3
    n1, ok1 = unit_normal(f1)
    n2, ok2 = unit_normal(f2)
    valid = ok1 & ok2 & (np.einsum("ij,ij->i", n1, n2) > cos_coplanar)
    f1, k1, f2, k2 = f1[valid], k1[valid], f2[valid], k2[valid]
    a = faces[f1, k1]
    b = faces[f1, (k1 + 1) % 3]
    c = faces[f1, (k1 + 2) % 3]
    d = faces[f2, (k2 + 2) % 3]

    def angle(at: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        u = vertices[p] - vertices[at]
        w = vertices[q] - vertices[at]
        cosv = np.einsum("ij,ij->i", u, w) / (np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1))
        return np.arccos(np.clip(cosv, -1.0, 1.0))

    excess = angle(c, a, b) + angle(d, b, a) - np.pi  # > 0: not Delaunay
    cand = np.flatnonzero(excess > 1e-9)
    if len(cand) == 0:
        return faces, 0
    # independent set: a candidate is taken when it is the worst edge of both its faces
    # (unique integer priorities: larger excess first, ties by edge order)
    ranked = cand[np.lexsort((cand, -excess[cand]))]
    prio = np.empty(len(ranked), dtype=np.int64)
    prio[:] = np.arange(len(ranked), 0, -1)
    best = np.zeros(f, dtype=np.int64)
    np.maximum.at(best, f1[ranked], prio)
    np.maximum.at(best, f2[ranked], prio)
    cand = ranked[(best[f1[ranked]] == prio) & (best[f2[ranked]] == prio)]
    # the new edge c-d must not exist already, nor be made twice
    cc, dd = c[cand], d[cand]

    def exists(key: np.ndarray) -> np.ndarray:
        at = np.minimum(np.searchsorted(sorted_keys, key), len(sorted_keys) - 1)
        return sorted_keys[at] == key

    fresh = ~exists(cc * nv + dd) & ~exists(dd * nv + cc) & (cc != dd)
    new_key = np.minimum(cc, dd) * nv + np.maximum(cc, dd)
    _, first_new = np.unique(new_key, return_index=True)
    once = np.zeros(len(cand), dtype=bool)
    once[first_new] = True
    cand = cand[fresh & once]
    faces = faces.copy()
    faces[f1[cand]] = np.column_stack([c[cand], a[cand], d[cand]])
    faces[f2[cand]] = np.column_stack([c[cand], d[cand], b[cand]])
    flips = int(len(cand))
    return faces, flips


def _delaunay_flips(vertices: np.ndarray, faces: np.ndarray, max_edge_mm: float) -> tuple[np.ndarray, int]:
    total = 0
    for _ in range(mesh_tol.flip_max_passes):
        faces, n = _flip_pass(vertices, faces, cos_coplanar=mesh_tol.flip_cos_coplanar, max_edge_mm=max_edge_mm)
        total += n
        if n <= mesh_tol.flip_min_fraction * len(faces):
            break
    return faces, total


def refine_mesh(
    mesh: trimesh.Trimesh, *, max_edge_mm: float, flip: bool = True
) -> tuple[trimesh.Trimesh, dict[str, Any]]:
    """Split faces until every edge is at most ``max_edge_mm`` long.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        (v, 3) vertices in mm, (f, 3) faces.  Closedness is kept, not required.
    max_edge_mm : float
        Edge length limit (mm), > 0.
    flip : bool
        Before each bisection pass, Delaunay-flip edges between coplanar neighbours
        (no change to the surface): CAD fans of long slivers become well-shaped
        triangles first, so far fewer faces are needed (2.5-3x fewer on the demo part).

    Returns
    -------
    mesh : trimesh.Trimesh
        (w, 3) vertices (the input's first, in order, then the new midpoints), (g, 3)
        faces; every edge <= max_edge_mm.  Deterministic.
    info : dict
        method, max_edge_mm (the limit), passes, faces_before, faces_after,
        vertices_before, vertices_after, max_edge_before_mm, max_edge_after_mm,
        mean_edge_before_mm, mean_edge_after_mm, area_change_rel, volume_change_rel
        (JSON-serialisable).
    """
    if not (isinstance(max_edge_mm, (int, float)) and math.isfinite(max_edge_mm) and max_edge_mm > 0):
        raise ValueError(f"max_edge_mm must be a positive number, got {max_edge_mm!r}")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be (f, 3), got {faces.shape}")

    def edge_stats(v: np.ndarray, f: np.ndarray) -> tuple[float, float]:
        if len(f) == 0:
            return 0.0, 0.0
        lengths = np.linalg.norm(np.diff(v[f[:, [0, 1, 2, 0]]], axis=1), axis=2)
        return float(lengths.max()), float(lengths.mean())

    max_before, mean_before = edge_stats(vertices, faces)
    area_before = float(mesh.area)
    volume_before = float(mesh.volume) if len(faces) else 0.0
    v, f = vertices, faces
    passes = 0
    flips = 0
    for passes in range(1, mesh_tol.refine_max_passes + 1):
        if flip:
            f, n_flip = _delaunay_flips(v, f, max_edge_mm)
            flips += n_flip
        v, f, n_split = _split_pass(v, f, max_edge_mm)
        if n_split == 0:
            passes -= 1
            break
    else:  # pragma: no cover - 40 halvings cover any part that fits in memory
        raise RuntimeError(f"refinement did not reach {max_edge_mm} mm in {mesh_tol.refine_max_passes} passes")
    out = trimesh.Trimesh(v, f, process=False)
    max_after, mean_after = edge_stats(v, f)
    area_after = float(out.area)
    volume_after = float(out.volume) if len(f) else 0.0
    info = {
        "method": REFINE_METHOD,
        "max_edge_mm": float(max_edge_mm),
        "passes": int(passes),
        "coplanar_flips": int(flips),
        "faces_before": int(len(faces)),
        "faces_after": int(len(f)),
        "vertices_before": int(len(vertices)),
        "vertices_after": int(len(v)),
        "max_edge_before_mm": max_before,
        "max_edge_after_mm": max_after,
        "mean_edge_before_mm": mean_before,
        "mean_edge_after_mm": mean_after,
        "area_change_rel": (area_after - area_before) / area_before if area_before else 0.0,
        "volume_change_rel": (volume_after - volume_before) / volume_before if volume_before else 0.0,
    }
    return out, info
