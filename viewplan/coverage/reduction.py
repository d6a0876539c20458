"""The coverage problem at the size of the geometry: faces merged into weighted elements.

On a finely tessellated part most neighbouring faces are measured by exactly the
same viewpoints.  Every selection method only ever asks "which viewpoints
measure this face, and what does it weigh", so faces with the same set of
measuring viewpoints are merged into one *element* whose weight is the sum of
theirs.  The number of elements is set by how the footprints of the candidates
cut the surface, not by the face count.

The merge streams: as each visibility chunk (viewpoints -> faces, CSR) arrives,
every face's 128-bit set signature (the sums, modulo 2**64, of two independent
64-bit keys of the viewpoints that measure it, plus its count) is updated, so
nothing of the size of the faces x viewpoints matrix is ever held.  After the
last chunk, faces with equal signatures form an element (in the order of their
lowest face index), and a second pass over the chunks writes the reduced
elements x viewpoints matrix from one representative face per element and
verifies, for every viewpoint, that it measures either every face of an element
or none: the merge is exact, not probabilistic (a signature collision is
detected and the merge redone with other keys).

Exactness of the methods on the reduced problem: weights are face areas
rounded to multiples of a power of two small enough that every partial sum is
exact in float64 (`quantize_area`), so an element's area is the exact sum of its
faces', and every method that adds areas (greedy gains, annealing's missing
area, the feature sums) computes the same numbers, in any order, as on the faces.

Glossary: f faces, p viewpoints, e elements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterator

import numba
import numpy as np
import scipy.sparse as sp

from viewplan._sort import stable_argsort

__all__ = [
    "concat_ranges",
    "quantize_area",
    "SignatureAccumulator",
    "ReducedProblem",
    "reduce_chunks",
    "reduce_matrix",
]

#: bits of the float64 mantissa the area quantum leaves for the total (53 minus headroom)
_AREA_MANTISSA_BITS = 50


def quantize_area(face_area: np.ndarray) -> np.ndarray:
    """Face areas rounded to a power-of-two quantum so that all their partial sums are exact.

    The quantum is ``2**(ceil(log2(total)) - 50)`` mm^2: every area becomes an
    integer multiple of it, and any sum of them (at most the total, below
    ``2**50`` quanta) is an integer multiple that float64 holds exactly, so the
    order of summation never changes a result.  The relative change of a face's
    area is below ``2**-50`` of the total.

    Parameters
    ----------
    face_area : (f,) float, mm^2, >= 0

    Returns
    -------
    (f,) float64, mm^2
    """
    a = np.asarray(face_area, dtype=np.float64)
    if a.ndim != 1 or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError("face_area must be (f,) finite and non-negative")
    total = float(a.sum())
    if total <= 0:
        return a.copy()
    quantum = math.ldexp(1.0, math.ceil(math.log2(total)) - _AREA_MANTISSA_BITS)
    return np.rint(a / quantum) * quantum


@numba.njit(cache=True)
def _splitmix64(x):
    z = (x + np.uint64(0x9E3779B97F4A7C15)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    z = ((z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    z = ((z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & np.uint64(0xFFFFFFFFFFFFFFFF)
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True, nogil=True)
def _accumulate(indptr, indices, column0, salt, h1, h2, count):
    for r in range(indptr.shape[0] - 1):
        c = np.uint64(column0 + r)
        k1 = _splitmix64(c ^ salt)
        k2 = _splitmix64(k1 ^ np.uint64(0xD1B54A32D192ED03))
        for t in range(indptr[r], indptr[r + 1]):
            f = indices[t]
            h1[f] += k1
            h2[f] += k2
            count[f] += 1


@numba.njit(cache=True, nogil=True)
def _heap_sort(a, lo, hi):
    """Sort ``a[lo:hi]`` in place (integers: any correct sort gives the same array); numba's own
    ``np.sort`` costs seconds of compiling in a fresh process, this a fraction of one."""
    n = hi - lo
    for root in range(n // 2 - 1, -1, -1):
        _sift_down(a, lo, root, n)
    for end in range(n - 1, 0, -1):
        a[lo], a[lo + end] = a[lo + end], a[lo]
        _sift_down(a, lo, np.int64(0), end)  # an int64: a literal 0 would compile a second signature


@numba.njit(cache=True, nogil=True)
def _sift_down(a, lo, root, n):
    while True:
        child = 2 * root + 1
        if child >= n:
            return
        if child + 1 < n and a[lo + child + 1] > a[lo + child]:
            child += 1
        if a[lo + root] >= a[lo + child]:
            return
        a[lo + root], a[lo + child] = a[lo + child], a[lo + root]
        root = child


@numba.njit(cache=True, nogil=True)
def _reduced_rows(indptr, indices, face_element, representative, stamp, column0, out_ptr, out_idx, fill):
    """Reduced entries of one chunk; returns (entries written, exact?)."""
    exact = True
    for r in range(indptr.shape[0] - 1):
        c = column0 + r
        start = fill
        for t in range(indptr[r], indptr[r + 1]):
            f = indices[t]
            e = face_element[f]
            if representative[e] == f:
                out_idx[fill] = e
                fill += 1
                stamp[e] = c
        # every face the viewpoint measures must belong to an element whose representative it measures
        for t in range(indptr[r], indptr[r + 1]):
            if stamp[face_element[indices[t]]] != c:
                exact = False
        out_ptr[c + 1] = fill
        # elements in increasing order within the column
        _heap_sort(out_idx, start, fill)
    return fill, exact


class SignatureAccumulator:
    """Streaming 128-bit signatures of the viewpoint set of every face.

    Parameters
    ----------
    faces : int
        f, the number of faces.
    salt : int
        Selects the viewpoint keys (a collision found later is redone with another).
    """

    def __init__(self, faces: int, *, salt: int = 0) -> None:
        if faces < 0:
            raise ValueError(f"faces must be >= 0, got {faces}")
        self.faces = int(faces)
        self.salt = np.uint64(salt)
        self.h1 = np.zeros(self.faces, dtype=np.uint64)
        self.h2 = np.zeros(self.faces, dtype=np.uint64)
        self.count = np.zeros(self.faces, dtype=np.int64)
        self.columns = 0

    def add(self, indptr: np.ndarray, indices: np.ndarray) -> None:
        """Add the next chunk of viewpoints (CSR rows = viewpoints in order, indices = faces)."""
        indptr = np.asarray(indptr, dtype=np.int64)
        indices = np.asarray(indices, dtype=np.int64)
        if indptr.ndim != 1 or indptr.size < 1 or indptr[-1] != indices.size:
            raise ValueError("chunk must be CSR: indptr (c+1,) ending at len(indices)")
        if indices.size and (indices.min() < 0 or indices.max() >= self.faces):
            raise ValueError(f"chunk has face indices outside [0, {self.faces})")
        _accumulate(indptr, indices, np.int64(self.columns), self.salt, self.h1, self.h2, self.count)
        self.columns += indptr.size - 1

    def elements(self) -> tuple[np.ndarray, np.ndarray]:
        """Faces grouped by signature.

        Returns
        -------
        face_element : (f,) int32, the element of each face, -1 for faces no viewpoint measures
        representative : (e,) int64, the lowest face of each element (elements in that order)
        """
        measured = np.flatnonzero(self.count > 0)
        face_element = np.full(self.faces, -1, dtype=np.int32)
        if measured.size == 0:
            return face_element, np.zeros(0, dtype=np.int64)
        h1, h2, count = self.h1[measured], self.h2[measured], self.count[measured].astype(np.uint64)
        # the signatures sorted (h1, then h2, then the count; stable: a group's first is its lowest face),
        # as np.unique(axis=0) would sort their rows, a third of its time
        order = np.lexsort((count, h2, h1))
        s1, s2, s3 = h1[order], h2[order], count[order]
        new = np.ones(order.size, dtype=bool)
        new[1:] = (s1[1:] != s1[:-1]) | (s2[1:] != s2[:-1]) | (s3[1:] != s3[:-1])
        first = order[new]  # (e,) each group's first position in ``measured``
        inverse = np.empty(order.size, dtype=np.int64)
        inverse[order] = np.cumsum(new) - 1
        # number the groups by their lowest face (measured is increasing, so first is that face's position)
        rank = np.empty(first.size, dtype=np.int64)
        rank[stable_argsort(first)] = np.arange(first.size)
        face_element[measured] = rank[inverse].astype(np.int32)
        representative = measured[np.sort(first)]
        return face_element, representative


@dataclass
class ReducedProblem:
    """The coverage problem over elements.

    Attributes
    ----------
    matrix : (e, p) scipy.sparse.csc_array of bool
        Element x viewpoint measurability.
    face_element : (f,) int32
        Element of each face, -1 where no viewpoint measures it.
    element_area : (e,) float64, mm^2
        Exact sums of the faces' quantized areas (`quantize_area`).
    representative : (e,) int64
        Lowest face of each element.
    """

    matrix: sp.csc_array
    face_element: np.ndarray
    element_area: np.ndarray
    representative: np.ndarray

    @property
    def faces(self) -> int:
        return int(self.face_element.size)

    @property
    def stats(self) -> dict:
        return {
            "faces": self.faces,
            "measurable_faces": int((self.face_element >= 0).sum()),
            "elements": int(self.matrix.shape[0]),
            "viewpoints": int(self.matrix.shape[1]),
            "nnz": int(self.matrix.nnz),
        }

    def face_counts(self, element_counts: np.ndarray) -> np.ndarray:
        """Per-element values (e,) spread to the faces (f,) (0 for unmeasurable faces)."""
        element_counts = np.asarray(element_counts)
        out = np.zeros(self.faces, dtype=element_counts.dtype)
        measured = self.face_element >= 0
        out[measured] = element_counts[self.face_element[measured]]
        return out

    def element_faces(self) -> tuple[np.ndarray, np.ndarray]:
        """CSR of element -> faces: ``indptr`` (e+1,), ``faces`` (measurable f,) int64, increasing per element."""
        measured = np.flatnonzero(self.face_element >= 0)
        elem = self.face_element[measured].astype(np.int64)
        order = stable_argsort(elem)
        indptr = np.zeros(self.matrix.shape[0] + 1, dtype=np.int64)
        np.cumsum(np.bincount(elem, minlength=self.matrix.shape[0]), out=indptr[1:])
        return indptr, measured[order]

    def expand_columns(self, columns: np.ndarray, element_faces: tuple[np.ndarray, np.ndarray] | None = None
                       ) -> list[np.ndarray]:
        """The faces each of the given viewpoints measures (as the unreduced matrix's columns);
        ``element_faces``: `element_faces` computed before, for many calls."""
        ptr, faces = self.element_faces() if element_faces is None else element_faces
        m = self.matrix
        out = []
        for j in np.asarray(columns, dtype=np.int64):
            elems = np.asarray(m.indices[m.indptr[j] : m.indptr[j + 1]], dtype=np.int64)
            out.append(np.sort(faces[concat_ranges(ptr[elems], ptr[elems + 1])]).astype(np.int64, copy=False))
        return out

    def expand(self) -> sp.csc_array:
        """The unreduced (f, p) bool matrix (for small parts and tests)."""
        f_e = self.face_element
        measured = np.flatnonzero(f_e >= 0)
        rows_of_element = sp.csr_array(
            (np.ones(measured.size, dtype=bool), (f_e[measured], measured)), shape=(self.matrix.shape[0], self.faces)
        )
        full = (rows_of_element.T.astype(np.int32) @ self.matrix.astype(np.int32)) > 0
        out = sp.csc_array(full)
        out.sort_indices()
        return out


def concat_ranges(start: np.ndarray, stop: np.ndarray) -> np.ndarray:
    """The integers of the ranges ``[start[i], stop[i])`` one after the other, (sum of lengths,) int64
    (``np.concatenate([np.arange(a, b) for a, b in zip(start, stop)])`` without the loop)."""
    start, stop = np.asarray(start, dtype=np.int64), np.asarray(stop, dtype=np.int64)
    length = np.maximum(stop - start, 0)
    total = int(length.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    # each output position: its range's start plus its offset within the range
    first = np.cumsum(length) - length  # (n,) where each range begins in the output
    return np.arange(total, dtype=np.int64) + np.repeat(start - first, length)


def reduce_chunks(
    reopen: Callable[[], Iterator[tuple[np.ndarray, np.ndarray]]],
    *,
    faces: int,
    face_area: np.ndarray,
    max_salts: int = 4,
) -> ReducedProblem:
    """Merge faces with equal viewpoint sets, streaming over the visibility chunks twice.

    Parameters
    ----------
    reopen : callable
        Returns a fresh iterator over the chunks, in viewpoint order: each a
        CSR pair ``(indptr (c+1,), indices)`` of faces per viewpoint.  Called
        twice (signatures, then the reduced matrix), once more per collision.
    faces : int, f
    face_area : (f,) float, mm^2 (quantized here with `quantize_area`)
    max_salts : int
        Signature key sets to try before giving up (a collision of 128-bit
        signatures is astronomically unlikely; the check makes it harmless).

    Returns
    -------
    ReducedProblem
    """
    area_q = quantize_area(face_area)
    if area_q.size != faces:
        raise ValueError(f"face_area must be ({faces},), got {area_q.shape}")
    for salt in range(max_salts):
        acc = SignatureAccumulator(faces, salt=salt)
        nnz = 0
        for indptr, indices in reopen():
            acc.add(indptr, indices)
        face_element, representative = acc.elements()
        p = acc.columns
        e = representative.size
        is_rep = np.zeros(faces, dtype=bool)
        is_rep[representative] = True
        # entries of the reduced matrix: the representatives' counts
        nnz = int(acc.count[is_rep].sum())
        out_ptr = np.zeros(p + 1, dtype=np.int64)
        out_idx = np.zeros(nnz, dtype=np.int32)
        stamp = np.full(e, -1, dtype=np.int64)
        fill, column, exact = 0, 0, True
        fe64 = face_element.astype(np.int64)
        for indptr, indices in reopen():
            indptr = np.asarray(indptr, dtype=np.int64)
            fill, ok = _reduced_rows(indptr, np.asarray(indices, dtype=np.int64), fe64, representative, stamp,
                                     np.int64(column), out_ptr, out_idx, np.int64(fill))
            exact &= ok
            column += indptr.size - 1
        if exact and fill == nnz:
            matrix = sp.csc_array((np.ones(nnz, dtype=bool), out_idx, out_ptr), shape=(e, p))
            element_area = np.zeros(e, dtype=np.float64)
            measured = face_element >= 0
            np.add.at(element_area, face_element[measured], area_q[measured])
            return ReducedProblem(matrix, face_element, element_area, representative)
    raise RuntimeError(f"face signatures collided under {max_salts} key sets: report this part")


def reduce_matrix(measurable: sp.sparray, face_area: np.ndarray, *, chunk: int = 4096) -> ReducedProblem:
    """`reduce_chunks` of an in-memory (f, p) matrix (tests, small parts)."""
    m = sp.csc_array(measurable)
    m.sort_indices()
    f, p = m.shape

    def reopen():
        for s in range(0, p, chunk):
            sub = m[:, s : min(p, s + chunk)]
            sub = sp.csc_array(sub)
            yield sub.indptr, sub.indices

    return reduce_chunks(reopen, faces=f, face_area=face_area)
