"""Tessellate a STEP (ISO 10303-21) CAD file into one welded triangle mesh in mm.

The B-rep is tessellated by OpenCASCADE through cascadio (``cascadio.step_to_glb``,
the same path trimesh's STEP loader takes), with the linear (chordal) and angular
deflection passed through.  OpenCASCADE reads the file's declared length unit and
works in mm, so the linear tolerance is in mm whatever the file's unit; the GLB it
writes is in metres (glTF's unit) and is scaled back to mm here.  Each solid comes out
as one triangle set per B-rep face, with the vertices of shared edges duplicated; they
are welded with a tolerance tied to the linear tolerance, giving one closed mesh per
solid.  Open sheets that are not part of any solid (construction or annotation
surfaces some CAD systems export) are dropped with a warning when closed solids are
present; curves and points (PMI) are ignored.

Cleaning and checking the result is ``viewplan.geometry.mesh.load_part``'s job (it imports this
module; this module imports neither it nor anything that does); this module only
returns vertices, faces and what it did.
"""

from __future__ import annotations

import math
import re
import tempfile
from pathlib import Path
from typing import Any

import cascadio
import numpy as np
import trimesh

from viewplan.constants import mesh_tol
from viewplan.errors import PartError
from viewplan.geometry.weld import weld_vertices

__all__ = ["read_step", "step_length_unit", "STEP_TESSELLATOR"]

#: the tessellator named in reports and lineage
STEP_TESSELLATOR = "OpenCASCADE BRepMesh via cascadio"

_CONVERTED_UNIT = re.compile(r"CONVERSION_BASED_UNIT\s*\(\s*'(INCH|FOOT|MIL)'", re.I)
_SI_LENGTH_UNIT = re.compile(r"SI_UNIT\s*\(\s*(\.[A-Z]+\.|\$)\s*,\s*\.METRE\.\s*\)", re.I)


def step_length_unit(text: str) -> str:
    """The length unit a STEP file declares, as a word ("inch", "millimetre", ...).

    Parameters
    ----------
    text : str
        The file's content (its DATA section holds the unit entities).

    Returns
    -------
    str
        "inch", "foot", "mil", "<prefix>metre" or "unknown".  An inch file also
        declares millimetres (the base of its conversion), so a conversion-based unit
        wins.
    """
    m = _CONVERTED_UNIT.search(text)
    if m:
        return m.group(1).lower()
    m = _SI_LENGTH_UNIT.search(text)
    if m:
        prefix = m.group(1).strip(".").lower()
        return ("" if prefix == "$" else prefix) + "metre"
    return "unknown"


