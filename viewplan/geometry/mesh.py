"""Read a part file into one clean, closed, outward-wound triangle mesh in millimetres.

``load_part`` is the only way a part enters the pipeline.  It reads STL, OBJ, PLY (and
whatever else trimesh reads; STEP through ``viewplan.geometry.step``), scales the file's units to
mm, welds duplicate vertices, removes degenerate and duplicate faces, makes the winding
consistent, checks that every body is closed (or fills the holes when asked), turns
inside-out bodies outward (cavities stay inward), optionally refines the faces, and
reports every step in a JSON-serialisable dict.  Anything it cannot turn into a solid is
refused with a ``PartError`` (`viewplan.errors`) whose one-line message names the problem
and the remedy.  After reading, `_finish` runs the steps as named functions, in order:
`_check_arrays`, `_weld_and_deduplicate`, `_orient_faces`, `_remove_zero_area`,
`_drop_unreferenced`, `_close`, `_orient_bodies`, the size check, `_refine`, `_describe`.

Glossary: v vertices, f faces, b bodies, e edges.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components

from viewplan.constants import UNIT_NAMES, UNIT_TO_MM, mesh_tol, tol
from viewplan.errors import PartError, check_part_file
from viewplan.geometry.step import read_step
from viewplan.geometry.units import inch_hint
from viewplan.geometry.weld import weld_vertices
from viewplan._text import one_line

__all__ = [
    "PartError",
    "LoadedPart",
    "load_part",
    "load_mesh_bytes",
    "prepare_part",
    "weld_vertices",
    "boundary_loops",
    "fill_holes",
    "body_labels",
    "mesh_content_hash",
    "STEP_SUFFIXES",
]

#: file suffixes read as STEP (through viewplan.geometry.step)
STEP_SUFFIXES = (".step", ".stp")


@dataclass(frozen=True)
class LoadedPart:
    """A cleaned part.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        (v, 3) float64 vertices in mm, (f, 3) int64 faces; closed, consistently wound,
        every body's volume positive (cavities negative).
    report : dict
        JSON-serialisable record of what was read and done (see ``load_part``).
    content_hash : str
        sha256 hex digest of the mesh's vertices and faces bytes (``mesh_content_hash``).
    """

    mesh: trimesh.Trimesh
    report: dict[str, Any] = field(default_factory=dict)
    content_hash: str = ""


# ----------------------------------------------------------------------------------------
# public entry points
# ----------------------------------------------------------------------------------------


def load_part(
    path: str | Path,
    *,
    units: str = "mm",
    repair: bool = False,
    max_edge_mm: float | None = None,
    step_linear_tol_mm: float = 0.05,
    step_angular_tol_deg: float = 5.0,
    scan_distance_mm: float = 20.0,
    implausible_size: str = "warn",
    footprint_mm: float | None = None,
    units_given: bool = True,
) -> LoadedPart:
    """Read, clean and check a part file.

    Parameters
    ----------
    path : str or Path
        STL, OBJ, PLY, GLB, OFF ... (anything trimesh reads) or STEP (.step/.stp).
    units : {"mm", "cm", "m", "in"}
        Length unit of the file's coordinates; the mesh is scaled to mm.  STEP files
        declare their own units, so this is ignored for them (with a warning if not "mm").
    repair : bool
        Fill the holes of an open mesh (reported) instead of refusing it.
    max_edge_mm : float or None
        Refine the faces until no edge is longer than this (``viewplan.geometry.refine``).
    step_linear_tol_mm, step_angular_tol_deg : float
        STEP tessellation tolerances (chordal deviation in mm, angular deviation in deg).
    scan_distance_mm : float
        Camera scanning distance; a part implausibly small or large for it gets a
        warning naming the likely unit.
    implausible_size : {"warn", "refuse"}
        "refuse": such a part is refused (a `PartError` naming the likely unit) instead.
    footprint_mm : float or None
        Side of what one view measures, mm; with ``units_given`` False, a mesh file
        read in mm that looks like a file in inches (`viewplan.geometry.units.inch_hint`)
        gets the hint as a warning, or is refused with it where its extents are round
        inches and ``implausible_size`` is "refuse".  None: no such check.
    units_given : bool
        Whether the user stated ``units`` (then it is taken as said).

    Returns
    -------
    LoadedPart
        ``report`` keys: source, source_format, units, scale_to_mm, faces_in,
        vertices_in, merged_vertices, degenerate_faces_removed (with the breakdown
        collapsed_faces_removed, zero_area_faces_removed, zero_area_neighbours_split),
        duplicate_faces_removed, unreferenced_vertices_removed, inconsistent_faces_fixed,
        faces_reoriented, bodies_flipped, bodies, holes, boundary_edges,
        non_manifold_edges, repair, holes_filled, fill_faces_added, fill_method,
        refinement (dict or None), faces_out, vertices_out, area_mm2, volume_mm3,
        extents_mm, bounds_mm, max_edge_mm, mean_edge_mm, warnings (list of str),
        seconds (read/clean/refine), and for STEP input ``step`` (tessellation
        parameters and what the CAD file declared).

    Raises
    ------
    PartError
        Missing, empty or unparseable file, no faces, non-finite coordinates, an open
        mesh without ``repair`` (with the number of holes and boundary edges), a mesh
        still open after repair, non-manifold edges, or a zero-volume body.
    """
    _check_units(units)
    p = check_part_file(path, suffixes=None)
    suffix = p.suffix.lower()
    t0 = time.perf_counter()
    warnings: list[str] = []
    if suffix in STEP_SUFFIXES:
        vertices, faces, step_info = read_step(
            p, linear_tol_mm=step_linear_tol_mm, angular_tol_deg=step_angular_tol_deg
        )
        warnings.extend(step_info.get("warnings", []))
        if units != "mm":
            warnings.append(
                f"--units {units} ignored: a STEP file declares its own length unit "
                f"({step_info.get('declared_length_unit', 'unknown')}); the mesh is in mm"
            )
        scale = 1.0
        source_format = "step"
    else:
        vertices, faces = _read_mesh_file(p, suffix.lstrip("."))
        scale = UNIT_TO_MM[units]
        step_info = None
        source_format = suffix.lstrip(".") or "unknown"
    read_s = time.perf_counter() - t0
    try:
        return _finish(
            vertices,
            faces,
            source=str(p),
            source_format=source_format,
            units="mm" if step_info is not None else units,
            scale=scale,
            repair=repair,
            max_edge_mm=max_edge_mm,
            scan_distance_mm=scan_distance_mm,
            implausible_size=implausible_size,
            warnings=warnings,
            step_info=step_info,
            read_s=read_s,
            inch_footprint_mm=None if (units_given or step_info is not None or units != "mm") else footprint_mm,
        )
    except PartError as exc:
        if step_info and step_info.get("reader_errors"):  # a broken file, not a broken solid: say so
            raise PartError(f"{exc} (OpenCASCADE: {step_info['reader_errors']} in the file; or export it again)") from None
        raise


def load_mesh_bytes(
    data: bytes,
    *,
    file_type: str,
    units: str = "mm",
    repair: bool = False,
    max_edge_mm: float | None = None,
    step_linear_tol_mm: float = 0.05,
    step_angular_tol_deg: float = 5.0,
    scan_distance_mm: float = 20.0,
    implausible_size: str = "warn",
    name: str = "<bytes>",
) -> LoadedPart:
    """``load_part`` for a file's content held in memory.

    Parameters
    ----------
    data : bytes
        The file's bytes.
    file_type : str
        Format as a suffix without the dot ("stl", "ply", "obj", "step", ...).
    name : str
        What to call the source in the report and messages.

    Other parameters are those of ``load_part``.
    """
    _check_units(units)
    ft = file_type.lower().lstrip(".")
    if len(data) == 0:
        raise PartError(f"part data is empty (0 bytes): {name}")
    if "." + ft in STEP_SUFFIXES:
        with tempfile.TemporaryDirectory(prefix="viewplan-step-") as tmp:
            path = Path(tmp) / f"part.{ft}"
            path.write_bytes(data)
            part = load_part(
                path,
                units=units,
                repair=repair,
                max_edge_mm=max_edge_mm,
                step_linear_tol_mm=step_linear_tol_mm,
                step_angular_tol_deg=step_angular_tol_deg,
                scan_distance_mm=scan_distance_mm,
                implausible_size=implausible_size,
            )
        part.report["source"] = name
        return part
    t0 = time.perf_counter()
    vertices, faces = _parse_mesh(io.BytesIO(data), ft, name)
    return _finish(
        vertices,
        faces,
        source=name,
        source_format=ft,
        units=units,
        scale=UNIT_TO_MM[units],
        repair=repair,
        max_edge_mm=max_edge_mm,
        scan_distance_mm=scan_distance_mm,
        implausible_size=implausible_size,
        warnings=[],
        step_info=None,
        read_s=time.perf_counter() - t0,
    )


def prepare_part(
    mesh: trimesh.Trimesh,
    *,
    units: str = "mm",
    repair: bool = False,
    max_edge_mm: float | None = None,
    scan_distance_mm: float = 20.0,
    implausible_size: str = "warn",
    source: str = "<memory>",
) -> LoadedPart:
    """Clean and check an in-memory mesh exactly as ``load_part`` does a file.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        (v, 3) vertices in ``units``, (f, 3) faces.

    Other parameters are those of ``load_part``.
    """
    _check_units(units)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    return _finish(
        vertices,
        faces,
        source=source,
        source_format="memory",
        units=units,
        scale=UNIT_TO_MM[units],
        repair=repair,
        max_edge_mm=max_edge_mm,
        scan_distance_mm=scan_distance_mm,
        implausible_size=implausible_size,
        warnings=[],
        step_info=None,
        read_s=0.0,
    )


def mesh_content_hash(vertices: np.ndarray, faces: np.ndarray) -> str:
    """sha256 of a mesh's geometry, stable across runs and machines.

    Parameters
    ----------
    vertices : (v, 3) float
        Hashed as little-endian float64.
    faces : (f, 3) int
        Hashed as little-endian int64.

    Returns
    -------
    str
        64 hex digits.
    """
    v = np.ascontiguousarray(vertices, dtype="<f8")
    f = np.ascontiguousarray(faces, dtype="<i8")
    h = hashlib.sha256()
    h.update(f"viewplan-mesh-v1 {v.shape} {f.shape}".encode())
    h.update(v.tobytes())
    h.update(f.tobytes())
    return h.hexdigest()


# ----------------------------------------------------------------------------------------
# reading
# ----------------------------------------------------------------------------------------


#: the remedy named when a file cannot be parsed
_REEXPORT = "export the part again (STL, OBJ, PLY, OFF, GLB or STEP)"


def _check_units(units: str) -> None:
    if units not in UNIT_TO_MM:
        raise PartError(f"unknown units {units!r}: use one of {', '.join(UNIT_TO_MM)}")


def _read_mesh_file(path: Path, file_type: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        with open(path, "rb") as fh:
            return _parse_mesh(fh, file_type, str(path))
    except PermissionError as exc:
        raise PartError(f"part file cannot be read: {path}: {exc.strerror} (check its permissions)") from None


@contextlib.contextmanager
def _trimesh_quiet() -> Iterator[None]:
    """Keep trimesh's own log records off the console while it parses a file.

    trimesh logs what it skips with a traceback (an ASCII STL whose normal lines hold
    ``1.#QNAN``: "failed to extract face_normals", 15 lines through Python's last-resort
    handler before any logging is set up); what it skips is recomputed or checked
    here (normals are recomputed from the winding, everything else is refused by name).
    """
    names = ["trimesh", *(n for n in logging.root.manager.loggerDict if n.startswith("trimesh."))]
    loggers = [logging.getLogger(n) for n in names]  # trimesh logs as "trimesh.util"
    disabled = [lg.disabled for lg in loggers]
    for lg in loggers:
        lg.disabled = True
    try:
        yield
    finally:
        for lg, was in zip(loggers, disabled):
            lg.disabled = was


def _stl_truncation(file_obj: Any) -> str | None:
    """What is wrong with a binary STL shorter than its header says (None: not that).

    A binary STL is an 80-byte header, a uint32 triangle count and 50 bytes per
    triangle; a file cut short (an interrupted copy or download) has fewer bytes.
    """
    try:
        file_obj.seek(0)
        data = file_obj.read()
    except (AttributeError, OSError):
        return None
    if len(data) < 84:
        if data.lstrip()[:5].lower() == b"solid":
            return None
        return f"a binary STL needs at least 84 bytes (header and triangle count), the file has {len(data)}"
    count = int(np.frombuffer(data[80:84], dtype="<u4")[0])
    expected = 84 + 50 * count
    if len(data) < expected and b"facet" not in data[:1024].lower():
        return (
            f"truncated binary STL: its header announces {count:,} triangles ({expected:,} bytes), "
            f"the file has {len(data):,} bytes"
        )
    return None


def _parse_mesh(file_obj: Any, file_type: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Parse mesh bytes with trimesh; scenes are concatenated (transforms applied)."""
    if not file_type:
        raise PartError(f"cannot tell the format of {name}: the file has no suffix (name it .stl, .obj, .ply, ...)")
    try:
        # NaN/inf coordinates make trimesh's normals warn; they are refused by name later
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"), _trimesh_quiet():
            loaded = trimesh.load(file_obj, file_type=file_type, process=False)
    except Exception as exc:  # trimesh raises many types for bad input
        msg = one_line(str(exc)) or type(exc).__name__
        if file_type == "stl":
            msg = _stl_truncation(file_obj) or msg
        raise PartError(f"part file {name} is corrupt or not a {file_type.upper()} file: {msg}; {_REEXPORT}") from None
    meshes: list[trimesh.Trimesh] = []
    points_only = False
    if isinstance(loaded, trimesh.Scene):
        for geom in loaded.dump():
            if isinstance(geom, trimesh.Trimesh):
                meshes.append(geom)
            elif isinstance(geom, trimesh.PointCloud) and len(geom.vertices):
                points_only = True
    elif isinstance(loaded, trimesh.Trimesh):
        meshes.append(loaded)
    elif isinstance(loaded, trimesh.PointCloud):
        points_only = len(loaded.vertices) > 0
    meshes = [m for m in meshes if len(m.faces)]
    if not meshes:
        if points_only:
            raise PartError(
                f"part file {name} has vertices but no faces: a point cloud, not a surface mesh; "
                "reconstruct a closed surface from it first"
            )
        why = (_stl_truncation(file_obj) if file_type == "stl" else None) or "no triangles could be read"
        raise PartError(f"part file {name} is corrupt or not a {file_type.upper()} file: {why}; {_REEXPORT}")
    vertices_list, faces_list, offset = [], [], 0
    for m in meshes:
        vertices_list.append(np.asarray(m.vertices, dtype=np.float64))
        faces_list.append(np.asarray(m.faces, dtype=np.int64) + offset)
        offset += len(m.vertices)
    return np.concatenate(vertices_list), np.concatenate(faces_list)


