"""What the camera can measure: candidate positions from the surface, 6-DoF poses and their
validity, the measurability of every face from every valid viewpoint, and the merge of faces
measured by the same viewpoints into weighted elements (the coverage problem the selection solves).
"""

__all__ = ["sampling", "viewpoints", "visibility", "reduction"]
