"""The tool path a robot cell consumes: ordered poses, legs and their waypoints.

``plan_toolpath`` is the tool path stage: the legs of the tour (`viewplan.ordering.distances.tour_legs`),
their clearance checked against the mesh and re-routed where needed
(`viewplan.ordering.distances.enforce_leg_clearance`), and the documents, as one `ToolPath`.
A leg the tour grid draws too close to the part (a wall or edge thinner than a cell) is
re-planned on a fine local grid (`viewplan.ordering.replan`); ``document["clearance"]`` names
it.  ``build_toolpath`` assembles, per stop in visiting order, the viewpoint id, position
(mm), orientation as a unit quaternion (w, x, y, z; w >= 0) and as the 4x4 matrix, the
collision-free waypoints from the previous stop and the leg's length, plus the total.
``TOOLPATH_SCHEMA`` is its JSON Schema (draft 2020-12); ``toolpath_rows`` flattens it
for CSV.  Parameters and lineage are the caller's to add under ``"provenance"``.
The stops and the robot's home follow `viewplan.ordering.stops`.

Glossary: k poses, n stops, w waypoints of one leg.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from viewplan.ordering.stops import stop_poses, stop_positions, stop_viewpoint_ids

__all__ = [
    "SCHEMA_VERSION",
    "TOOLPATH_SCHEMA",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "build_toolpath",
    "toolpath_rows",
    "ToolPath",
    "assemble_toolpath",
    "plan_toolpath",
]

SCHEMA_VERSION = "1.2"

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
        "clearance": {
            "type": "object",
            "required": ["clearance_mm", "tolerance_mm", "required_mm", "min_distance_mm", "rerouted_legs", "legs_below"],
            "properties": {
                "clearance_mm": {"type": "number", "minimum": 0, "description": "grid.clearance_mm"},
                "tolerance_mm": {"type": "number", "minimum": 0, "description": "half a grid cell (largest spacing / 2)"},
                "required_mm": {"type": "number", "minimum": 0, "description": "every point of every leg keeps this distance from the part"},
                "min_distance_mm": {"type": "number", "description": "the closest any leg comes to the part (a lower bound, checked against the mesh)"},
                "rerouted_legs": {"type": "array", "items": {"type": "integer", "minimum": 0},
                                  "description": "legs moved off the part after the path search (leg i leads into stop i + 1; the closing leg is the last)"},
                "legs_below": {"type": "array", "items": {"type": "integer", "minimum": 0},
                               "description": "legs that do not keep required_mm (could not be re-routed); empty when the promise holds"},
                "replanned_legs": {"type": "array", "items": {"type": "integer", "minimum": 0},
                                   "description": "those of rerouted_legs planned again in free space on a fine local grid of the mesh's exact distance (a feature thinner than a grid cell)"},
            },
            "additionalProperties": False,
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
    clearance: dict | None = None,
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
    clearance : dict, optional
        The legs' clearance report (``TOOLPATH_SCHEMA["properties"]["clearance"]``).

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
    if clearance is not None:
        out["clearance"] = clearance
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


@dataclass(frozen=True)
class ToolPath:
    """The tool path of a tour: its document and its legs as arrays.

    Attributes
    ----------
    document : dict
        JSON-ready, valid against ``TOOLPATH_SCHEMA``.
    waypoints : (w, 3) float, mm
        Every leg's polyline joined, leg after leg (leg i from stop i to stop i + 1;
        a closed path's last leg returns to stop 0).
    waypoint_indptr : (legs + 1,) int64
        Leg i is ``waypoints[waypoint_indptr[i]:waypoint_indptr[i + 1]]``.
    leg_length : (legs,) float, mm
        The distance matrix's entry, or the polyline's length for a re-routed leg.
    detour : (legs,) bool
        The leg is longer than the straight segment between its stops.
    min_distance_mm : (legs,) float, mm
        Lower bound of each leg's distance to the part (checked against the mesh).
    clearance_ok : (legs,) bool
        The leg keeps ``document["clearance"]["required_mm"]``.
    rerouted : (legs,) bool
        The leg was moved off the part after the path search.
    """

    document: dict
    waypoints: np.ndarray
    waypoint_indptr: np.ndarray
    leg_length: np.ndarray
    detour: np.ndarray
    min_distance_mm: np.ndarray
    clearance_ok: np.ndarray
    rerouted: np.ndarray

    def json_text(self) -> str:
        """``toolpath.json``."""
        return json.dumps(self.document, indent=1) + "\n"

    def csv_text(self) -> str:
        """``toolpath.csv``: one row per stop (`toolpath_rows`)."""
        rows = toolpath_rows(self.document)
        buf = io.StringIO()
        if rows:
            writer = csv.DictWriter(buf, fieldnames=list(rows[0].keys()))
            writer.writeheader()
            writer.writerows(rows)
        return buf.getvalue()


def assemble_toolpath(
    poses: np.ndarray,
    order: np.ndarray,
    legs: Sequence[np.ndarray],
    distances: np.ndarray,
    viewpoint_id: np.ndarray,
    *,
    home_mm: Sequence[float] | None,
    closed: bool,
    clearance=None,
    provenance: dict | None = None,
) -> ToolPath:
    """The tool path of a tour from its legs (stop s is reached by leg s - 1).

    Parameters
    ----------
    poses : (k, 4, 4) float
        Selected viewpoints, camera-to-part, mm, selection order.
    order : (n,) int
        Visiting order over the stops (`viewplan.ordering.stops`: home = k when fixed).
    legs : sequence of (w_i, 3) float, mm
        Leg i from ``order[i]`` to ``order[i + 1]``: n - 1 legs, n when closed.
    distances : (n, n) float, mm, or None
        The distance matrix the tour was ordered on; None: each leg's length is its polyline's
        (a tour ordered by other means, e.g. a further setup's joint-space program).
    viewpoint_id : (k,) int
        Id of each selected viewpoint (its candidate index).
    home_mm : (3,) float or None
    closed : bool
    clearance : viewplan.ordering.distances.LegClearance, optional
        The legs' clearance check (`viewplan.ordering.distances.enforce_leg_clearance`).
    provenance : dict, optional

    Returns
    -------
    ToolPath
    """
    order = np.asarray(order, dtype=np.int64).reshape(-1)
    n = len(order)
    all_poses = stop_poses(poses, home_mm)
    positions = all_poses[:, :3, 3]
    d = None if distances is None else np.asarray(distances, dtype=np.float64)
    if d is not None and d.shape != (len(all_poses), len(all_poses)):
        raise ValueError(f"distances must be ({len(all_poses)},{len(all_poses)}) for the stops, got {d.shape}")
    legs = [np.asarray(leg, dtype=np.float64).reshape(-1, 3) for leg in legs]
    want = n if closed else max(n - 1, 0)
    if len(legs) != want:
        raise ValueError(f"{'a closed' if closed else 'an open'} tour of {n} stops has {want} legs, got {len(legs)}")
    nxt = np.roll(order, -1) if closed else order[1:]
    frm = order[: len(legs)]
    to = nxt[: len(legs)]
    if clearance is not None and len(clearance.rerouted) != len(legs):
        raise ValueError(f"clearance covers {len(clearance.rerouted)} legs, the tour has {len(legs)}")
    rerouted = np.asarray(clearance.rerouted, dtype=bool) if clearance is not None else np.zeros(len(legs), dtype=bool)
    polyline = np.asarray([_polyline_length(leg) for leg in legs], dtype=np.float64)
    leg_length = polyline if d is None else (d[frm, to] if len(legs) else np.zeros(0))
    leg_length = np.where(rerouted, polyline, leg_length) if len(legs) else np.zeros(0)
    straight = np.linalg.norm(positions[to] - positions[frm], axis=1) if len(legs) else np.zeros(0)
    detour = leg_length > straight * (1 + 1e-9) + 1e-9

    ids = stop_viewpoint_ids(viewpoint_id, order)
    stop_legs = [np.zeros((0, 3))] + legs[: max(n - 1, 0)]
    stop_len = np.concatenate([[0.0], leg_length[: max(n - 1, 0)]]) if n else np.zeros(0)
    has_closing = closed and n > 1
    report = None
    if clearance is not None:
        report = {
            "clearance_mm": float(clearance.clearance_mm),
            "tolerance_mm": float(clearance.tolerance_mm),
            "required_mm": float(clearance.required_mm),
            "min_distance_mm": float(np.min(clearance.min_distance_mm)) if len(legs) else float("inf"),
            "rerouted_legs": [int(i) for i in np.flatnonzero(clearance.rerouted)],
            "legs_below": [int(i) for i in np.flatnonzero(~np.asarray(clearance.ok, dtype=bool))],
        }
        if clearance.replanned is not None:
            report["replanned_legs"] = [int(i) for i in np.flatnonzero(clearance.replanned)]
        if not np.isfinite(report["min_distance_mm"]):
            report["min_distance_mm"] = 0.0
    document = build_toolpath(
        all_poses, order, stop_legs, stop_len, ids, closed=has_closing,
        closing_leg=legs[-1] if has_closing else None,
        closing_length=float(leg_length[-1]) if has_closing else None,
        provenance=provenance, clearance=report,
    )
    indptr = np.concatenate([[0], np.cumsum([len(leg) for leg in legs])]).astype(np.int64)
    waypoints = np.concatenate(legs) if legs else np.zeros((0, 3))
    return ToolPath(
        document=document, waypoints=waypoints, waypoint_indptr=indptr, leg_length=np.asarray(leg_length, dtype=np.float64),
        detour=np.asarray(detour, dtype=bool),
        min_distance_mm=np.asarray(clearance.min_distance_mm if clearance is not None else np.full(len(legs), np.nan)),
        clearance_ok=np.asarray(clearance.ok if clearance is not None else np.ones(len(legs), dtype=bool), dtype=bool),
        rerouted=rerouted,
    )


def plan_toolpath(
    grid,
    poses: np.ndarray,
    order: np.ndarray,
    distances: np.ndarray | None,
    viewpoint_id: np.ndarray,
    *,
    mesh_scene_or_mesh,
    home_mm: Sequence[float] | None,
    closed: bool,
    provenance: dict | None = None,
    on_legs: Callable[[int, int], None] | None = None,
    on_replan: Callable[[int, int], None] | None = None,
) -> ToolPath:
    """The tool path stage: legs of the tour, their clearance kept against the mesh, the documents.

    Parameters
    ----------
    grid : viewplan.geometry.grid.OccupancyGrid
        The grid the distance matrix was computed on (its clearance is the promise's).
    poses, order, distances, viewpoint_id, home_mm, closed, provenance : as in `assemble_toolpath`
    mesh_scene_or_mesh : trimesh.Trimesh or RaycastingScene
        The part, for the exact leg tests and the clearance check.
    on_legs : callable(done, total), optional
        Called as the legs are made (their set-up and straight checks first, in shares of a leg:
        `viewplan.ordering.distances.tour_legs`), bounded and pushed out (three steps a leg), after
        each (for a progress line; nothing here depends on it).
    on_replan : callable(done, total), optional
        The re-planning of the legs pushing out did not fix, in local grids searched and likely
        to search in all (`viewplan.ordering.distances.enforce_leg_clearance`).

    Returns
    -------
    ToolPath
        ``document["clearance"]`` names every re-routed leg and every leg that still
        comes closer than promised (``legs_below``; empty when the promise holds).
    """
    # imported here: the schema and the documents need no Open3D, numba or dijkstra3d
    from viewplan.ordering.distances import enforce_leg_clearance, tour_legs

    positions = stop_positions(poses, home_mm)
    n = len(order) if closed else max(len(order) - 1, 0)
    tell = on_legs if on_legs is not None else (lambda done, total: None)
    legs = tour_legs(grid, positions, order, mesh_scene_or_mesh=mesh_scene_or_mesh, closed=closed, clearance_mm=grid.clearance_mm,
                     on_leg=lambda done: tell(done, 3 * n))
    legs, clearance = enforce_leg_clearance(grid, legs, mesh_scene_or_mesh=mesh_scene_or_mesh, clearance_mm=grid.clearance_mm,
                                            on_leg=lambda done: tell(n + done, 3 * n), on_replan=on_replan)
    return assemble_toolpath(
        poses, order, legs, distances, viewpoint_id, home_mm=home_mm, closed=closed, clearance=clearance, provenance=provenance
    )
