"""PCA shape features of mesh surface patches, from exact per-face moments (study 3.2.2.2).

The study sampled a uniform point cloud on the faces a viewpoint measures and ran a
PCA on it.  Here the covariance of the *uniform area distribution* on those faces
is computed exactly instead: every triangle contributes its area ``a``, its first
moment ``a c`` (c its centroid) and its second moment

    S = integral over the triangle of x x^T dA = a / 12 * (sum_i v_i v_i^T + s s^T),   s = v0 + v1 + v2,

so a patch's covariance is ``sum S / sum a - m m^T`` with ``m = sum a c / sum a``.
That is exact (sampling converges to it), costs 10 numbers per face, and, because
the sums are additive, a patch that loses faces is updated by subtraction.

Features (eigenvalues of the covariance l1 >= l2 >= l3, normalised to sum to one,
``e_i = l_i / (l1 + l2 + l3)``, as is usual for these features and so that all
shape features are dimensionless and scale invariant; the study's omnivariance
would otherwise be in mm^2):

    0 area            patch area / area measurable by all candidates
    1 planarity       (e2 - e3) / e1
    2 sphericity      e3 / e1
    3 omnivariance    (e1 e2 e3) ** (1/3)
    4 anisotropy      (e1 - e3) / e1
    5 curvature       e3 / (e1 + e2 + e3)   (change of curvature)

A patch with no area has all features zero.

Glossary: f faces, p candidate viewpoints.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import scipy.sparse as sp

__all__ = [
    "FEATURE_NAMES",
    "N_FEATURES",
    "face_moments",
    "moment_vectors",
    "features_from_moments",
    "patch_features",
    "viewpoint_features",
]

#: names of the six features, in the order of the feature vectors
FEATURE_NAMES: tuple[str, ...] = ("area", "planarity", "sphericity", "omnivariance", "anisotropy", "curvature")
N_FEATURES = len(FEATURE_NAMES)

#: packed layout of one moment vector: area, first moment (x, y, z), second moment (xx, yy, zz, xy, xz, yz)
N_MOMENTS = 10


def _check_triangles(triangles: np.ndarray) -> np.ndarray:
    triangles = np.asarray(triangles, dtype=np.float64)
    if triangles.ndim != 3 or triangles.shape[1:] != (3, 3):
        raise ValueError(f"triangles must be (f, 3, 3) vertex coordinates, got {triangles.shape}")
    if not np.all(np.isfinite(triangles)):
        raise ValueError("triangles must be finite")
    return triangles


def face_moments(
    triangles: np.ndarray, face_area: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area, first and second moments of the uniform area distribution on each triangle.

    Parameters
    ----------
    triangles : (f, 3, 3) float, mm
        Vertex coordinates of each face.
    face_area : (f,) float, mm^2, optional
        Weight of each face; defaults to the triangle areas.  The moments are the
        weight times the mean and the mean of ``x x^T`` over the triangle.

    Returns
    -------
    area : (f,) float, mm^2
    first : (f, 3) float, mm^3
        ``area * centroid``.
    second : (f, 3, 3) float, mm^4
        ``area * E[x x^T]`` (about the coordinate origin).
    """
    triangles = _check_triangles(triangles)
    if face_area is None:
        cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
        area = 0.5 * np.linalg.norm(cross, axis=1)
    else:
        area = np.asarray(face_area, dtype=np.float64)
        if area.shape != (triangles.shape[0],):
            raise ValueError(f"face_area must be (f,) with f = {triangles.shape[0]}, got {area.shape}")
    s = triangles.sum(axis=1)  # (f, 3) vertex sum
    first = area[:, None] * s / 3.0
    # E[x x^T] on a triangle = (sum_i v_i v_i^T + s s^T) / 12
    vv = np.einsum("fia,fib->fab", triangles, triangles)  # (f, 3, 3)
    second = area[:, None, None] * (vv + s[:, :, None] * s[:, None, :]) / 12.0
    return area, first, second


def moment_vectors(triangles: np.ndarray, face_area: np.ndarray, *, origin: np.ndarray | None = None) -> np.ndarray:
    """Per-face moments packed as (f, 10) rows, about ``origin``.

    Parameters
    ----------
    triangles : (f, 3, 3) float, mm
    face_area : (f,) float, mm^2
    origin : (3,) float, mm, optional
        Moments are taken about this point (default: the area-weighted centroid of
        all faces, which keeps the sums well conditioned).

    Returns
    -------
    (f, 10) float
        ``[a, a cx, a cy, a cz, Sxx, Syy, Szz, Sxy, Sxz, Syz]``.
    """
    triangles = _check_triangles(triangles)
    face_area = np.asarray(face_area, dtype=np.float64)
    if origin is None:
        w = face_area.sum()
        origin = (face_area @ triangles.mean(axis=1)) / w if w > 0 else np.zeros(3)
    origin = np.asarray(origin, dtype=np.float64).reshape(3)
    area, first, second = face_moments(triangles - origin, face_area)
    out = np.empty((triangles.shape[0], N_MOMENTS), dtype=np.float64)
    out[:, 0] = area
    out[:, 1:4] = first
    out[:, 4] = second[:, 0, 0]
    out[:, 5] = second[:, 1, 1]
    out[:, 6] = second[:, 2, 2]
    out[:, 7] = second[:, 0, 1]
    out[:, 8] = second[:, 0, 2]
    out[:, 9] = second[:, 1, 2]
    return out