def read_step(
    path: str | Path,
    *,
    linear_tol_mm: float = 0.05,
    angular_tol_deg: float = 5.0,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Tessellate a STEP file and weld it into one mesh.

    Parameters
    ----------
    path : str or Path
        .step or .stp file (AP203/AP214/AP242).
    linear_tol_mm : float
        Largest chordal deviation of the triangles from the CAD surfaces (mm), > 0.
    angular_tol_deg : float
        Largest angle between neighbouring triangles' normals along a curved
        surface (deg), in (0, 90).

    Returns
    -------
    vertices : (v, 3) float64
        mm.
    faces : (f, 3) int64
        All kept solids, concatenated; each welded on its own.
    info : dict
        tessellator, linear_tol_mm, angular_tol_deg, weld_tol_mm,
        declared_length_unit, solids (kept), dropped_open_shells (list of
        {name, faces, area_mm2}), faces_tessellated, faces_collapsed_by_weld
        (sliver faces whose vertices the weld merged), warnings (list).

    Raises
    ------
    PartError
        Unreadable or empty STEP file, or no surfaces in it.
    """
    p = Path(path)
    if not (linear_tol_mm > 0 and math.isfinite(linear_tol_mm)):
        raise PartError(f"STEP linear tolerance must be > 0 mm, got {linear_tol_mm}")
    if not (0 < angular_tol_deg < 90):
        raise PartError(f"STEP angular tolerance must be in (0, 90) deg, got {angular_tol_deg}")
    raw = p.read_bytes()
    head = raw[:4096].decode("latin-1", errors="replace")
    if "ISO-10303-21" not in head:
        raise PartError(
            f"part file {p} is corrupt or not a STEP file: no ISO-10303-21 header; export the part again"
        )
    unit = step_length_unit(raw.decode("latin-1", errors="replace"))
    weld_tol = mesh_tol.step_weld_fraction * linear_tol_mm
    with tempfile.TemporaryDirectory(prefix="viewplan-step-") as tmp:
        glb = Path(tmp) / "part.glb"
        try:
            status = cascadio.step_to_glb(
                str(p),
                str(glb),
                tol_linear=float(linear_tol_mm),
                tol_angular=math.radians(angular_tol_deg),
                tol_relative=False,
                merge_primitives=True,
                use_parallel=True,
            )
        except Exception as exc:  # cascadio raises RuntimeError and others
            msg = " ".join(str(exc).split())
            raise PartError(
                f"part file {p} is corrupt or not a readable STEP file: {msg}; export the part again"
            ) from None
        if status != 0 or not glb.exists() or glb.stat().st_size == 0:
            raise PartError(
                f"part file {p} is corrupt or not a readable STEP file (OpenCASCADE status {status}); "
                "export the part again"
            )
        try:
            scene = trimesh.load(str(glb), force="scene", process=False)
        except Exception as exc:  # pragma: no cover - cascadio wrote it
            raise PartError(f"tessellation of {p} could not be read back: {exc}") from None
    # glTF is in metres; OpenCASCADE converted the CAD unit to metres on export
    to_mm = 1000.0 if (scene.units in (None, "m", "meters", "meter")) else trimesh.units.unit_conversion(scene.units, "mm")

    pieces: list[tuple[str, np.ndarray, np.ndarray, bool, float]] = []
    tessellated = 0
    collapsed_total = 0
    for node in sorted(scene.graph.nodes_geometry):
        transform, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        verts = trimesh.transform_points(np.asarray(geom.vertices, dtype=np.float64), transform) * to_mm
        faces = np.asarray(geom.faces, dtype=np.int64)
        tessellated += len(faces)
        verts, faces, _ = weld_vertices(verts, faces, tol_mm=weld_tol)
        collapsed = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])
        faces = faces[~collapsed]
        collapsed_total += int(collapsed.sum())
        edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        closed = bool(len(counts)) and bool(np.all(counts == 2))
        area = float(trimesh.Trimesh(verts, faces, process=False).area)
        pieces.append((str(node), verts, faces, closed, area))
    if not pieces:
        raise PartError(f"STEP file {p} has no surfaces to tessellate (only curves, points or nothing)")
    warnings: list[str] = []
    dropped: list[dict[str, Any]] = []
    if any(closed for *_, closed, _ in pieces):
        kept = []
        for name, verts, faces, closed, area in pieces:
            if closed:
                kept.append((name, verts, faces))
            else:
                dropped.append({"name": name, "faces": int(len(faces)), "area_mm2": area})
                warnings.append(
                    f"dropped open surface '{name}' ({len(faces)} faces, {area:.4g} mm^2): "
                    "a sheet that is not part of any solid"
                )
    else:
        kept = [(name, verts, faces) for name, verts, faces, _, _ in pieces]
    vertices_list, faces_list, offset = [], [], 0
    for _, verts, faces in kept:
        vertices_list.append(verts)
        faces_list.append(faces + offset)
        offset += len(verts)
    info: dict[str, Any] = {
        "tessellator": STEP_TESSELLATOR,
        "cascadio_version": getattr(cascadio, "__version__", "unknown"),
        "linear_tol_mm": float(linear_tol_mm),
        "angular_tol_deg": float(angular_tol_deg),
        "weld_tol_mm": float(weld_tol),
        "declared_length_unit": unit,
        "solids": len(kept),
        "dropped_open_shells": dropped,
        "faces_tessellated": int(tessellated),
        "faces_collapsed_by_weld": collapsed_total,
        "warnings": warnings,
    }
    return np.concatenate(vertices_list), np.concatenate(faces_list), info