# ----------------------------------------------------------------------------------------
# geometry helpers
# ----------------------------------------------------------------------------------------


def _face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]  # (f, 3, 3)
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def _edge_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges (e, 2) sorted and how many faces use each."""
    if len(faces) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
    nv = int(faces.max()) + 1
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    keys = np.minimum(e[:, 0], e[:, 1]) * nv + np.maximum(e[:, 0], e[:, 1])  # (3f,) int64
    uniq, counts = np.unique(keys, return_counts=True)
    return np.column_stack([uniq // nv, uniq % nv]), counts


def _winding_consistent(faces: np.ndarray) -> bool:
    """True when no directed edge occurs twice (neighbours run their shared edge oppositely)."""
    nv = int(faces.max()) + 1
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    keys = np.sort(e[:, 0] * nv + e[:, 1])
    return bool(np.all(keys[1:] != keys[:-1]))


def _unique_face_index(faces: np.ndarray) -> np.ndarray:
    """Sorted indices of the first occurrence of each face (as a vertex set)."""
    if len(faces) == 0:
        return np.zeros(0, dtype=np.int64)
    s = np.sort(faces, axis=1)
    order = np.lexsort((s[:, 2], s[:, 1], s[:, 0]))
    s = s[order]
    new = np.ones(len(s), dtype=bool)
    new[1:] = np.any(s[1:] != s[:-1], axis=1)
    # first occurrence in file order within each group: lexsort is stable
    return np.sort(order[new])


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Closed loops of boundary edges (edges used by exactly one face).

    Parameters
    ----------
    faces : (f, 3) int
        Consistently wound faces.

    Returns
    -------
    list of (n_i,) int64
        Vertex indices of each loop, in the direction of the boundary faces' own edges
        (so a filling face must run the other way).  Deterministic order.
    """
    if len(faces) == 0:
        return []
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)  # (3f, 2)
    edges, counts = _edge_counts(faces)
    single = edges[counts == 1]
    if len(single) == 0:
        return []
    nv = int(faces.max()) + 1
    single_key = np.sort(single[:, 0] * nv + single[:, 1])
    und_key = np.minimum(directed[:, 0], directed[:, 1]) * nv + np.maximum(directed[:, 0], directed[:, 1])
    is_boundary = np.isin(und_key, single_key)
    half = directed[is_boundary]  # (b, 2) directed as in their face
    order = np.lexsort((half[:, 1], half[:, 0]))
    half = half[order]
    starts = half[:, 0]
    used = np.zeros(len(half), dtype=bool)
    # outgoing half-edges per vertex: searchsorted on sorted starts
    loops: list[np.ndarray] = []
    for first in range(len(half)):
        if used[first]:
            continue
        loop = [int(half[first, 0])]
        used[first] = True
        cur = int(half[first, 1])
        origin = loop[0]
        while cur != origin:
            loop.append(cur)
            lo, hi = np.searchsorted(starts, [cur, cur + 1])
            nxt = -1
            for k in range(lo, hi):
                if not used[k]:
                    nxt = k
                    break
            if nxt < 0:  # dead end: not a loop (non-manifold boundary); keep what we have
                break
            used[nxt] = True
            cur = int(half[nxt, 1])
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def _earclip(points2: np.ndarray) -> np.ndarray | None:
    """Ear-clip a simple counter-clockwise polygon; (n-2, 3) local indices or None."""
    n = len(points2)
    idx = list(range(n))
    tris: list[tuple[int, int, int]] = []
    scale = float(np.ptp(points2, axis=0).max()) or 1.0
    eps = 1e-12 * scale * scale
    start = 0
    while len(idx) > 3:
        m = len(idx)
        pts = points2[idx]
        prev = np.roll(pts, 1, axis=0)
        nxt = np.roll(pts, -1, axis=0)
        cross = (pts[:, 0] - prev[:, 0]) * (nxt[:, 1] - pts[:, 1]) - (pts[:, 1] - prev[:, 1]) * (nxt[:, 0] - pts[:, 0])
        found = False
        for step in range(m):
            i = (start + step) % m
            if cross[i] <= eps:
                continue
            a, b, c = prev[i], pts[i], nxt[i]
            others = np.ones(m, dtype=bool)
            others[[(i - 1) % m, i, (i + 1) % m]] = False
            q = pts[others]
            # q inside or on triangle abc (counter-clockwise)
            d1 = (b[0] - a[0]) * (q[:, 1] - a[1]) - (b[1] - a[1]) * (q[:, 0] - a[0])
            d2 = (c[0] - b[0]) * (q[:, 1] - b[1]) - (c[1] - b[1]) * (q[:, 0] - b[0])
            d3 = (a[0] - c[0]) * (q[:, 1] - c[1]) - (a[1] - c[1]) * (q[:, 0] - c[0])
            coincident = (np.abs(q - a).max(axis=1) < 1e-12 * scale) | (np.abs(q - b).max(axis=1) < 1e-12 * scale) | (
                np.abs(q - c).max(axis=1) < 1e-12 * scale
            )
            inside = (d1 >= -eps) & (d2 >= -eps) & (d3 >= -eps) & ~coincident
            if inside.any():
                continue
            tris.append((idx[(i - 1) % m], idx[i], idx[(i + 1) % m]))
            del idx[i]
            start = i % (m - 1)
            found = True
            break
        if not found:
            return None
    tris.append((idx[0], idx[1], idx[2]))
    return np.asarray(tris, dtype=np.int64)


