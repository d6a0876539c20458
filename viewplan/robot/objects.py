"""Cell objects from mesh files: fixtures, clamps, enclosure walls, a camera mount or ring light.

Each object is a mesh (STL, OBJ, PLY or STEP) placed in one of four frames:

* ``base``: fixed in the cell (walls, a camera stand), pose ``T_base_obj``;
* ``part``: moves with the part in every setup and on the turntable (the fixture that
  holds it, its clamps), pose ``T_part_obj``;
* ``flange`` or ``camera``: moves with the camera (its mount, a ring light), pose
  ``T_flange_obj`` or ``T_cam_obj``.

How they are checked (inside the one validity checker,
:func:`viewplan.robot.collision.state_reasons`, and the reach stage's per-pose camera check):
a capsule (a link's envelope or the camera body) hits a base or part object when a sample of
its axis (at most ``cell.sample_spacing_mm`` apart) is closer to the object's surface than
the capsule's radius plus half the sample spacing, or lies inside it (Open3D's
RaycastingScene, as for the part).  An object on the tool is checked through its envelope
(a capsule fitted so every vertex lies inside, :mod:`viewplan.robot.envelopes`) against the
part, the table, the keep-out boxes and the base and part objects, and against the links the
camera body is checked against.  Objects are not checked against the part they hold, nor
against each other: they are placed, not moved by the plan.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["ObjectError", "CellObject", "OBJECT_FRAMES", "load_object_mesh", "make_cell_object"]

OBJECT_FRAMES = ("base", "part", "flange", "camera")
_UNITS_MM = {"mm": 1.0, "m": 1000.0, "in": 25.4}


class ObjectError(ValueError):
    """A cell object's file that cannot be used: one line naming the file and the problem."""


@dataclass(frozen=True)
class CellObject:
    """One object of the cell (immutable).

    Attributes
    ----------
    name : str
    frame : 'base', 'part', 'flange' or 'camera'
    T_frame_obj : (4, 4) float, mm: the object's pose in its frame
    vertices_mm : (v, 3) float, in the object's own frame
    faces : (f, 3) int
    source : str, the file and its hash
    envelope_mm : (a (3,), b (3,), radius) in the object's frame, for objects on the tool
    """

    name: str
    frame: str
    T_frame_obj: np.ndarray
    vertices_mm: np.ndarray
    faces: np.ndarray
    source: str
    envelope_mm: tuple | None = None
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def on_tool(self) -> bool:
        return self.frame in ("flange", "camera")

    def scene(self):
        """Open3D scene of the mesh in the object's frame (built once)."""
        if "scene" not in self._cache:
            import trimesh

            from viewplan.geometry.raycast import PartScene

            self._cache["scene"] = PartScene(trimesh.Trimesh(self.vertices_mm, self.faces, process=False))
        return self._cache["scene"]

    def vertices_in_frame(self) -> np.ndarray:
        """(v, 3) mm: the vertices in the object's frame of placement."""
        return self.vertices_mm @ self.T_frame_obj[:3, :3].T + self.T_frame_obj[:3, 3]


def load_object_mesh(path: str | Path, *, units: str = "mm") -> tuple[np.ndarray, np.ndarray, str]:
    """Vertices (mm), faces and a sha256 of a mesh file; :class:`ObjectError` in one line otherwise."""
    import trimesh

    p = Path(path)
    if not p.is_file():
        raise ObjectError(f"cell object file not found: {p}")
    if units not in _UNITS_MM:
        raise ObjectError(f"{p}: unknown units {units!r} (mm, m or in)")
    data = p.read_bytes()
    if not data:
        raise ObjectError(f"{p}: the cell object file is empty")
    suffix = p.suffix.lower()
    if suffix in (".step", ".stp"):
        from viewplan.geometry.step import read_step

        try:
            v, f, _ = read_step(p)
        except Exception as exc:
            raise ObjectError(f"{p}: cannot read the STEP file: {' '.join(str(exc).split())}") from None
        v, f = np.asarray(v, float), np.asarray(f, np.int64)  # STEP carries its own unit; read as mm
    elif suffix in (".stl", ".obj", ".ply"):
        try:
            mesh = trimesh.load(str(p), force="mesh", process=False)
        except Exception as exc:
            raise ObjectError(f"{p}: cannot read the mesh: {' '.join(str(exc).split()) or type(exc).__name__}") from None
        if not isinstance(mesh, trimesh.Trimesh):
            raise ObjectError(f"{p}: the file holds no triangle mesh")
        v, f = np.asarray(mesh.vertices, float) * _UNITS_MM[units], np.asarray(mesh.faces, np.int64)
    else:
        raise ObjectError(f"{p}: unsupported cell object format {suffix!r} (STL, OBJ, PLY or STEP)")
    if f.ndim != 2 or f.shape[0] == 0:
        raise ObjectError(f"{p}: the cell object mesh has no triangles")
    if not np.all(np.isfinite(v)):
        raise ObjectError(f"{p}: the cell object mesh has non-finite vertex coordinates")
    return v, f, hashlib.sha256(data).hexdigest()


def make_cell_object(name: str, frame: str, T_frame_obj: np.ndarray, path: str | Path, *, units: str = "mm") -> CellObject:
    """Read the file and place it; objects on the tool get their envelope."""
    if frame not in OBJECT_FRAMES:
        raise ObjectError(f"cell object {name!r}: frame {frame!r} is not one of {', '.join(OBJECT_FRAMES)}")
    T = np.asarray(T_frame_obj, float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ObjectError(f"cell object {name!r}: its pose must be a finite 4x4 matrix")
    v, f, sha = load_object_mesh(path, units=units)
    envelope = None
    if frame in ("flange", "camera"):
        from viewplan.robot.envelopes import fit_capsule

        env = fit_capsule(v / 1000.0, link=name, hull_volume_m3=0.0)
        envelope = (np.asarray(env.a_m) * 1000.0, np.asarray(env.b_m) * 1000.0, env.radius_m * 1000.0)
    return CellObject(name, frame, T, v, f, f"{path} sha256:{sha[:16]}", envelope)
