"""The tool path a robot cell consumes: ordered poses, legs and their waypoints.

``build_toolpath`` assembles, per stop in visiting order, the viewpoint id, position
(mm), orientation as a unit quaternion (w, x, y, z; w >= 0) and as the 4x4 matrix, the
collision-free waypoints from the previous stop and the leg's length, plus the total.
``TOOLPATH_SCHEMA`` is its JSON Schema (draft 2020-12); ``toolpath_rows`` flattens it
for CSV.  Parameters and lineage are the caller's to add under ``"provenance"``.

Glossary: k poses, n stops, w waypoints of one leg.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["SCHEMA_VERSION", "TOOLPATH_SCHEMA", "matrix_to_quaternion", "quaternion_to_matrix", "build_toolpath", "toolpath_rows"]

SCHEMA_VERSION = "1.0"

_vec3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}

TOOLPATH_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "https://viewplan.invalid/schemas/toolpath-1.0.json",
    "title": "viewplan tool path",
    "description": "Ordered camera poses in the part frame (mm), with the collision-free legs between them.",
    "type": "object",
    "required": ["schema_version", "units", "frame", "quaternion_order", "closed", "stops", "total_length_mm"],
    "properties": {
        "schema_version": {"const": SCHEMA_VERSION},
        "units": {"const": "mm"},
        "frame": {"type": "string", "description": "poses are camera-to-part transforms in the part frame"},
        "quaternion_order": {"const": "wxyz"},
        "closed": {"type": "boolean", "description": "true: after the last stop the path returns to the first (closing_leg)"},
        "total_length_mm": {"type": "number", "minimum": 0},
        "stops": {
            "type": "array",
            "items": {
                "type": "object",
                "required": ["stop", "viewpoint_id", "position_mm", "quaternion_wxyz", "matrix", "waypoints_mm", "leg_length_mm"],
                "properties": {
                    "stop": {"type": "integer", "minimum": 0, "description": "0-based position in the visiting order"},
                    "viewpoint_id": {"type": "integer", "minimum": -1, "description": "candidate index of the viewpoint; -1 for the robot's home (a fixed start that is not a camera stop)"},
                    "position_mm": _vec3,
                    "quaternion_wxyz": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
                    "matrix": {"type": "array", "items": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4}, "minItems": 4, "maxItems": 4},
                    "waypoints_mm": {
                        "type": "array",
                        "items": _vec3,
                        "description": "polyline from the previous stop's position to this one (both included); empty for stop 0",
                    },
                    "leg_length_mm": {"type": "number", "minimum": 0},
                },
                "additionalProperties": False,
            },
        },
        "closing_leg": {
            "type": "object",
            "required": ["waypoints_mm", "leg_length_mm"],
            "properties": {"waypoints_mm": {"type": "array", "items": _vec3}, "leg_length_mm": {"type": "number", "minimum": 0}},
            "additionalProperties": False,
            "description": "closed paths only: from the last stop back to the first",
        },
        "provenance": {"type": "object", "description": "parameters and lineage of the run that produced the path"},
    },
    "additionalProperties": False,
}


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrices to unit quaternions (w, x, y, z) with w >= 0.

    Shepperd's method: pick the largest of the four squared components for stability.

    Parameters
    ----------
    R : (..., 3, 3) float
        Rotation matrices (a 4x4 pose's upper-left block).

    Returns
    -------
    (..., 4) float
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"R must be (...,3,3), got {R.shape}")
    lead = R.shape[:-2]
    m = R.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    # candidates (4, p): 4*w^2, 4*x^2, 4*y^2, 4*z^2 up to the common term
    diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=0)
    pick = np.argmax(diag, axis=0)
    q = np.empty((len(m), 4))
    for case in range(4):
        s = pick == case
        if not s.any():
            continue
        a = m[s]
        if case == 0:
            r = np.sqrt(np.maximum(1.0 + tr[s], 0.0)) * 2.0  # 4w
            q[s] = np.stack([0.25 * r, (a[:, 2, 1] - a[:, 1, 2]) / r, (a[:, 0, 2] - a[:, 2, 0]) / r, (a[:, 1, 0] - a[:, 0, 1]) / r], axis=1)
        elif case == 1:
            r = np.sqrt(np.maximum(1.0 + a[:, 0, 0] - a[:, 1, 1] - a[:, 2, 2], 0.0)) * 2.0  # 4x
            q[s] = np.stack([(a[:, 2, 1] - a[:, 1, 2]) / r, 0.25 * r, (a[:, 0, 1] + a[:, 1, 0]) / r, (a[:, 0, 2] + a[:, 2, 0]) / r], axis=1)
        elif case == 2:
            r = np.sqrt(np.maximum(1.0 + a[:, 1, 1] - a[:, 0, 0] - a[:, 2, 2], 0.0)) * 2.0  # 4y
            q[s] = np.stack([(a[:, 0, 2] - a[:, 2, 0]) / r, (a[:, 0, 1] + a[:, 1, 0]) / r, 0.25 * r, (a[:, 1, 2] + a[:, 2, 1]) / r], axis=1)
        else:
            r = np.sqrt(np.maximum(1.0 + a[:, 2, 2] - a[:, 0, 0] - a[:, 1, 1], 0.0)) * 2.0  # 4z
            q[s] = np.stack([(a[:, 1, 0] - a[:, 0, 1]) / r, (a[:, 0, 2] + a[:, 2, 0]) / r, (a[:, 1, 2] + a[:, 2, 1]) / r, 0.25 * r], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q.reshape(*lead, 4)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (w, x, y, z) to rotation matrices.

    Parameters
    ----------
    q : (..., 4) float

    Returns
    -------
    (..., 3, 3) float
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ValueError(f"q must be (...,4), got {q.shape}")
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def _polyline_length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def build_toolpath(
    poses: np.ndarray,
    order: np.ndarray,
    legs: Sequence[np.ndarray],
    leg_length: np.ndarray,
    viewpoint_id: np.ndarray,
    *,
    closed: bool,
    closing_leg: np.ndarray | None = None,
    closing_length: float | None = None,
    provenance: dict | None = None,
) -> dict:
    """The tool path as a JSON-ready dict (see ``TOOLPATH_SCHEMA``).

    Parameters
    ----------
    poses : (k, 4, 4) float
        Poses of the selected viewpoints, camera-to-part, mm.
    order : (n,) int
        Visiting order as indices into ``poses``.
    legs : sequence of n (w_i, 3) float
        Waypoints into each stop from the previous one (``legs[0]``: empty, or the leg
        from a start that is not a stop); endpoints included.
    leg_length : (n,) float, mm
        Each leg's length (the distance matrix entry; ``leg_length[0]`` usually 0).
    viewpoint_id : (n,) int
        Identifier written for each stop (e.g. the candidate index).
    closed : bool
        Whether the path returns to the first stop; then ``closing_leg`` and
        ``closing_length`` (the leg from the last stop back) are required.
    closing_leg : (w, 3) float, optional
    closing_length : float, optional
    provenance : dict, optional
        Parameters and lineage, stored as given.

    Returns
    -------
    dict
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (k,4,4), got {poses.shape}")
    order = np.asarray(order, dtype=np.int64).reshape(-1)
    n = len(order)
    if n and (order.min() < 0 or order.max() >= len(poses)):
        raise ValueError(f"order indexes poses out of range [0, {len(poses)})")
    if len(legs) != n:
        raise ValueError(f"legs must have one entry per stop ({n}), got {len(legs)}")
    leg_length = np.asarray(leg_length, dtype=np.float64).reshape(-1)
    viewpoint_id = np.asarray(viewpoint_id, dtype=np.int64).reshape(-1)
    if leg_length.shape != (n,) or viewpoint_id.shape != (n,):
        raise ValueError(f"leg_length and viewpoint_id must be ({n},), got {leg_length.shape} and {viewpoint_id.shape}")
    if not np.all(np.isfinite(leg_length)) or np.any(leg_length < 0):
        raise ValueError("leg_length must be finite and >= 0")
    if closed and n > 1 and (closing_leg is None or closing_length is None):
        raise ValueError("a closed tool path needs closing_leg and closing_length")

    quats = matrix_to_quaternion(poses[order, :3, :3]) if n else np.zeros((0, 4))
    stops = []
    for s in range(n):
        pose = poses[order[s]]
        wp = np.asarray(legs[s], dtype=np.float64).reshape(-1, 3)
        stops.append(
            {
                "stop": s,
                "viewpoint_id": int(viewpoint_id[s]),
                "position_mm": [float(x) for x in pose[:3, 3]],
                "quaternion_wxyz": [float(x) for x in quats[s]],
                "matrix": [[float(x) for x in row] for row in pose],
                "waypoints_mm": [[float(x) for x in p] for p in wp],
                "leg_length_mm": float(leg_length[s]),
            }
        )
    total = float(leg_length.sum())
    out: dict = {
        "schema_version": SCHEMA_VERSION,
        "units": "mm",
        "frame": "part",
        "quaternion_order": "wxyz",
        "closed": bool(closed),
        "stops": stops,
        "total_length_mm": total,
    }
    if closed and n > 1:
        cl = np.asarray(closing_leg, dtype=np.float64).reshape(-1, 3)
        out["closing_leg"] = {"waypoints_mm": [[float(x) for x in p] for p in cl], "leg_length_mm": float(closing_length)}
        out["total_length_mm"] = total + float(closing_length)
    if provenance is not None:
        out["provenance"] = provenance
    return out


def toolpath_rows(toolpath: dict) -> list[dict]:
    """One flat row per stop for CSV (waypoints as a count; positions and quaternion split).

    Columns: stop, viewpoint_id, x_mm, y_mm, z_mm, qw, qx, qy, qz, leg_length_mm,
    n_waypoints, m00..m23 (the matrix's first three rows).
    """
    rows = []
    for st in toolpath["stops"]:
        row = {"stop": st["stop"], "viewpoint_id": st["viewpoint_id"]}
        row.update(zip(("x_mm", "y_mm", "z_mm"), st["position_mm"]))
        row.update(zip(("qw", "qx", "qy", "qz"), st["quaternion_wxyz"]))
        row["leg_length_mm"] = st["leg_length_mm"]
        row["n_waypoints"] = len(st["waypoints_mm"])
        for i in range(3):
            for j in range(4):
                row[f"m{i}{j}"] = st["matrix"][i][j]
        rows.append(row)
    return rows