@numba.njit(cache=True, nogil=True)
def _sym3_eigenvalues(a00, a11, a22, a01, a02, a12):
    """Eigenvalues of a symmetric 3x3 matrix, descending (closed form, Smith 1961)."""
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    if p1 <= 1e-300:
        e = np.sort(np.array([a00, a11, a22]))
        return e[2], e[1], e[0]
    b00 = a00 - q
    b11 = a11 - q
    b22 = a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    p = math.sqrt(p2 / 6.0)
    if p <= 0.0:
        return q, q, q
    # det(B / p) / 2
    det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    r = det / (2.0 * p * p * p)
    if r <= -1.0:
        phi = math.pi / 3.0
    elif r >= 1.0:
        phi = 0.0
    else:
        phi = math.acos(r) / 3.0
    l1 = q + 2.0 * p * math.cos(phi)
    l3 = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    l2 = 3.0 * q - l1 - l3
    return l1, l2, l3


@numba.njit(cache=True, nogil=True)
def _features_into(m, total_area, out):
    """Six features of one patch from its packed (10,) moment sums, written into ``out``."""
    a = m[0]
    for k in range(6):
        out[k] = 0.0
    if a <= 0.0:
        return
    out[0] = a / total_area
    mx = m[1] / a
    my = m[2] / a
    mz = m[3] / a
    cxx = m[4] / a - mx * mx
    cyy = m[5] / a - my * my
    czz = m[6] / a - mz * mz
    cxy = m[7] / a - mx * my
    cxz = m[8] / a - mx * mz
    cyz = m[9] / a - my * mz
    l1, l2, l3 = _sym3_eigenvalues(cxx, cyy, czz, cxy, cxz, cyz)
    l1 = max(l1, 0.0)
    l2 = min(max(l2, 0.0), l1)
    l3 = min(max(l3, 0.0), l2)
    tr = l1 + l2 + l3
    if tr <= 0.0 or l1 <= 0.0:
        return
    e1 = l1 / tr
    e2 = l2 / tr
    e3 = l3 / tr
    out[1] = (e2 - e3) / e1
    out[2] = e3 / e1
    out[3] = (e1 * e2 * e3) ** (1.0 / 3.0)
    out[4] = (e1 - e3) / e1
    out[5] = e3


@numba.njit(cache=True, nogil=True)
def _features_rows(moments, total_area):
    n = moments.shape[0]
    out = np.zeros((n, 6))
    for i in range(n):
        _features_into(moments[i], total_area, out[i])
    return out


def features_from_moments(moments: np.ndarray, *, total_area: float) -> np.ndarray:
    """Six features of patches given their summed moment vectors.

    Parameters
    ----------
    moments : (n, 10) float
        Packed moment sums (see `moment_vectors`), one row per patch.
    total_area : float, mm^2
        Normaliser of the area feature (area measurable by all candidates).

    Returns
    -------
    (n, 6) float
        Columns in the order of `FEATURE_NAMES`.
    """
    moments = np.ascontiguousarray(moments, dtype=np.float64)
    if moments.ndim != 2 or moments.shape[1] != N_MOMENTS:
        raise ValueError(f"moments must be (n, {N_MOMENTS}), got {moments.shape}")
    if not total_area > 0:
        raise ValueError("total_area must be positive")
    return _features_rows(moments, float(total_area))


def patch_features(triangles: np.ndarray, face_area: np.ndarray | None = None, *, total_area: float | None = None) -> np.ndarray:
    """Six features of one patch made of the given faces.

    Parameters
    ----------
    triangles : (f, 3, 3) float, mm
    face_area : (f,) float, mm^2, optional (default: triangle areas)
    total_area : float, mm^2, optional
        Normaliser of the area feature (default: the patch's own area, giving 1).

    Returns
    -------
    (6,) float
    """
    triangles = _check_triangles(triangles)
    if face_area is None:
        face_area = face_moments(triangles)[0]
    mom = moment_vectors(triangles, face_area).sum(axis=0, keepdims=True)
    if total_area is None:
        total_area = float(mom[0, 0]) if mom[0, 0] > 0 else 1.0
    return features_from_moments(mom, total_area=total_area)[0]


def viewpoint_features(
    measurable: sp.sparray,
    triangles: np.ndarray,
    face_area: np.ndarray,
    *,
    covered: np.ndarray | None = None,
) -> np.ndarray:
    """Features of the surface every viewpoint would still add.

    Parameters
    ----------
    measurable : (f, p) sparse bool
    triangles : (f, 3, 3) float, mm
    face_area : (f,) float, mm^2
    covered : (f,) bool, optional
        Faces already measured; they are left out of every patch.

    Returns
    -------
    (p, 6) float
        The area feature is normalised by the area measurable by all candidates.
    """
    m = sp.csc_array(measurable, dtype=bool)
    f = m.shape[0]
    triangles = _check_triangles(triangles)
    if triangles.shape[0] != f:
        raise ValueError(f"triangles must have f = {f} rows like the matrix, got {triangles.shape[0]}")
    face_area = np.asarray(face_area, dtype=np.float64)
    mom = moment_vectors(triangles, face_area)
    seen = np.asarray(m.sum(axis=1)).ravel() > 0
    total = float(face_area[seen].sum())
    keep = np.ones(f, dtype=np.float64) if covered is None else (~np.asarray(covered, dtype=bool)).astype(np.float64)
    sums = np.asarray(m.T.astype(np.float64) @ (mom * keep[:, None]))  # (p, 10)
    return features_from_moments(sums, total_area=total if total > 0 else 1.0)
