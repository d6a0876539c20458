"""Capsule envelopes fitted to link meshes, so that every vertex lies inside one.

A capsule is a segment inflated by a radius.  A link whose mesh one capsule holds badly (an
upper arm with the joint housings across its ends: one capsule's radius then spans a housing's
length and reaches far below the shoulder) gets up to ``MAX_PIECES`` capsules: the vertices
are cut into slabs across their principal axis (at ``SPLIT_FRACTIONS`` of its extent), each
slab gets its own capsule, and the cut of least largest radius is kept where it cuts the
largest radius by at least ``PIECE_GAIN_FRACTION`` (`fit_envelopes`).  Given the mesh's faces, a slab
also holds the points where the mesh's edges cross its cut planes, so the capsules hold the whole
surface, not only the vertices: a face whose corners sit in two capsules can bulge out of both,
the union of capsules not being convex.  Fitting one capsule to a mesh: for each trial axis
direction (the mesh's three principal axes and the link frame's three axes), the axis line
passes through the centre of the vertices' bounding rectangle across that direction; the
radius is the largest distance of a vertex from that line; the ends are the tightest along
the axis that still hold every vertex (a vertex at axial position t and distance d from the
line lies inside if the nearer end is within ``sqrt(r^2 - d^2)`` of t).  The trial with the
least volume wins.  Containment holds by construction (to round-off; a margin
``CONTAIN_MARGIN_M`` is added to the radius), so the envelope is conservative: the
inflation (envelope volume over the mesh's convex-hull volume) is reported with it.

Why envelopes and not the meshes: the validity checker tests every configuration of the
reach stage, hundreds of thousands, in batches; capsule-against-part and capsule-against-
capsule tests vectorise, mesh-mesh tests do not (python-fcl: one pair per Python call).  The
meshes themselves are used by the independent check in the benchmark.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CONTAIN_MARGIN_M", "MAX_PIECES", "SPLIT_FRACTIONS", "Envelope", "fit_capsule", "fit_envelopes",
           "capsule_volume_m3", "outside_distance_m", "unique_edges"]

#: added to every fitted radius so round-off never leaves a vertex outside (m)
CONTAIN_MARGIN_M = 1e-6
#: most capsules one link's envelope is made of (`fit_envelopes`)
MAX_PIECES = 3
#: where a link may be cut across its principal axis, as fractions of its extent along it
SPLIT_FRACTIONS = tuple(i / 10 for i in range(1, 10))
#: a further piece is taken only when it cuts the largest radius by at least this fraction
PIECE_GAIN_FRACTION = 0.1


@dataclass(frozen=True)
class Envelope:
    """A capsule fitted to one link's mesh, in the link's frame.

    Attributes
    ----------
    link : str
    a_m, b_m : (3,) float, segment ends, m
    radius_m : float
    inflation : float, capsule volume / mesh convex-hull volume (>= 1)
    """

    link: str
    a_m: tuple[float, float, float]
    b_m: tuple[float, float, float]
    radius_m: float
    inflation: float


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """(e, 2) int64: the unique edges of triangles (f, 3), each as (lower, higher) vertex index."""
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    return np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)


def capsule_volume_m3(length_m: float, radius_m: float) -> float:
    """Volume of a capsule (m^3)."""
    return math.pi * radius_m**2 * length_m + 4.0 / 3.0 * math.pi * radius_m**3


def _fit_along(v: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    axis = axis / np.linalg.norm(axis)
    u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    t = v @ axis  # (v,) axial
    pu, pw = v @ u, v @ w
    cu, cw = (pu.min() + pu.max()) / 2, (pw.min() + pw.max()) / 2
    d = np.hypot(pu - cu, pw - cw)
    r = float(d.max()) + CONTAIN_MARGIN_M
    r_in = r - CONTAIN_MARGIN_M / 2  # the end caps keep half the margin too
    reach = np.sqrt(np.maximum(r_in * r_in - d * d, 0.0))
    t1 = float(np.max(t - reach))  # the upper end must reach every vertex from below
    t0 = float(np.min(t + reach))
    if t0 > t1:  # a sphere suffices along this axis
        t0 = t1 = (t0 + t1) / 2
    centre = cu * u + cw * w
    return centre + t0 * axis, centre + t1 * axis, r


def fit_capsule(vertices_m: np.ndarray, *, link: str = "", hull_volume_m3: float | None = None) -> Envelope:
    """The least-volume capsule of the trial axes that holds every vertex.

    Parameters
    ----------
    vertices_m : (v, 3) float, m, in the link's frame
    link : name kept with the envelope
    hull_volume_m3 : the mesh's convex-hull volume (computed when None)

    Returns
    -------
    Envelope
    """
    v = np.asarray(vertices_m, float)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0 or not np.all(np.isfinite(v)):
        raise ValueError(f"vertices_m must be a non-empty finite (v, 3) array, got shape {v.shape}")
    centred = v - v.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    best = None
    for axis in list(vt) + list(np.eye(3)):
        a, b, r = _fit_along(v, axis)
        vol = capsule_volume_m3(float(np.linalg.norm(b - a)), r)
        if best is None or vol < best[3]:
            best = (a, b, r, vol)
    a, b, r, vol = best
    if hull_volume_m3 is None:
        try:
            import trimesh

            hull_volume_m3 = float(trimesh.convex.convex_hull(v).volume)
        except Exception:  # a flat or degenerate mesh has no hull volume
            hull_volume_m3 = 0.0
    inflation = vol / hull_volume_m3 if hull_volume_m3 > 0 else math.inf
    return Envelope(link, tuple(map(float, a)), tuple(map(float, b)), float(r), float(inflation))


def outside_distance_m(points_m: np.ndarray, a_m, b_m, radius_m: float) -> np.ndarray:
    """(p, 3) points -> (p,) how far each lies outside the capsule (negative inside), m."""
    p = np.asarray(points_m, float)
    a = np.asarray(a_m, float)
    ab = np.asarray(b_m, float) - a
    L2 = float(ab @ ab)
    t = np.clip(((p - a) @ ab) / L2, 0.0, 1.0) if L2 > 0 else np.zeros(p.shape[0])
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1) - radius_m


def _pieces_fit(v: np.ndarray, t: np.ndarray, cuts: tuple[float, ...], edges: np.ndarray | None = None
                ) -> tuple[float, float, list[np.ndarray]]:
    """One capsule per slab of ``v`` cut at axial positions ``cuts``: the largest radius (m), the total
    volume (m^3) and the slabs (inf, inf for a cut leaving a slab empty).

    With the mesh's ``edges`` (e, 2) a slab also holds the points where the edges cross its two cut
    planes: the corners of every face clipped to the slab, so each slab's capsule (convex) holds the
    faces' part inside the slab and the capsules together hold the whole surface."""
    bounds = (-np.inf, *cuts, np.inf)
    slabs = [v[(t >= lo) & (t < hi)] for lo, hi in zip(bounds[:-1], bounds[1:])]
    if any(s.shape[0] == 0 for s in slabs):
        return math.inf, math.inf, slabs
    if edges is not None:
        t0, t1 = t[edges[:, 0]], t[edges[:, 1]]
        for k, c in enumerate(cuts):
            across = np.flatnonzero((np.minimum(t0, t1) < c) & (np.maximum(t0, t1) > c))
            if across.size:
                w = ((c - t0[across]) / (t1[across] - t0[across]))[:, None]
                crossing = v[edges[across, 0]] + w * (v[edges[across, 1]] - v[edges[across, 0]])
                slabs[k] = np.vstack([slabs[k], crossing])  # the slab below the cut
                slabs[k + 1] = np.vstack([slabs[k + 1], crossing])  # and the one above
    fits = [fit_capsule(s, hull_volume_m3=1.0) for s in slabs]
    return (max(e.radius_m for e in fits), sum(capsule_volume_m3(math.dist(e.a_m, e.b_m), e.radius_m) for e in fits),
            slabs)


