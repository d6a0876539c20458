"""The robot cell of a part artifact, built once per process: what the reach and tour stages and
the robot's recording share (the frozen `viewplan.robot.collision.Cell` of a ``[robot]`` section)."""

from __future__ import annotations

import numpy as np

from tasks._io import load_mesh
from viewplan.robot.config import RobotConfig, build_cell

__all__ = ["cell_for"]

_CELLS: dict[tuple, object] = {}


def cell_for(part: dict, robot: dict):
    """The frozen cell of a ``[robot]`` section and a ``part`` artifact (one per process and pair)."""
    config = RobotConfig(**robot)
    key = (part["hash"], config.model_dump_json())
    if key not in _CELLS:
        mesh = load_mesh(part)
        _CELLS.clear()
        _CELLS[key] = build_cell(config, np.asarray(mesh.vertices), np.asarray(mesh.faces))
    return _CELLS[key]
