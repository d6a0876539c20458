"""Merge coincident vertices of a triangle soup into one deterministic vertex list.

Mesh files (STL above all) and tessellators repeat a vertex once per face that uses it;
``weld_vertices`` joins the copies (and, with a tolerance, near copies) so that faces
share their edges and a closed surface can be recognised as closed.  Used by
``viewplan.geometry.mesh`` (every part) and ``viewplan.geometry.step`` (each tessellated solid).

Glossary: v vertices, f faces.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = ["weld_vertices"]


def weld_vertices(
    vertices: np.ndarray, faces: np.ndarray, *, tol_mm: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Merge vertices closer than ``tol_mm`` (transitively) into one.

    Each group keeps the position of its lowest-index vertex; new indices follow the
    order of those first vertices, so the result is deterministic.

    Parameters
    ----------
    vertices : (v, 3) float
        Positions (mm).
    faces : (f, 3) int
        Indices into ``vertices``.
    tol_mm : float
        Merge distance (mm); 0 merges only exact duplicates.

    Returns
    -------
    vertices : (w, 3) float64
    faces : (f, 3) int64
        Re-indexed; faces may now repeat an index (collapsed).
    merged : int
        v - w.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    n = len(vertices)
    if n == 0:
        return vertices.reshape(0, 3), faces.reshape(0, 3), 0
    # exact duplicates first (cheap), then a KD-tree over the distinct positions
    _, first, inverse = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    rep = np.full(len(first), n, dtype=np.int64)
    np.minimum.at(rep, inverse, np.arange(n))  # lowest index of each exact group
    distinct = vertices[rep]  # (u, 3)
    if tol_mm > 0 and len(distinct) > 1:
        pairs = cKDTree(distinct).query_pairs(r=tol_mm, output_type="ndarray")
        if len(pairs):
            u = len(distinct)
            graph = sp.coo_array((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(u, u))
            _, comp = connected_components(graph, directed=False)
            comp_rep = np.full(comp.max() + 1, n, dtype=np.int64)
            np.minimum.at(comp_rep, comp, rep)
            group_rep = comp_rep[comp[inverse]]  # (v,) lowest original index of each vertex's group
        else:
            group_rep = rep[inverse]
    else:
        group_rep = rep[inverse]
    keep, new_index = np.unique(group_rep, return_inverse=True)
    return vertices[keep], new_index.ravel()[faces], int(n - len(keep))
