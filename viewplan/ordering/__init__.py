"""In which order to visit them: the tour"s stops, collision-free travel distances through the
occupancy grid, the tour (ant colony plus local search) and the tool path a robot cell follows,
every leg checked against the mesh for its clearance.
"""

__all__ = ["stops", "distances", "tour", "toolpath"]
