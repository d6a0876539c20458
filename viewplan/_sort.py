"""A stable argsort of 64-bit keys, compiled: the same permutation as ``np.argsort(kind="stable")``,
for integer keys (`stable_argsort`) and, inside compiled code, float keys (`float_order`).

NumPy's stable argsort of integers wider than 16 bits is a merge sort (n log n comparisons); the
samples' lattice sorts 8 M node keys and priorities on CTC-01 this way, about 0.6 s a sort.  An LSD
radix sort of 11-bit digits takes six passes over the data (fewer where every key shares a digit),
and a stable sort of given keys has one result: the same permutation, not an approximation.

Glossary: n keys.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["stable_argsort", "radix_order", "float_order"]

#: the sign bit: flipping it orders int64 keys as uint64
_SIGN = np.uint64(1) << np.uint64(63)


@numba.njit(cache=True, nogil=True)
def radix_order(keys: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """The stable ascending order of ``keys`` (n,) uint64, (n,) int64; ``keys`` is used as a buffer
    (its values are lost: pass a copy).

    Six passes of 11 bits (the counts stay in the cache); a pass whose digit every key shares is
    skipped (the order stays), so keys of a small range take one pass a significant digit.
    """
    n = keys.size
    order = np.empty(n, np.int64)
    for i in range(n):
        order[i] = i
    keys_out = np.empty(n, np.uint64)
    order_out = np.empty(n, np.int64)
    mask = np.uint64(0x7FF)
    count = np.empty(2049, np.int64)
    # loops rather than ``count.max()`` or ``np.arange``: each numpy function is a compile of its own
    for p in range(6):
        shift = np.uint64(11 * p)
        for d in range(2049):
            count[d] = 0
        for i in range(n):
            count[np.int64((keys[i] >> shift) & mask) + 1] += 1
        single = False  # every key has this digit: the order stays
        for d in range(2049):
            if count[d] == n:
                single = True
        if single:
            continue
        for d in range(2048):
            count[d + 1] += count[d]
        for i in range(n):
            d = np.int64((keys[i] >> shift) & mask)
            at = count[d]
            keys_out[at] = keys[i]
            order_out[at] = order[i]
            count[d] = at + 1
        keys, keys_out = keys_out, keys
        order, order_out = order_out, order
    return order


@numba.njit(cache=True, nogil=True)
def float_order(values: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """``np.argsort(values, kind="stable")`` of (n,) float64 without NaN, (n,) int64, by `radix_order`.

    Each float's bits are mapped to a uint64 of the same order (-0.0 to +0.0 first, as a
    comparison sort sees them equal); ``values`` is not changed.
    """
    n = values.size
    keys = (values + 0.0).view(np.uint64)  # a new array: -0.0 + 0.0 is +0.0
    for i in range(n):
        k = keys[i]
        keys[i] = ~k if k & _SIGN else k | _SIGN
    return radix_order(keys)


def stable_argsort(values: np.ndarray) -> np.ndarray:
    """``np.argsort(values, kind="stable")`` of (n,) int64 or uint64 (or a narrower integer type), (n,) int64.

    Parameters
    ----------
    values : (n,) integer array (not changed)

    Returns
    -------
    (n,) int64, the permutation that sorts ``values``, equal keys in their index order
    """
    a = np.asarray(values).ravel()
    if a.dtype.kind not in "iu":
        raise TypeError(f"stable_argsort sorts integer keys, got {a.dtype}")
    if a.dtype.kind == "u":
        keys = np.ascontiguousarray(a, dtype=np.uint64).copy()
    else:  # two's complement with the sign bit flipped: the same order as unsigned keys
        keys = np.ascontiguousarray(a, dtype=np.int64).view(np.uint64) ^ _SIGN
    return radix_order(keys)
