"""Viewpoint selection over the measurability matrix: shared types and the greedy selection.

Every selection method has the same shape of signature::

    select_xxx(measurable, face_area, *, <options>, seed=None, on_iteration=None) -> SelectionResult

``measurable`` is a ``scipy.sparse.csc_array`` of shape (f, p), dtype bool: row i is
face i, column j viewpoint j, True where face i is measurable from viewpoint j.
``face_area`` is (f,) float, mm^2.  The result names the selected viewpoints, in the
order the method picked them, and a trace of named 1-D arrays for plots.

Glossary: f faces, p candidate viewpoints, k selected viewpoints.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp

__all__ = [
    "SelectionResult",
    "as_measurable",
    "coverage_counts",
    "covered_area",
    "select_greedy",
]


@dataclass
class SelectionResult:
    """The outcome of one selection method.

    Attributes
    ----------
    selected_index : (k,) int64
        Viewpoint indices (columns of the matrix), in selection order.
    trace : dict of str -> (t,) ndarray
        Per-step or per-iteration series (names are method specific).
    info : dict
        Scalars: counts, bounds, whether the result is valid, seconds.
    """

    selected_index: np.ndarray
    trace: dict[str, np.ndarray] = field(default_factory=dict)
    info: dict = field(default_factory=dict)


def as_measurable(measurable: sp.sparray | sp.spmatrix) -> sp.csc_array:
    """Return the matrix as a canonical (f, p) bool CSC array (sorted, no duplicates).

    One already so is returned as it is (its flag is scipy's, kept on the object: a caller that
    passes one matrix to many calls has its entries' order checked once, not once a call)."""
    if isinstance(measurable, sp.csc_array) and measurable.dtype == np.bool_ and measurable.has_canonical_format:
        return measurable
    m = sp.csc_array(measurable, dtype=bool)
    m.sum_duplicates()
    m.sort_indices()
    return m


def _check(measurable: sp.csc_array, face_area: np.ndarray) -> np.ndarray:
    face_area = np.asarray(face_area, dtype=np.float64)
    if face_area.ndim != 1 or face_area.shape[0] != measurable.shape[0]:
        raise ValueError(
            f"face_area must be (f,) with f = {measurable.shape[0]} rows of the matrix, got {face_area.shape}"
        )
    if not np.all(np.isfinite(face_area)) or np.any(face_area < 0):
        raise ValueError("face_area must be finite and non-negative")
    return face_area


def coverage_counts(measurable: sp.sparray, selected_index: np.ndarray) -> np.ndarray:
    """How many selected viewpoints measure each face.

    Parameters
    ----------
    measurable : (f, p) sparse bool
    selected_index : (k,) int

    Returns
    -------
    (f,) int32
    """
    m = as_measurable(measurable)
    sel = np.asarray(selected_index, dtype=np.int64)
    if sel.size == 0:
        return np.zeros(m.shape[0], dtype=np.int32)
    sub = m[:, sel]
    return np.asarray(sub.sum(axis=1), dtype=np.int32).ravel()


def covered_area(measurable: sp.sparray, face_area: np.ndarray, selected_index: np.ndarray) -> float:
    """Area (mm^2) of the faces measured by at least one selected viewpoint."""
    counts = coverage_counts(measurable, selected_index)
    return float(np.asarray(face_area, dtype=np.float64)[counts > 0].sum())


def select_greedy(
    measurable: sp.sparray,
    face_area: np.ndarray,
    *,
    seed: int | None = None,
    on_iteration: Callable[[int, dict], None] | None = None,
) -> SelectionResult:
    """Greedy selection by area added (the study's Method 1, 3.2.2.1), with lazy evaluation.

    Repeatedly picks the viewpoint whose still-unmeasured faces have the largest
    area, then removes those faces from every viewpoint, until no viewpoint adds
    anything.  The gains only shrink as faces are covered, so a max-heap of stale
    gains is exact: a popped entry whose recomputed gain still beats the next
    entry is the true maximum (Minoux's lazy greedy).  Ties go to the lowest
    viewpoint index, as a full scan with ``argmax`` would.

    Parameters
    ----------
    measurable : (f, p) sparse bool
    face_area : (f,) float, mm^2
    seed : ignored (the method is deterministic); accepted for a common signature
    on_iteration : callable(step, values), optional
        Called after each pick with ``{"viewpoint", "area_added", "missing_area"}``.

    Returns
    -------
    SelectionResult
        ``trace`` has ``area_added`` (k,) mm^2 and ``missing_area`` (k,) mm^2 (the
        measurable area not yet covered after each step).
    """
    m = as_measurable(measurable)
    face_area = _check(m, face_area)
    f, p = m.shape
    indptr, indices = m.indptr, m.indices
    covered = np.zeros(f, dtype=bool)
    measurable_faces = np.zeros(f, dtype=bool)
    measurable_faces[indices] = True
    missing = float(face_area[measurable_faces].sum())

    # heap of (-gain, viewpoint, stamp): a gain computed at stamp == len(selected) is exact
    heap = [(-float(face_area[indices[indptr[j] : indptr[j + 1]]].sum()), j, 0) for j in range(p)]
    heap = [e for e in heap if e[0] < 0.0]
    heapq.heapify(heap)
    selected: list[int] = []
    added: list[float] = []
    missing_trace: list[float] = []
    while heap:
        neg, j, stamp = heapq.heappop(heap)
        if stamp != len(selected):
            faces = indices[indptr[j] : indptr[j + 1]]
            gain = float(face_area[faces[~covered[faces]]].sum())
            if gain > 0.0:
                heapq.heappush(heap, (-gain, j, len(selected)))
            continue
        faces = indices[indptr[j] : indptr[j + 1]]
        fresh = faces[~covered[faces]]
        gain = -neg
        covered[fresh] = True
        missing -= gain
        selected.append(j)
        added.append(gain)
        missing_trace.append(max(missing, 0.0))
        if on_iteration is not None:
            on_iteration(len(selected) - 1, {"viewpoint": j, "area_added": gain, "missing_area": missing_trace[-1]})
    return SelectionResult(
        selected_index=np.asarray(selected, dtype=np.int64),
        trace={
            "area_added": np.asarray(added, dtype=np.float64),
            "missing_area": np.asarray(missing_trace, dtype=np.float64),
        },
        info={"count": len(selected), "valid": True},
    )
