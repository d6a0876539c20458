"""The tour's stops: the selected viewpoints, and the robot's home when one is fixed.

One rule, used by the distance matrix, the tour, the tool path, the masks and the
recording: with ``k`` selected viewpoints the stops are ``0 .. k-1`` (selection
order) and, when ``tour.home_mm`` fixes a start, the home is one more stop, index
``k`` (the last row of the distance matrix), which the tour starts from.  The home
is a position, not a camera pose: it has no viewpoint id (-1), no mask, and its
pose in the tool path is the identity rotation at the home position.

Glossary: k selected viewpoints, n stops (k, or k + 1 with a home).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["HOME_VIEWPOINT_ID", "stop_count", "stop_positions", "home_index", "is_home", "camera_stops", "stop_poses", "stop_viewpoint_ids"]

#: viewpoint id written for the home stop
HOME_VIEWPOINT_ID = -1


def _check_home(home_mm) -> np.ndarray | None:
    if home_mm is None:
        return None
    home = np.asarray(home_mm, dtype=np.float64).reshape(-1)
    if home.shape != (3,) or not np.all(np.isfinite(home)):
        raise ValueError(f"home_mm must be three finite numbers (mm), got {home_mm!r}")
    return home


def stop_positions(poses: np.ndarray, home_mm: Sequence[float] | None) -> np.ndarray:
    """Positions of the stops.

    Parameters
    ----------
    poses : (k, 4, 4) float
        Selected viewpoints, camera-to-part, mm, in selection order.
    home_mm : (3,) float or None
        The robot's home (part frame, mm), appended as stop k.

    Returns
    -------
    (n, 3) float, mm
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (k,4,4), got {poses.shape}")
    positions = poses[:, :3, 3]
    home = _check_home(home_mm)
    if home is not None:
        positions = np.vstack([positions, home[None]])
    return np.ascontiguousarray(positions)


def stop_count(k: int, home: bool) -> int:
    """Number of stops n: the k selected viewpoints, plus one for a fixed home."""
    return int(k) + (1 if home else 0)


def home_index(k: int, home: bool) -> int | None:
    """Index of the home stop (the tour's fixed start) among n stops, or None without a home."""
    return int(k) if home else None


def is_home(order: np.ndarray, k: int) -> np.ndarray:
    """(n,) bool: which entries of a visiting order are the home stop (index >= k)."""
    return np.asarray(order, dtype=np.int64) >= int(k)


def camera_stops(order: np.ndarray, k: int) -> np.ndarray:
    """The visiting order without the home: (k,) indices into the selection, in tour order."""
    order = np.asarray(order, dtype=np.int64)
    return order[~is_home(order, k)]


def stop_poses(poses: np.ndarray, home_mm: Sequence[float] | None) -> np.ndarray:
    """Poses of the stops: the selected viewpoints, then the home (identity rotation at home_mm).

    Parameters
    ----------
    poses : (k, 4, 4) float
    home_mm : (3,) float or None

    Returns
    -------
    (n, 4, 4) float
    """
    poses = np.asarray(poses, dtype=np.float64)
    home = _check_home(home_mm)
    if home is None:
        return poses.copy()
    home_pose = np.eye(4)
    home_pose[:3, 3] = home
    return np.concatenate([poses, home_pose[None]])


def stop_viewpoint_ids(viewpoint_id: np.ndarray, order: np.ndarray) -> np.ndarray:
    """Viewpoint id of each stop in visiting order; `HOME_VIEWPOINT_ID` for the home.

    Parameters
    ----------
    viewpoint_id : (k,) int
        Id of each selected viewpoint (e.g. its candidate index), selection order.
    order : (n,) int
        Visiting order (indices into the stops).

    Returns
    -------
    (n,) int64
    """
    viewpoint_id = np.asarray(viewpoint_id, dtype=np.int64).reshape(-1)
    order = np.asarray(order, dtype=np.int64).reshape(-1)
    k = viewpoint_id.size
    home = is_home(order, k)
    out = np.full(order.size, HOME_VIEWPOINT_ID, dtype=np.int64)
    out[~home] = viewpoint_id[order[~home]]
    return out