def fit_envelopes(vertices_m: np.ndarray, *, faces: np.ndarray | None = None, link: str = "",
                  max_pieces: int = MAX_PIECES) -> tuple[Envelope, ...]:
    """One to ``max_pieces`` capsules that together hold every vertex of a link (see the module), and with
    ``faces`` its whole surface (each slab's capsule holds the faces clipped to the slab).

    The cut is chosen for the least largest radius (to the millimetre; then the least total
    volume): how far a piece reaches beyond the link is what costs reach near the table and the
    part.  A further piece is taken only where it cuts the largest radius by
    ``PIECE_GAIN_FRACTION`` against the best with fewer pieces.

    Parameters
    ----------
    vertices_m : (v, 3) float, m, in the link's frame
    faces : (f, 3) int, optional, the mesh's triangles (a slab then also holds where their edges cross its cuts)
    link : name kept with each envelope
    max_pieces : most capsules (1: `fit_capsule` alone)

    Returns
    -------
    tuple of Envelope, each with the inflation of its piece (its volume over its slab's hull volume)
    """
    v = np.asarray(vertices_m, float)
    mesh_edges = None if faces is None else unique_edges(faces)
    one = fit_capsule(v, link=link)
    if max_pieces < 2 or v.shape[0] < 8:
        return (one,)
    axis = np.linalg.svd(v - v.mean(axis=0), full_matrices=False)[2][0]
    t = v @ axis
    lo, span = float(t.min()), float(t.max() - t.min())
    cuts = [lo + f * span for f in SPLIT_FRACTIONS]
    best_r, best_slabs = one.radius_m, [v]
    by_pieces = [[(c,) for c in cuts]]
    if max_pieces >= 3:
        by_pieces.append([(c0, c1) for i, c0 in enumerate(cuts) for c1 in cuts[i + 1:]])
    for trials in by_pieces:  # one more piece only where it saves enough over the best with fewer
        r, _, slabs = min((_pieces_fit(v, t, trial, mesh_edges) for trial in trials), key=lambda x: (math.floor(x[0] * 1000.0 + 0.5) if math.isfinite(x[0]) else math.inf, x[1]))
        if r < best_r * (1.0 - PIECE_GAIN_FRACTION):
            best_r, best_slabs = r, slabs
    if len(best_slabs) == 1:
        return (one,)
    return tuple(fit_capsule(s, link=link) for s in best_slabs)
