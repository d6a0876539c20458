"""In which order to visit them: the tour"s stops, collision-free travel distances through the
occupancy grid, the tour (ant colony plus local search) and the tool path a robot cell follows,
every leg checked against the mesh for its clearance; a leg the grid draws too close (a wall or
edge thinner than a cell) re-planned on a fine local grid of the mesh's exact distance
(``replan``), and an independent dense check of any tool path against the mesh (``legcheck``).
"""

__all__ = ["stops", "distances", "tour", "toolpath", "replan", "legcheck", "subset"]