def fill_holes(
    vertices: np.ndarray, faces: np.ndarray, loops: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Close each boundary loop with triangles wound to match the surrounding faces.

    Each loop is projected on its best-fit plane and ear-clipped; a loop whose
    projection is not a simple polygon is closed by a fan around its centroid (one
    new vertex), which is always topologically closed.

    Parameters
    ----------
    vertices : (v, 3) float
    faces : (f, 3) int
        Consistently wound.
    loops : list of (n_i,) int
        From ``boundary_loops``.

    Returns
    -------
    vertices : (w, 3) float64
        ``vertices`` plus one centroid per fan-filled loop.
    faces : (f + a, 3) int64
        ``faces`` followed by the fill triangles.
    counts : dict
        ``earclipped`` and ``fanned`` loops, ``faces_added``.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    new_faces: list[np.ndarray] = []
    new_vertices: list[np.ndarray] = []
    nv = len(vertices)
    counts = {"earclipped": 0, "fanned": 0, "faces_added": 0}
    for loop in loops:
        poly = loop[::-1]  # fill runs against the boundary faces' edges
        n = len(poly)
        if n < 3:
            continue
        if n == 3:
            new_faces.append(poly[None, :])
            counts["earclipped"] += 1
            continue
        pts = vertices[poly]
        centre = pts.mean(axis=0)
        tri_local = None
        if n <= mesh_tol.earclip_max_vertices:
            _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
            p2 = (pts - centre) @ vt[:2].T  # (n, 2) in the best-fit plane
            signed = 0.5 * np.sum(p2[:, 0] * np.roll(p2[:, 1], -1) - np.roll(p2[:, 0], -1) * p2[:, 1])
            if signed < 0:
                p2 = p2 * np.array([1.0, -1.0])  # mirror so the polygon is counter-clockwise
            tri_local = _earclip(p2)
        if tri_local is not None:
            new_faces.append(poly[tri_local])
            counts["earclipped"] += 1
        else:
            c = nv + len(new_vertices)
            new_vertices.append(centre)
            fan = np.column_stack([poly, np.roll(poly, -1), np.full(n, c, dtype=np.int64)])
            new_faces.append(fan)
            counts["fanned"] += 1
    if not new_faces:
        return vertices, np.asarray(faces, dtype=np.int64), counts
    added = np.concatenate(new_faces).astype(np.int64)
    counts["faces_added"] = int(len(added))
    if new_vertices:
        vertices = np.concatenate([vertices, np.asarray(new_vertices)])
    return vertices, np.concatenate([np.asarray(faces, dtype=np.int64), added]), counts


def body_labels(faces: np.ndarray) -> np.ndarray:
    """Label faces by connected body (faces sharing an edge are in the same body).

    Parameters
    ----------
    faces : (f, 3) int

    Returns
    -------
    (f,) int64
        Body index of each face; bodies are numbered by their first face.
    """
    f = len(faces)
    if f == 0:
        return np.zeros(0, dtype=np.int64)
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    face_of = np.repeat(np.arange(f), 3)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    e = edges[order]
    same = np.all(e[1:] == e[:-1], axis=1)
    a = face_of[order][:-1][same]
    b = face_of[order][1:][same]
    graph = sp.coo_array((np.ones(len(a), dtype=np.int8), (a, b)), shape=(f, f))
    _, labels = connected_components(graph, directed=False)
    # renumber by first face so labels do not depend on scipy's numbering
    _, first = np.unique(labels, return_index=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    return rank[labels]


def _signed_volumes(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray, nbodies: int) -> np.ndarray:
    """(b,) signed enclosed volume of each body (mm^3), positive when wound outward."""
    origin = vertices.min(axis=0) if len(vertices) else np.zeros(3)
    tri = vertices[faces] - origin  # (f, 3, 3)
    per_face = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0
    return np.bincount(labels, weights=per_face, minlength=nbodies)


def _winding_number(point: np.ndarray, tri: np.ndarray) -> float:
    """Generalised winding number of a point w.r.t. closed triangles (f, 3, 3)."""
    a, b, c = (tri[:, k] - point for k in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    num = np.einsum("ij,ij->i", a, np.cross(b, c))
    den = la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", b, c) * la + np.einsum("ij,ij->i", c, a) * lb
    return float(np.sum(2.0 * np.arctan2(num, den)) / (4.0 * math.pi))


# ----------------------------------------------------------------------------------------
# cleaning
# ----------------------------------------------------------------------------------------


def _fix_zero_area(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, dict[str, int]]:
    """Remove zero-area faces (three distinct, collinear vertices) keeping the mesh closed.

    A zero-area face (a, b, c) whose longest edge is a-b has c on that edge; its
    neighbour across a-b, (b, a, d), is split at c into (c, a, d) and (c, d, b), which
    replace both faces: same surface, same face count, no zero-area face left.  Faces
    that cannot be treated so (no consistently wound neighbour) are dropped.
    """
    faces = faces.copy()
    removed = split = dropped = 0
    nv = len(vertices)
    for _ in range(10):
        bad = np.flatnonzero(_face_areas(vertices, faces) < tol.face_area_min)
        if len(bad) == 0:
            break
        directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        keys = directed[:, 0] * nv + directed[:, 1]
        order = np.argsort(keys, kind="stable")
        sorted_keys = keys[order]
        bad_set = set(bad.tolist())
        touched: set[int] = set()
        drop: list[int] = []
        changed = False
        for i in bad.tolist():
            if i in touched:
                continue
            tri = vertices[faces[i]]
            lengths = np.linalg.norm(tri[[1, 2, 0]] - tri, axis=1)  # edge k: v_k -> v_k+1
            k = int(np.argmax(lengths))
            a, b, c = int(faces[i, k]), int(faces[i, (k + 1) % 3]), int(faces[i, (k + 2) % 3])
            key = b * nv + a
            pos = np.searchsorted(sorted_keys, key)
            hits = []
            while pos < len(sorted_keys) and sorted_keys[pos] == key:
                hits.append(int(order[pos]) // 3)
                pos += 1
            if len(hits) != 1:
                drop.append(i)
                continue
            j = hits[0]
            if j in touched or j in bad_set:
                continue  # next pass
            d = int(next(v for v in faces[j] if v != a and v != b))
            if d == c:
                drop.extend([i, j])
                touched.update((i, j))
                continue
            faces[i] = (c, a, d)
            faces[j] = (c, d, b)
            touched.update((i, j))
            removed += 1
            split += 1
            changed = True
        if drop:
            keep = np.ones(len(faces), dtype=bool)
            keep[np.unique(drop)] = False
            dropped += int((~keep).sum())
            faces = faces[keep]
            changed = True
        if not changed:
            break
    rest = np.flatnonzero(_face_areas(vertices, faces) < tol.face_area_min)
    if len(rest):
        keep = np.ones(len(faces), dtype=bool)
        keep[rest] = False
        dropped += int(len(rest))
        faces = faces[keep]
    return faces, {
        "zero_area_faces_removed": removed + dropped,
        "zero_area_neighbours_split": split,
        "zero_area_faces_dropped": dropped,
    }


def _finish(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    source: str,
    source_format: str,
    units: str,
    scale: float,
    repair: bool,
    max_edge_mm: float | None,
    scan_distance_mm: float,
    implausible_size: str,
    warnings: list[str],
    step_info: dict[str, Any] | None,
    read_s: float,
    inch_footprint_mm: float | None = None,
) -> LoadedPart:
    """Turn parsed vertices and faces into a `LoadedPart`: the steps of ``load_part`` after reading.

    Each step is a function below, in this order; each adds its counts to ``report``
    (in the order ``load_part`` documents) and may refuse the part with a `PartError`.
    ``warnings`` is extended in place.
    """
    if implausible_size not in ("warn", "refuse"):
        raise ValueError(f"implausible_size must be 'warn' or 'refuse', got {implausible_size!r}")
    t0 = time.perf_counter()
    report: dict[str, Any] = {
        "source": source,
        "source_format": source_format,
        "units": units,
        "scale_to_mm": float(scale),
        "faces_in": int(len(faces)),
        "vertices_in": int(len(vertices)),
    }
    if step_info is not None:
        report["step"] = step_info
    _check_arrays(vertices, faces, source=source)
    vertices = vertices * scale
    vertices, faces, collapsed = _weld_and_deduplicate(vertices, faces, source=source, report=report)
    faces, winding_ok, winding_flipped = _orient_faces(vertices, faces)
    faces, flipped_faces = _remove_zero_area(vertices, faces, winding_flipped, collapsed=collapsed, report=report)
    degenerate, duplicate = report["degenerate_faces_removed"], report["duplicate_faces_removed"]
    if degenerate or duplicate:
        warnings.append(f"removed {degenerate} degenerate (zero-area) and {duplicate} duplicate faces")
    vertices, faces = _drop_unreferenced(vertices, faces, report=report)
    vertices, faces, flipped_faces = _close(
        vertices, faces, flipped_faces, source=source, repair=repair, report=report, warnings=warnings
    )
    if not winding_ok:
        raise PartError(f"part {source} cannot be wound consistently (a non-orientable surface); {_REEXPORT}")
    faces, volumes = _orient_bodies(
        vertices, faces, flipped_faces, winding_flipped, source=source, report=report, warnings=warnings
    )
    # refinement moves no vertex, so the size is known before it
    size_mm = float(np.ptp(vertices, axis=0).max())
    size_warnings = _size_warnings(size_mm, units=units, scan_distance_mm=scan_distance_mm)
    if size_warnings and implausible_size == "refuse":
        raise PartError(f"{size_warnings[0]}; or, if that size is right, set mesh.implausible_size = \"warn\"")
    if not size_warnings and inch_footprint_mm is not None:
        hint = inch_hint(np.ptp(vertices, axis=0), footprint_mm=inch_footprint_mm, scan_distance_mm=scan_distance_mm)
        if hint is not None and hint.strong and implausible_size == "refuse":
            raise PartError(f"{hint}; or, to plan it with this line as a warning, set mesh.implausible_size = \"warn\"")
        size_warnings = [str(hint)] if hint is not None else []  # a warning: planned in millimetres
    clean_s = time.perf_counter() - t0

    t1 = time.perf_counter()
    vertices, faces = _refine(vertices, faces, max_edge_mm=max_edge_mm, report=report)
    refine_s = time.perf_counter() - t1

    mesh = _describe(vertices, faces, volumes, report=report)
    warnings.extend(size_warnings)
    report["warnings"] = warnings
    report["seconds"] = {"read": round(read_s, 4), "clean": round(clean_s, 4), "refine": round(refine_s, 4)}
    return LoadedPart(mesh=mesh, report=report, content_hash=mesh_content_hash(vertices, faces))


def _check_arrays(vertices: np.ndarray, faces: np.ndarray, *, source: str) -> None:
    """Refuse arrays that are no triangle mesh: no faces, bad shapes, bad indices, NaN/inf.

    Parameters
    ----------
    vertices : (v, 3) float
    faces : (f, 3) int
    source : str
        Named in the messages.
    """
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise PartError(f"part {source} has no faces; {_REEXPORT}")
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise PartError(f"part {source}: vertices must be (v, 3), got {vertices.shape}")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise PartError(f"part {source} is corrupt: face indices outside the vertex list; {_REEXPORT}")
    finite = np.isfinite(vertices).all(axis=1)
    used = _used_vertices(faces, len(vertices))
    if not finite[used].all():
        bad = int((~finite[used]).sum())
        raise PartError(
            f"part {source} has {bad} vertices with NaN or infinite coordinates; "
            f"fix them in the mesh tool or {_REEXPORT}"
        )
    # finite but absurd (1e308): the distances of the weld and the size check would overflow
    huge = np.abs(vertices[used]).max(axis=1) > mesh_tol.coordinate_max
    if huge.any():
        biggest = float(np.abs(vertices[used]).max())
        raise PartError(
            f"part {source} is corrupt: {int(huge.sum())} vertices with coordinates as large as {biggest:.3g} "
            f"(beyond {mesh_tol.coordinate_max:.0e}, larger than any part); {_REEXPORT}"
        )


def _weld_and_deduplicate(
    vertices: np.ndarray, faces: np.ndarray, *, source: str, report: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray, int]:
    """Weld coincident vertices, drop the faces that collapsed and repeated faces.

    Parameters
    ----------
    vertices : (v, 3) float, mm
    faces : (f, 3) int

    Returns
    -------
    vertices : (w, 3) float64, mm
    faces : (g, 3) int64
        No repeated index within a face, no face twice.
    collapsed : int
        Faces dropped because two of their vertices welded into one.

    Adds ``merged_vertices``, ``duplicate_faces_removed`` to ``report``.
    """
    vertices, faces, merged = weld_vertices(vertices, faces, tol_mm=mesh_tol.merge_mm)
    collapsed = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])
    faces = faces[~collapsed]
    first = _unique_face_index(faces)
    duplicates = len(faces) - len(first)
    faces = faces[first]
    report["merged_vertices"] = int(merged)
    report["duplicate_faces_removed"] = int(duplicates)
    if len(faces) == 0:
        raise PartError(f"part {source} has no faces with a non-zero area; {_REEXPORT}")
    return vertices, faces, int(collapsed.sum())


def _orient_faces(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, bool, np.ndarray]:
    """Wind neighbouring faces consistently (before the zero-area fix: it needs the neighbour's winding).

    Returns
    -------
    faces : (f, 3) int64
        Same faces, some reversed.
    winding_ok : bool
        False for a surface no winding makes consistent (refused once it is known to be closed).
    flipped : (f,) bool
        Faces reversed here.
    """
    faces_before = faces.copy()
    winding_ok = _winding_consistent(faces)
    if not winding_ok:
        mesh = trimesh.Trimesh(vertices, faces, process=False)
        trimesh.repair.fix_winding(mesh)
        faces = np.asarray(mesh.faces, dtype=np.int64)
        winding_ok = _winding_consistent(faces)
    return faces, winding_ok, ~_same_orientation(faces_before, faces)


def _remove_zero_area(
    vertices: np.ndarray, faces: np.ndarray, flipped: np.ndarray, *, collapsed: int, report: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray | None]:
    """Remove zero-area faces keeping the surface closed (`_fix_zero_area`).

    Returns
    -------
    faces : (g, 3) int64
    flipped : (g,) bool or None
        The orientation flags of `_orient_faces`, still aligned with ``faces``; None
        when faces were dropped (the per-face count of reoriented faces is then unknown).

    Adds ``degenerate_faces_removed`` (collapsed + zero-area), ``collapsed_faces_removed``
    and `_fix_zero_area`'s counts to ``report``.
    """
    count_before = len(faces)
    faces, zero_info = _fix_zero_area(vertices, faces)
    report["degenerate_faces_removed"] = collapsed + zero_info["zero_area_faces_removed"]
    report["collapsed_faces_removed"] = collapsed
    report.update(zero_info)
    return faces, (flipped if len(faces) == count_before else None)


def _used_vertices(faces: np.ndarray, n: int) -> np.ndarray:
    """Sorted indices of the vertices some face uses (``np.unique(faces)``, by counting: faster)."""
    return np.flatnonzero(np.bincount(faces.ravel(), minlength=n))


def _drop_unreferenced(
    vertices: np.ndarray, faces: np.ndarray, *, report: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray]:
    """Keep only the vertices some face uses, in their order; adds ``unreferenced_vertices_removed``."""
    used = _used_vertices(faces, len(vertices))
    report["unreferenced_vertices_removed"] = int(len(vertices) - len(used))
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces]


def _close(
    vertices: np.ndarray,
    faces: np.ndarray,
    flipped: np.ndarray | None,
    *,
    source: str,
    repair: bool,
    report: dict[str, Any],
    warnings: list[str],
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Check that the surface is closed and manifold; fill its holes when ``repair`` asks.

    Returns
    -------
    vertices : (w, 3) float64, mm
        With the fill's new vertices (if any).
    faces : (g, 3) int64
        With the fill faces appended.
    flipped : (g,) bool or None
        Extended with False for the fill faces.

    Adds ``holes``, ``boundary_edges``, ``non_manifold_edges``, ``repair``,
    ``holes_filled``, ``fill_faces_added``, ``fill_method`` to ``report``.

    Raises
    ------
    PartError
        Non-manifold edges; boundary edges without ``repair``; a surface still open
        after the fill.
    """
    loops = boundary_loops(faces)
    _, counts = _edge_counts(faces)
    n_boundary = int((counts == 1).sum())
    n_nonmanifold = int((counts > 2).sum())
    report["holes"] = len(loops)
    report["boundary_edges"] = n_boundary
    report["non_manifold_edges"] = n_nonmanifold
    report["repair"] = bool(repair)
    report["holes_filled"] = 0
    report["fill_faces_added"] = 0
    report["fill_method"] = None
    if n_nonmanifold:
        raise PartError(
            f"part {source} has {n_nonmanifold} non-manifold edges (shared by more than two faces): "
            "bodies touching along an edge or internal walls cannot be planned; "
            "separate the bodies or remove the inner walls in the mesh tool"
        )
    if not n_boundary:
        return vertices, faces, flipped
    if not repair:
        raise PartError(
            f"mesh is not closed: {len(loops)} holes, {n_boundary} boundary edges; pass --repair to fill them"
        )
    vertices, faces, fill = fill_holes(vertices, faces, loops)
    report["holes_filled"] = fill["earclipped"] + fill["fanned"]
    report["fill_faces_added"] = fill["faces_added"]
    report["fill_method"] = {"earclip_best_fit_plane": fill["earclipped"], "centroid_fan": fill["fanned"]}
    if flipped is not None:
        flipped = np.concatenate([flipped, np.zeros(fill["faces_added"], dtype=bool)])
    _, counts = _edge_counts(faces)
    left_b = int((counts == 1).sum())
    left_nm = int((counts > 2).sum())
    if left_b or left_nm:
        left_loops = len(boundary_loops(faces))
        raise PartError(
            f"mesh is still not closed after repair: {left_loops} holes, {left_b} boundary edges, "
            f"{left_nm} non-manifold edges remain; close the mesh in a mesh tool"
        )
    warnings.append(f"filled {report['holes_filled']} holes with {fill['faces_added']} faces (--repair)")
    return vertices, faces, flipped


def _orient_bodies(
    vertices: np.ndarray,
    faces: np.ndarray,
    flipped: np.ndarray | None,
    winding_flipped: np.ndarray,
    *,
    source: str,
    report: dict[str, Any],
    warnings: list[str],
) -> tuple[np.ndarray, np.ndarray]:
    """Turn every body outward (a cavity inward), refuse flat bodies, count what was reoriented.

    ``flipped`` is the per-face record of reversals so far (None when faces were
    dropped since `_orient_faces`); ``winding_flipped`` is `_orient_faces`' own, used
    for an estimate of the inconsistent faces when ``flipped`` is None.

    Returns
    -------
    faces : (f, 3) int64
        Inside-out bodies reversed.
    volumes : (b,) float64, mm^3
        Signed volume of each body after the turn (cavities negative).

    Adds ``bodies``, ``bodies_flipped``, ``faces_reoriented`` (None when unknown),
    ``inconsistent_faces_fixed`` to ``report``.

    Raises
    ------
    PartError
        A body of zero volume (a flat or double-sided surface).
    """
    labels = body_labels(faces)
    nb = int(labels.max()) + 1
    volumes = _signed_volumes(vertices, faces, labels, nb)
    desired = np.ones(nb)
    if nb > 1:
        desired = _nesting_signs(vertices, faces, labels, nb)
    flip_body = np.sign(volumes) != desired
    flip_body &= volumes != 0
    if flip_body.any():
        flip_face = flip_body[labels]
        faces = faces.copy()
        faces[flip_face] = faces[flip_face][:, ::-1]
        volumes = np.where(flip_body, -volumes, volumes)
        if flipped is not None:
            flipped = flipped ^ flip_face
    for bi in range(nb):
        fb = faces[labels == bi]
        ext = np.ptp(vertices[fb.ravel()], axis=0)  # the extent of the vertices the body uses
        box = float(np.prod(ext))
        if abs(volumes[bi]) <= mesh_tol.volume_rel_min * box or box == 0.0:
            which = "part" if nb == 1 else f"body {bi} of {nb} ({len(fb)} faces)"
            raise PartError(f"{which} of {source} has zero volume: a flat or double-sided surface, not a solid")
    report["bodies"] = nb
    report["bodies_flipped"] = int(flip_body.sum())
    if flipped is not None:
        per_body = np.bincount(labels, weights=flipped.astype(float), minlength=nb)
        sizes = np.bincount(labels, minlength=nb)
        report["faces_reoriented"] = int(flipped.sum())
        report["inconsistent_faces_fixed"] = int(np.minimum(per_body, sizes - per_body).sum())
    else:
        report["faces_reoriented"] = None
        report["inconsistent_faces_fixed"] = int(min(winding_flipped.sum(), (~winding_flipped).sum()))
    if report["inconsistent_faces_fixed"]:
        warnings.append(f"re-wound {report['inconsistent_faces_fixed']} faces with inconsistent normals")
    if report["bodies_flipped"]:
        warnings.append(f"turned {report['bodies_flipped']} inside-out bodies outward")
    return faces, volumes


def _refine(
    vertices: np.ndarray, faces: np.ndarray, *, max_edge_mm: float | None, report: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray]:
    """Refine the faces until no edge is longer than ``max_edge_mm`` (None: unchanged); adds ``refinement``."""
    report["refinement"] = None
    if max_edge_mm is None:
        return vertices, faces
    from viewplan.geometry.refine import refine_mesh

    refined, info = refine_mesh(trimesh.Trimesh(vertices, faces, process=False), max_edge_mm=max_edge_mm)
    report["refinement"] = info
    return np.asarray(refined.vertices, dtype=np.float64), np.asarray(refined.faces, dtype=np.int64)


def _describe(
    vertices: np.ndarray, faces: np.ndarray, volumes: np.ndarray, *, report: dict[str, Any]
) -> trimesh.Trimesh:
    """The final mesh and its figures: counts, area, volume, extents, bounds, edge lengths (added to ``report``)."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    extents = np.ptp(vertices, axis=0)
    edge_len = np.linalg.norm(np.diff(vertices[faces[:, [0, 1, 2, 0]]], axis=1), axis=2)
    report["faces_out"] = int(len(faces))
    report["vertices_out"] = int(len(vertices))
    report["area_mm2"] = float(mesh.area)
    report["volume_mm3"] = float(volumes.sum())
    report["extents_mm"] = [float(x) for x in extents]
    report["bounds_mm"] = [[float(x) for x in row] for row in (vertices.min(axis=0), vertices.max(axis=0))]
    report["max_edge_mm"] = float(edge_len.max())
    report["mean_edge_mm"] = float(edge_len.mean())
    return mesh


def _same_orientation(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """(f,) True where two windings of the same faces run the same way round."""
    rolled = [np.roll(after, -k, axis=1) for k in range(3)]
    return np.any([np.all(before == r, axis=1) for r in rolled], axis=0)


def _nesting_signs(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray, nb: int) -> np.ndarray:
    """(b,) +1 for a body inside an even number of others (a solid), -1 for a cavity."""
    lo = np.full((nb, 3), np.inf)
    hi = np.full((nb, 3), -np.inf)
    fv = vertices[faces]  # (f, 3, 3)
    np.minimum.at(lo, labels, fv.min(axis=1))
    np.maximum.at(hi, labels, fv.max(axis=1))
    first_face = np.unique(labels, return_index=True)[1]
    depth = np.zeros(nb, dtype=np.int64)
    for i in range(nb):
        probe = vertices[faces[first_face[i], 0]]
        for j in range(nb):
            if i == j or np.any(lo[i] < lo[j]) or np.any(hi[i] > hi[j]):
                continue
            if abs(_winding_number(probe, fv[labels == j])) > 0.5:
                depth[i] += 1
    return np.where(depth % 2 == 0, 1.0, -1.0)


def _size_warnings(size_mm: float, *, units: str, scan_distance_mm: float) -> list[str]:
    """Warn when the part's size does not fit a camera at ``scan_distance_mm``."""
    lo = mesh_tol.size_min_rel * scan_distance_mm
    hi = mesh_tol.size_max_rel * scan_distance_mm
    if lo <= size_mm <= hi or size_mm <= 0:
        return []
    in_file_units = size_mm / UNIT_TO_MM[units]
    target = math.sqrt(lo * hi)
    options = []
    for u, factor in UNIT_TO_MM.items():
        s = in_file_units * factor
        if u != units and lo <= s <= hi:
            options.append((abs(math.log(s / target)), u, s))
    kind = "small" if size_mm < lo else "large"
    msg = f"part is {size_mm:.3g} mm across, implausibly {kind} for a {scan_distance_mm:g} mm scanning distance"
    if options:
        options.sort()
        _, u, s = options[0]
        msg += f": a file in {UNIT_NAMES[u]}? use --units {u} (it would be {s:.3g} mm across)"
        if len(options) > 1:
            alt = ", ".join(f"--units {o[1]} ({o[2]:.3g} mm)" for o in options[1:])
            msg += f"; or {alt}"
    else:
        msg += f": check the file's units (read as {UNIT_NAMES[units]})"
    return [msg]
