"""The part as geometry: reading a file (mesh formats and STEP) into one clean, closed,
outward-wound mesh in millimetres, welding and refining it, ray casting and distance queries
against it, and the occupancy grid around it that the tour travels through.
"""

__all__ = ["mesh", "step", "weld", "refine", "raycast", "grid"]
