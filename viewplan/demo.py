"""The embedded demo part: an L-bracket with through holes and a pocket, made by code.

No file and no download: ``make_demo_part`` builds the part from boxes and cylinders
with manifold3d's exact booleans, so it is closed by construction, in mm, and
byte-identical on every call.  It is sized for the study's camera (20 mm scanning
distance, 120 deg field of view, 4 mm deep depth of view): 60 mm long, with features
(a pocket, holes through a 3 mm plate, the inside corner of the L) that hide faces from
some viewpoints, so a plan has something to decide, and slim enough to stay small: like
a CAD export it has few, long, thin triangles (340), and refined to 2 mm edges it has
about 7,500 faces (about 5,800 at the study camera's default limit of 2.4 mm).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

__all__ = ["make_demo_part", "write_demo_part", "DEMO_PART_NAME"]

#: the name the demo part goes by in reports and run folders
DEMO_PART_NAME = "demo_bracket"

# dimensions (mm)
_LENGTH = 60.0  # along x
_BASE_DEPTH = 12.0  # along y
_BASE_THICK = 3.0  # along z
_FLANGE_HEIGHT = 11.0  # along z, above the base
_FLANGE_THICK = 3.0  # along y
_HOLE_D = 4.0  # through holes in the base
_FLANGE_HOLE_D = 4.0  # through hole in the flange
_POCKET = (16.0, 5.0, 1.5)  # length, width, depth of the pocket in the base's top
_SEGMENTS = 24  # facets of each cylindrical hole


def make_demo_part() -> trimesh.Trimesh:
    """Build the demo L-bracket.

    Returns
    -------
    trimesh.Trimesh
        (v, 3) float64 vertices in mm, (f, 3) int64 faces: one closed, outward-wound
        body, 60 x 12 x 14 mm (base 60 x 12 x 3, flange 60 x 3 x 14), with two 4 mm
        through holes and a 16 x 5 x 1.5 mm pocket in the base and one 4 mm through
        hole in the flange.  Byte-identical on every call.
    """
    import manifold3d as m3d

    def box(x0: float, y0: float, z0: float, dx: float, dy: float, dz: float) -> "m3d.Manifold":
        return m3d.Manifold.cube((dx, dy, dz), False).translate((x0, y0, z0))

    def cylinder_z(x: float, y: float, z0: float, h: float, d: float) -> "m3d.Manifold":
        return m3d.Manifold.cylinder(h, d / 2.0, d / 2.0, _SEGMENTS, False).translate((x, y, z0))

    eps = 1.0  # cutters overshoot the faces they cut through
    base = box(0.0, 0.0, 0.0, _LENGTH, _BASE_DEPTH, _BASE_THICK)
    flange = box(0.0, _BASE_DEPTH - _FLANGE_THICK, 0.0, _LENGTH, _FLANGE_THICK, _BASE_THICK + _FLANGE_HEIGHT)
    part = base + flange
    hole_y = (_BASE_DEPTH - _FLANGE_THICK) / 2.0
    for x in (8.0, _LENGTH - 8.0):
        part = part - cylinder_z(x, hole_y, -eps, _BASE_THICK + 2 * eps, _HOLE_D)
    px, py, pz = _POCKET
    part = part - box((_LENGTH - px) / 2.0, hole_y - py / 2.0, _BASE_THICK - pz, px, py, pz + eps)
    # hole through the flange, along y: a z-cylinder rotated about x
    flange_hole = (
        m3d.Manifold.cylinder(_FLANGE_THICK + 2 * eps, _FLANGE_HOLE_D / 2.0, _FLANGE_HOLE_D / 2.0, _SEGMENTS, False)
        .rotate((-90.0, 0.0, 0.0))
        .translate((_LENGTH / 2.0, _BASE_DEPTH - _FLANGE_THICK - eps, _BASE_THICK + _FLANGE_HEIGHT / 2.0))
    )
    part = part - flange_hole
    mesh = part.to_mesh()
    vertices = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    out = trimesh.Trimesh(vertices, faces, process=False)
    if out.volume < 0:  # manifold winds outward; keep the guarantee explicit
        out = trimesh.Trimesh(vertices, faces[:, ::-1].copy(), process=False)
    return out


def write_demo_part(path: str | Path) -> Path:
    """Write the demo part to ``path`` (format from the suffix: .stl, .ply, .obj, ...).

    Parameters
    ----------
    path : str or Path
        Destination file; its parent folder must exist.

    Returns
    -------
    Path
        The file written.
    """
    p = Path(path)
    suffix = p.suffix.lower().lstrip(".")
    if not suffix:
        raise ValueError(f"cannot tell the format to write from {p}: add a suffix such as .stl or .ply")
    data = make_demo_part().export(file_type=suffix)
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p
