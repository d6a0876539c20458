"""Shared readers of the tour's stops back from their artifacts.

The stops are the chosen selection's viewpoints in selection order, plus the
robot's home as stop k when the configuration fixes one (`viewplan.ordering.stops`).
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


def selected_poses(
    poses: store.ArtifactRef, visibility: store.ArtifactRef, selection: store.ArtifactRef,
    robot_tour: store.ArtifactRef | None = None,
) -> np.ndarray:
    """(k, 4, 4) poses of the selected viewpoints, selection order (camera-to-part, mm).

    With a ``robot_tour`` artifact (`tasks.robot.robot_tour_task`) each pose is turned about
    its optical axis by the roll the arm takes it with (``roll_deg``): ``T_part_cam @ Rz(roll)``.
    The rolls are those that map the field of view onto itself, so the measurable set is unchanged.
    """
    T = store.read_artifact(poses, ["poses"])["poses"][selected_viewpoint_ids(visibility, selection)]
    if robot_tour is None:
        return T
    roll = np.radians(store.read_artifact(robot_tour, ["roll_deg"])["roll_deg"])
    if roll.shape != (T.shape[0],):
        raise ValueError(f"robot_tour roll_deg must be ({T.shape[0]},), got {roll.shape}")
    c, s = np.cos(roll), np.sin(roll)
    Rz = np.zeros((roll.size, 4, 4))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1] = c, -s, s, c
    Rz[:, 2, 2] = Rz[:, 3, 3] = 1.0
    return T @ Rz


def part_scene(part: store.ArtifactRef):
    """The process's one Open3D scene of the part (shared with visibility, via `load_scene`)."""
    return load_scene(part).scene
