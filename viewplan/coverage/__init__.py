"""What the camera can measure: candidate positions from the surface, 6-DoF poses and their
validity, the coverage samples (the surface itself as the unit of coverage, or the study's faces),
the measurability of every sample from every valid viewpoint, the top-up (a candidate for every
unmeasured point, tilted where its normal pose is invalid), and the merge of samples measured by
the same viewpoints into weighted elements (the coverage problem the selection solves).
"""

__all__ = ["candidate_points", "samples", "viewpoints", "tilt", "topup", "visibility", "reduction"]
