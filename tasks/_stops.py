"""Shared readers of the tour's stops back from their artifacts.

The stops are the chosen selection's viewpoints in selection order, plus the
robot's home as stop k when the configuration fixes one (`viewplan.stops`).
"""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import load_scene

__all__ = ["selected_poses", "selected_viewpoint_ids", "part_scene"]


def selected_viewpoint_ids(visibility: store.ArtifactRef, selection: store.ArtifactRef) -> np.ndarray:
    """(k,) int64: the candidate index (row of the ``poses`` artifact) of each selected viewpoint."""
    candidate = store.read_artifact(visibility, ["viewpoint_candidate"])["viewpoint_candidate"]
    selected = store.read_artifact(selection, ["selected_index"])["selected_index"]
    return np.asarray(candidate[selected], dtype=np.int64)


def selected_poses(poses: store.ArtifactRef, visibility: store.ArtifactRef, selection: store.ArtifactRef) -> np.ndarray:
    """(k, 4, 4) poses of the selected viewpoints, selection order (camera-to-part, mm)."""
    return store.read_artifact(poses, ["poses"])["poses"][selected_viewpoint_ids(visibility, selection)]


def part_scene(part: store.ArtifactRef):
    """The process's one Open3D scene of the part (shared with visibility, via `load_scene`)."""
    return load_scene(part).scene
