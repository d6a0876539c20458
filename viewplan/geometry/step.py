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
import subprocess
import sys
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
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _reader_errors(lines: list[str]) -> str:
    """OpenCASCADE's error lines in one phrase ("" if none), e.g. "Incorrect Syntax; Unresolved Reference"."""
    found = []
    for line in lines:
        m = re.search(r"ERR\s+\w+\s*:\s*([^:*]+?)\s*(?::|\*|$)", line)
        if m and m.group(1) not in found:
            found.append(m.group(1))
    return "; ".join(found)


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


#: the tessellation, run in a child interpreter: argv core.so src dst linear_mm angular_rad; prints the
#: status.  It loads cascadio's compiled core alone (the package imports trimesh and numpy: 1.5 s more)
_TESSELLATE = (
    "import importlib.util, sys\n"
    "core, src, dst, lin, ang = sys.argv[1:3] + sys.argv[3:4] + [float(x) for x in sys.argv[4:6]]\n"
    "spec = importlib.util.spec_from_file_location('cascadio._core', core)\n"
    "cascadio = importlib.util.module_from_spec(spec)\n"
    "spec.loader.exec_module(cascadio)\n"
    "status = cascadio.step_to_glb(src, dst, tol_linear=lin, tol_angular=ang, tol_relative=False,\n"
    "                              merge_primitives=True, use_parallel=True)\n"
    "print('viewplan-status', status, flush=True)\n"
)
#: a STEP real (ISO 10303-21: digits, a point, an optional exponent)
_STEP_REAL = re.compile(r"[+-]?\d+\.?\d*(?:[eE][+-]?\d+)?")
_POINT_ENTITY = re.compile(r"(#\d+)\s*=\s*(?:CARTESIAN_POINT|DIRECTION)\s*\(\s*'[^']*'\s*,\s*\(([^)]*)\)", re.I)


def _check_coordinates(text: str, p: Path) -> None:
    """Refuse points and directions whose numbers are not STEP reals or are beyond any part.

    OpenCASCADE loops without end on a ``nan`` coordinate: refused here by name first.
    """
    for m in _POINT_ENTITY.finditer(text):
        for token in (t.strip() for t in m.group(2).split(",")):
            if not _STEP_REAL.fullmatch(token):
                raise PartError(
                    f"part file {p} is corrupt: entity {m.group(1)} has the coordinate {token[:20]!r}, not a number; "
                    "export the part again"
                )
            if abs(float(token)) > mesh_tol.coordinate_max:
                raise PartError(
                    f"part file {p} is corrupt: entity {m.group(1)} has the coordinate {token[:20]} "
                    f"(beyond {mesh_tol.coordinate_max:.0e}, larger than any part); export the part again"
                )


def _tessellate(p: Path, glb: Path, linear_tol_mm: float, angular_tol_deg: float) -> tuple[trimesh.Scene, str]:
    """Tessellate with OpenCASCADE into ``glb`` and read it back; (scene, the reader's errors as a phrase).

    OpenCASCADE runs in a child interpreter: on some corrupt files it crashes
    (a segmentation fault found by the fuzz campaign), which must be a
    refusal, not the end of the command line; and it prints its complaints on
    stdout and stderr, which are collected here and named in a refusal or a warning
    instead of reaching the console.
    """
    argv = [sys.executable, "-c", _TESSELLATE, cascadio._core.__file__, str(p), str(glb), repr(float(linear_tol_mm)),
            repr(math.radians(angular_tol_deg))]
    proc = subprocess.run(argv, capture_output=True, text=True, errors="replace")
    console = [x.strip() for x in _ANSI.sub("", proc.stdout + proc.stderr).splitlines() if x.strip()]
    errors = _reader_errors(console)
    said = f" (OpenCASCADE: {errors})" if errors else ""
    status = next((x.split()[1] for x in console if x.startswith("viewplan-status ")), None)
    if proc.returncode < 0:
        raise PartError(
            f"part file {p} is corrupt: OpenCASCADE crashed reading it (signal {-proc.returncode}){said}; "
            "export the part again"
        )
    if proc.returncode != 0 or status is None:
        last = next((x for x in reversed(console) if not x.startswith("viewplan-status")), "no message")
        raise PartError(f"part file {p} is corrupt or not a readable STEP file: {last}{said}; export the part again")
    if status != "0" or not glb.exists() or glb.stat().st_size == 0:
        raise PartError(
            f"part file {p} is corrupt or not a readable STEP file (OpenCASCADE status {status}){said}; "
            "export the part again"
        )
    try:
        scene = trimesh.load(str(glb), force="scene", process=False)
    except Exception as exc:  # cascadio wrote a file trimesh cannot read: the STEP file's content is at fault
        msg = " ".join(str(exc).split())
        raise PartError(f"tessellation of {p} could not be read back: {msg}{said}; export the part again") from None
    return scene, errors


#: one tessellated piece: node name, vertices (v, 3) mm, faces (f, 3), closed, area mm^2
_Piece = tuple[str, np.ndarray, np.ndarray, bool, float]


def _welded_pieces(scene: trimesh.Scene, weld_tol: float) -> tuple[list[_Piece], int, int]:
    """Each geometry node of the tessellation in mm, welded on its own, sliver faces dropped.

    Returns the pieces (in sorted node order), the faces tessellated and the faces the
    weld collapsed.
    """
    # glTF is in metres; OpenCASCADE converted the CAD unit to metres on export
    to_mm = 1000.0 if (scene.units in (None, "m", "meters", "meter")) else trimesh.units.unit_conversion(scene.units, "mm")

    pieces: list[_Piece] = []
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
    return pieces, tessellated, collapsed_total


def _drop_open_sheets(
    pieces: list[_Piece],
) -> tuple[list[tuple[str, np.ndarray, np.ndarray]], list[dict[str, Any]], list[str]]:
    """The closed pieces when there are any (else every piece), the dropped open ones, and a warning per drop.

    Returns kept (name, vertices, faces), dropped ({name, faces, area_mm2}) and warnings.
    """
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
    return kept, dropped, warnings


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
        (sliver faces whose vertices the weld merged), reader_errors (OpenCASCADE's
        complaints about the file, "" if none), warnings (list).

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
    text = raw.decode("latin-1", errors="replace")
    unit = step_length_unit(text)
    _check_coordinates(text, p)
    weld_tol = mesh_tol.step_weld_fraction * linear_tol_mm
    with tempfile.TemporaryDirectory(prefix="viewplan-step-") as tmp:
        scene, reader_errors = _tessellate(p, Path(tmp) / "part.glb", linear_tol_mm, angular_tol_deg)
    pieces, tessellated, collapsed_total = _welded_pieces(scene, weld_tol)
    said = f" (OpenCASCADE: {reader_errors}; export the part again)" if reader_errors else ""
    if not pieces:
        raise PartError(f"STEP file {p} has no surfaces to tessellate (only curves, points or nothing){said}")
    warnings: list[str] = []
    if reader_errors:
        warnings.append(f"OpenCASCADE reported errors reading the file ({reader_errors}): check the tessellation")
    kept, dropped, sheet_warnings = _drop_open_sheets(pieces)
    warnings.extend(sheet_warnings)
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
        "reader_errors": reader_errors,
        "warnings": warnings,
    }
    return np.concatenate(vertices_list), np.concatenate(faces_list), info
