"""The unit hint: a part read in millimetres that is more likely a file in inches.

A part in metres or in microns is caught by its size alone (``mesh.implausible_size``).
A part in inches is not: 5 in read as 5 mm is a plausible small part.  What gives it away
is that it is smaller than what one view of the camera measures (nothing to plan), that
25.4 times it is a plausible size, and that its extents are round numbers of inches
rather than of millimetres (a drawing's 5 x 2.5 x 1.375).
"""

from __future__ import annotations

import numpy as np

from viewplan.constants import UNIT_TO_MM, mesh_tol

__all__ = ["InchHint", "inch_hint"]


class InchHint(str):
    """The hint's one line; ``strong`` when the extents are round inches (then ``mesh.implausible_size`` decides)."""

    strong: bool

    def __new__(cls, text: str, strong: bool) -> "InchHint":
        obj = super().__new__(cls, text)
        obj.strong = strong
        return obj


def _round(values: np.ndarray, step: float) -> bool:
    q = values / step
    return bool(np.all(np.abs(q - np.round(q)) <= mesh_tol.round_tol_fraction) and np.all(np.round(q) >= 1))


def inch_hint(extents_mm: np.ndarray, *, footprint_mm: float, scan_distance_mm: float) -> InchHint | None:
    """The one line naming ``--units in`` for a part read in mm that looks like a file in inches; None if not.

    Parameters
    ----------
    extents_mm : (3,) float
        Bounding-box extents of the part as read in millimetres, mm.
    footprint_mm : float
        Side of the square one view measures at the scanning distance, mm.
    scan_distance_mm : float
        The camera's scanning distance, mm (the plausible sizes are
        ``mesh_tol.size_min_rel`` to ``size_max_rel`` of it).

    Returns
    -------
    InchHint or None
        None when the part is at least the footprint, when 25.4 times it is not a
        plausible size, or when its extents are round millimetres (0.5 mm steps).
        Otherwise the line; ``strong`` when every extent is a round number of inches.
    """
    extents = np.asarray(extents_mm, dtype=np.float64).reshape(3)
    size = float(extents.max())
    inch = UNIT_TO_MM["in"]
    lo, hi = mesh_tol.size_min_rel * scan_distance_mm, mesh_tol.size_max_rel * scan_distance_mm
    if not (0 < size < footprint_mm and lo <= size * inch <= hi) or _round(extents, mesh_tol.round_mm):
        return None
    strong = _round(extents, mesh_tol.round_in)
    dims = " x ".join(f"{x:.4g}" for x in extents)
    why = (f"its extents {dims} are round numbers of inches" if strong else
           f"smaller than what one view measures ({footprint_mm:.3g} mm)")
    text = (f"part is {size:.3g} mm across read in millimetres and {why}: a file in inches? use --units in "
            f"(it would be {size * inch:.4g} mm across); if millimetres are right, say so with --units mm")
    return InchHint(text, strong)
