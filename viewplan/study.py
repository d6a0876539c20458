"""The study's figures in one table: what the benchmark and `viewplan compare` are set beside.

Chapter 5 (Tables 5.1, 5.2), sections 4.4, 4.5 and 5.4: the bunny, 45,520 faces, on an
i7-9700.  ``None``: the study gives no figure.
"""

from __future__ import annotations

__all__ = ["STUDY", "study"]

#: name -> (value, unit or note)
STUDY: dict[str, tuple[object, str]] = {
    # generation (Table 5.2, 3.2)
    "faces": (45_520, "faces"),
    "seed_faces": (4_552, "seed faces (10 %)"),
    "viewpoints": (4_552, "valid viewpoints"),
    "measurable_area_pct": (92.22, "% of the area"),
    "generation_s": (5 * 60.0, "s, candidates and visibility"),
    # selection (Tables 5.1, 5.2)
    "greedy_count": (402, "viewpoints, Method 1"),
    "greedy_reduction_pct": (91.17, "% fewer than the candidates"),
    "greedy_time": ("10 min", "Method 1"),
    "weighted_count": (428, "viewpoints, Method 2"),
    "weighted_time": ("3.5 days", "Method 2"),
    "annealing_count": (382, "viewpoints, Method 3"),
    "annealing_time": ("8-9 hours", "Method 3"),
    "exact_count": (None, "no exact cover in the study"),
    # ordering (4.4, 4.5, 5.4), on Method 3's 382 viewpoints
    "tour_viewpoints": (382, "stops"),
    "grid_points": ("200^3", "grid points"),
    "tour_length_mm": (9045.5, "mm"),
    "distance_matrix_s": (120 * 60.0, "s"),
    "aco_s": (60 * 60.0, "s"),
}


def study(name: str):
    """The study's value of one figure (None where the study gives none)."""
    return STUDY[name][0]
