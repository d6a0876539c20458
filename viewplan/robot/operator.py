"""What an operator needs to place the part for a setup: pictures, not roll-pitch-yaw angles.

For a setup's placement ``T_base_part`` (and the previous setup's): the part rendered in its
resting pose on the table from the operator's side (the side of the part away from the arm's
base) and from above; the faces of the part that rest on the table (their lowest band, facing
down), marked on a view of the part as it lies in the previous setup, seen from the side those
faces then face, so the operator sees which side goes down; and the anchor, the bottom centre
of the part's bounding box on the table, where ``robot.part_position_mm`` places it.

Glossary: v vertices, f faces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from viewplan.geometry.raycast import PartScene
from viewplan.views import render_part_orthographic

__all__ = ["OperatorViews", "Resting", "resting_faces", "describe_resting", "resting_sentence", "operator_views",
           "side_name", "PART_RGB", "RESTING_RGB", "COVERED_RGB"]

PART_RGB, RESTING_RGB, COVERED_RGB = (190, 190, 190), (40, 90, 230), (70, 180, 90)
#: a face rests on the table when it faces down within this angle ...
_DOWN_DEG = 25.0
#: ... and lies within this share of the part's height above its lowest point
_BAND = 0.01
#: the resting faces are one side of the part's own frame when their mean normal is this close to its axis
_SIDE_DEG = 10.0


@dataclass(frozen=True)
class OperatorViews:
    """Pictures and figures of one setup (images (s, s, 3) uint8; lengths mm, base frame).

    Attributes
    ----------
    side, above : the part on the table from the operator's side and from above
    turn : the part as it lies in the previous setup, the faces that now rest on the table marked
        (None for the first setup)
    resting_face_index : (r,) int, faces resting on the table
    resting_area_mm2 : float
    anchor_mm : (3,) float, the bottom centre of the bounding box (what part_position_mm places)
    operator_direction : (3,) float, from the part towards the operator
    turn_direction : (3,) float or None, in the previous setup's frame, the side the resting faces face
    resting : `Resting`, what rests on the table and how to name it
    """

    side: np.ndarray
    above: np.ndarray
    turn: np.ndarray | None
    resting_face_index: np.ndarray
    resting_area_mm2: float
    anchor_mm: np.ndarray
    operator_direction: np.ndarray
    turn_direction: np.ndarray | None
    resting: Resting


def side_name(direction: np.ndarray) -> str:
    """The axis side nearest a direction (3,): "+X", "-Z", ..."""
    d = np.asarray(direction, float)
    i = int(np.argmax(np.abs(d)))
    return ("+" if d[i] > 0 else "-") + "XYZ"[i]


def _patches(mesh: trimesh.Trimesh, index: np.ndarray) -> int:
    """Groups of the faces ``index`` (r,) that share an edge (connected components)."""
    if index.size == 0:
        return 0
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    pos = np.full(len(mesh.faces), -1, np.int64)
    pos[index] = np.arange(index.size)
    pairs = pos[mesh.face_adjacency]  # (a, 2)
    pairs = pairs[(pairs >= 0).all(axis=1)]
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(index.size, index.size))
    return int(connected_components(graph, directed=False)[0])


def _placed(vertices: np.ndarray, faces: np.ndarray, T: np.ndarray) -> trimesh.Trimesh:
    T = np.asarray(T, float)
    return trimesh.Trimesh(np.asarray(vertices, float) @ T[:3, :3].T + T[:3, 3], faces, process=False, validate=False)


def resting_faces(vertices_mm: np.ndarray, faces: np.ndarray, T_base_part: np.ndarray) -> np.ndarray:
    """(r,) int: the faces of the part placed by ``T_base_part`` that rest on the table (base +Z up).

    Faces facing down (within 25 deg) in the lowest 1 % of the part's height.  A part that rests
    on edges or points only (nothing flat at the bottom) gets the faces in that band that face
    down at all (the faces whose edges it stands on, not the faces rising from those edges), or
    failing those every face in the band.
    """
    mesh = _placed(vertices_mm, faces, T_base_part)
    z = mesh.vertices[:, 2]
    band = max(_BAND * float(z.max() - z.min()), 1e-6)
    corner_z = mesh.vertices[mesh.faces][:, :, 2]  # (f, 3) mm
    low = corner_z.max(axis=1) <= z.min() + band
    down = mesh.face_normals[:, 2] <= -np.cos(np.radians(_DOWN_DEG))
    chosen = np.flatnonzero(low & down)
    if chosen.size:
        return chosen
    touching = corner_z.min(axis=1) <= z.min() + band
    facing_down = touching & (mesh.face_normals[:, 2] < -1e-9)
    return np.flatnonzero(facing_down if facing_down.any() else touching)


@dataclass(frozen=True)
class Resting:
    """What of the part rests on the table in one placement.

    Attributes
    ----------
    face_index : (r,) int, the resting faces (`resting_faces`)
    area_mm2 : float, their area
    side : str or None, the side of the part's own frame that rests on the table ("-Z", "+X", ...) when the
        resting faces' mean normal lies within 10 deg of that axis, else None
    flat : bool, every resting face faces down (False: the part stands on edges or points)
    patches : int, separate contact areas (groups of resting faces sharing edges)
    down_own : (3,) float, unit, the table's downward normal in the part's own frame
    """

    face_index: np.ndarray
    area_mm2: float
    side: str | None
    flat: bool
    patches: int
    down_own: np.ndarray


def describe_resting(vertices_mm: np.ndarray, faces: np.ndarray, T_base_part: np.ndarray) -> Resting:
    """The faces of the part placed by ``T_base_part`` that rest on the table, and how to name them.

    Parameters
    ----------
    vertices_mm : (v, 3) float, the part in its own frame; faces : (f, 3) int
    T_base_part : (4, 4) float, the placement (base frame, mm; base +Z up)
    """
    faces = np.asarray(faces, np.int64)
    rest = resting_faces(vertices_mm, faces, T_base_part)
    R = np.asarray(T_base_part, float)[:3, :3]
    down_own = R.T @ np.array([0.0, 0.0, -1.0])
    own = trimesh.Trimesh(np.asarray(vertices_mm, float), faces, process=False, validate=False)
    mean = (own.face_normals[rest] * own.area_faces[rest, None]).sum(axis=0)
    mean = mean / np.linalg.norm(mean) if np.linalg.norm(mean) > 1e-9 else down_own
    i = int(np.argmax(np.abs(mean)))
    side = side_name(mean) if abs(float(mean[i])) >= np.cos(np.radians(_SIDE_DEG)) else None
    down_placed = (own.face_normals[rest] @ R.T)[:, 2]
    flat = bool(rest.size) and bool((down_placed <= -np.cos(np.radians(_DOWN_DEG))).all())
    return Resting(rest, float(own.area_faces[rest].sum()), side, flat, _patches(own, rest), down_own)


def resting_sentence(resting: Resting) -> str:
    """Which of the part's own faces rest on the table, in words (the sheet's and the report's)."""
    what = (f"its own {resting.side} side goes down" if resting.side is not None
            else "the blue faces go down" + ("" if resting.flat else " (it stands on their edges)"))
    areas = "1 contact area" if resting.patches == 1 else f"{resting.patches} separate contact areas"
    return f"{what} on the table: {areas}, {resting.face_index.size} faces, {resting.area_mm2:.1f} mm^2"


