"""A 4 x 4 matrix product for the compiled kinematics kernels (numba), the sums in a fixed order."""

from __future__ import annotations

import numba


@numba.njit(cache=True, nogil=True)
def matmul4_into(A, B, out):  # pragma: no cover - compiled
    """out (4, 4) <- A (4, 4) @ B (4, 4); ``out`` must not be ``A`` or ``B``."""
    for i in range(4):
        for j in range(4):
            s = 0.0
            for m in range(4):
                s += A[i, m] * B[m, j]
            out[i, j] = s