def _render(mesh: trimesh.Trimesh, colours: np.ndarray, direction, size_px: int) -> np.ndarray:
    lo, hi = mesh.bounds
    return render_part_orthographic(PartScene(mesh), colours, mesh.face_normals, direction, lo, hi, size_px=size_px)


def operator_views(
    vertices_mm: np.ndarray,
    faces: np.ndarray,
    T_base_part: np.ndarray,
    previous_T_base_part: np.ndarray | None = None,
    *,
    covered_faces: np.ndarray | None = None,
    size_px: int = 260,
) -> OperatorViews:
    """The pictures of one setup (see the module docstring).

    Parameters
    ----------
    vertices_mm : (v, 3) float, the part in its own frame
    faces : (f, 3) int
    T_base_part : (4, 4) float, this setup's placement (base frame, mm)
    previous_T_base_part : (4, 4) float or None, the previous setup's
    covered_faces : (f,) bool or None, faces this setup measures (green)
    size_px : side of each picture

    Returns
    -------
    OperatorViews; its ``turn`` is None when ``previous_T_base_part`` is None
    """
    faces = np.asarray(faces, np.int64)
    mesh = _placed(vertices_mm, faces, T_base_part)
    resting = describe_resting(vertices_mm, faces, T_base_part)
    rest = resting.face_index
    colours = np.tile(np.asarray(PART_RGB, np.uint8), (faces.shape[0], 1))
    if covered_faces is not None:
        colours[np.asarray(covered_faces, bool)] = COVERED_RGB
    lo, hi = mesh.bounds
    centre = (lo + hi) / 2.0
    away = np.array([centre[0], centre[1], 0.0])  # from the arm's base towards the part, horizontal
    operator = away / np.linalg.norm(away) if np.linalg.norm(away) > 1e-9 else np.array([-1.0, 0.0, 0.0])
    side = _render(mesh, colours, operator + np.array([0.0, 0.0, 0.35]), size_px)
    above = _render(mesh, colours, (0.0, 0.0, 1.0), size_px)
    turn = turn_dir = None
    if previous_T_base_part is not None:
        before = _placed(vertices_mm, faces, previous_T_base_part)
        marked = np.tile(np.asarray(PART_RGB, np.uint8), (faces.shape[0], 1))
        marked[rest] = RESTING_RGB
        n = (before.face_normals[rest] * before.area_faces[rest, None]).sum(axis=0)
        turn_dir = n / np.linalg.norm(n) if np.linalg.norm(n) > 1e-9 else np.array([0.0, 0.0, 1.0])
        turn = _render(before, marked, turn_dir + 0.2 * operator, size_px)
    anchor = np.array([centre[0], centre[1], lo[2]])
    return OperatorViews(side, above, turn, rest, resting.area_mm2, anchor, operator, turn_dir, resting)
