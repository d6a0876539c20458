"""STEP import: a round trip on solids the test writes itself, and the shared NIST files.

No registry package light enough for the test set writes STEP (cascadio only reads;
gmsh writes it, but its wheel is 40 MB for this one fixture; build123d/OCP is heavier
still), so
``polyhedron_step`` below writes a faceted B-rep (AP214, MANIFOLD_SOLID_BREP with
planar ADVANCED_FACEs) of any polyhedron by hand: a box, and an L-shaped prism whose
faces are non-convex polygons, in millimetres and in inches.  cascadio's GLB holds
float32 metres, so the round trip holds to about 1e-6 relative.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from viewplan.geometry.mesh import PartError, load_mesh_bytes, load_part
from viewplan.geometry.step import read_step, step_length_unit


def _real(x: float) -> str:
    """A STEP REAL literal (always with a decimal point)."""
    s = f"{float(x):.15G}"
    if "E" in s:
        mant, exp = s.split("E")
        return (mant if "." in mant else mant + ".") + "E" + exp
    return s if "." in s else s + "."


def polyhedron_step(vertices: np.ndarray, polygons: list[list[int]], *, unit: str = "mm", name: str = "part") -> str:
    """STEP AP214 text of a closed polyhedron (polygons counter-clockwise seen from outside)."""
    vertices = np.asarray(vertices, dtype=float)
    lines: list[str] = []

    def add(entity: str) -> str:
        lines.append(f"#{len(lines) + 1}={entity};")
        return f"#{len(lines)}"

    def point(p: np.ndarray) -> str:
        return add(f"CARTESIAN_POINT('',({','.join(_real(c) for c in p)}))")

    def direction(d: np.ndarray) -> str:
        d = d / np.linalg.norm(d)
        return add(f"DIRECTION('',({','.join(_real(c) for c in d)}))")

    mm = add("( LENGTH_UNIT() NAMED_UNIT(*) SI_UNIT(.MILLI.,.METRE.) )")
    if unit == "mm":
        length_unit = mm
    elif unit == "in":
        measure = add(f"LENGTH_MEASURE_WITH_UNIT(LENGTH_MEASURE(25.4),{mm})")
        dims = add("DIMENSIONAL_EXPONENTS(1.,0.,0.,0.,0.,0.,0.)")
        length_unit = add(f"( CONVERSION_BASED_UNIT('INCH',{measure}) LENGTH_UNIT() NAMED_UNIT({dims}) )")
    else:
        raise ValueError(unit)
    angle_unit = add("( NAMED_UNIT(*) PLANE_ANGLE_UNIT() SI_UNIT($,.RADIAN.) )")
    solid_unit = add("( NAMED_UNIT(*) SI_UNIT($,.STERADIAN.) SOLID_ANGLE_UNIT() )")
    uncertainty = add(
        f"UNCERTAINTY_MEASURE_WITH_UNIT(LENGTH_MEASURE(1.E-07),{length_unit},'distance_accuracy_value','confusion accuracy')"
    )
    context = add(
        f"( GEOMETRIC_REPRESENTATION_CONTEXT(3) GLOBAL_UNCERTAINTY_ASSIGNED_CONTEXT(({uncertainty})) "
        f"GLOBAL_UNIT_ASSIGNED_CONTEXT(({length_unit},{angle_unit},{solid_unit})) REPRESENTATION_CONTEXT('3D','') )"
    )
    vertex_points = [add(f"VERTEX_POINT('',{point(p)})") for p in vertices]
    edge_curves: dict[tuple[int, int], str] = {}
    for poly in polygons:
        for a, b in zip(poly, poly[1:] + poly[:1], strict=True):
            key = (min(a, b), max(a, b))
            if key in edge_curves:
                continue
            i, j = key
            d = vertices[j] - vertices[i]
            vec = add(f"VECTOR('',{direction(d)},{_real(np.linalg.norm(d))})")
            line = add(f"LINE('',{point(vertices[i])},{vec})")
            edge_curves[key] = add(f"EDGE_CURVE('',{vertex_points[i]},{vertex_points[j]},{line},.T.)")
    faces = []
    for poly in polygons:
        oriented = []
        for a, b in zip(poly, poly[1:] + poly[:1], strict=True):
            sense = ".T." if a < b else ".F."
            oriented.append(add(f"ORIENTED_EDGE('',*,*,{edge_curves[(min(a, b), max(a, b))]},{sense})"))
        loop = add(f"EDGE_LOOP('',({','.join(oriented)}))")
        bound = add(f"FACE_OUTER_BOUND('',{loop},.T.)")
        pts = vertices[poly]
        normal = np.zeros(3)  # Newell's normal of the polygon
        for p, q in zip(pts, np.roll(pts, -1, axis=0), strict=True):
            normal += np.cross(p, q)
        x_dir = pts[1] - pts[0]
        x_dir -= normal * (x_dir @ normal) / (normal @ normal)
        axis = add(f"AXIS2_PLACEMENT_3D('',{point(pts[0])},{direction(normal)},{direction(x_dir)})")
        plane = add(f"PLANE('',{axis})")
        faces.append(add(f"ADVANCED_FACE('',({bound}),{plane},.T.)"))
    shell = add(f"CLOSED_SHELL('',({','.join(faces)}))")
    brep = add(f"MANIFOLD_SOLID_BREP('{name}',{shell})")
    origin = add(
        f"AXIS2_PLACEMENT_3D('',{point(np.zeros(3))},{direction(np.array([0.0, 0, 1]))},{direction(np.array([1.0, 0, 0]))})"
    )
    rep = add(f"ADVANCED_BREP_SHAPE_REPRESENTATION('{name}',({origin},{brep}),{context})")
    app = add("APPLICATION_CONTEXT('core data for automotive mechanical design processes')")
    add(f"APPLICATION_PROTOCOL_DEFINITION('international standard','automotive_design',2000,{app})")
    pctx = add(f"PRODUCT_CONTEXT('',{app},'mechanical')")
    product = add(f"PRODUCT('{name}','{name}','',({pctx}))")
    formation = add(f"PRODUCT_DEFINITION_FORMATION('','',{product})")
    dctx = add(f"PRODUCT_DEFINITION_CONTEXT('part definition',{app},'design')")
    definition = add(f"PRODUCT_DEFINITION('design','',{formation},{dctx})")
    shape = add(f"PRODUCT_DEFINITION_SHAPE('','',{definition})")
    add(f"SHAPE_DEFINITION_REPRESENTATION({shape},{rep})")
    header = (
        "ISO-10303-21;\nHEADER;\nFILE_DESCRIPTION(('viewplan test solid'),'2;1');\n"
        f"FILE_NAME('{name}.step','2024-01-01T00:00:00',(''),(''),'viewplan tests','','');\n"
        "FILE_SCHEMA(('AUTOMOTIVE_DESIGN { 1 0 10303 214 1 1 1 1 }'));\nENDSEC;\nDATA;\n"
    )
    return header + "\n".join(lines) + "\nENDSEC;\nEND-ISO-10303-21;\n"


def box_step(dx: float, dy: float, dz: float, *, unit: str = "mm") -> str:
    v = np.array([[x, y, z] for z in (0, dz) for y in (0, dy) for x in (0, dx)], dtype=float)
    # vertex k = x + 2 y + 4 z (bits); polygons counter-clockwise from outside
    polys = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    return polyhedron_step(v, polys, unit=unit, name="box")


def l_prism_step() -> tuple[str, float, float]:
    """An L-shaped prism (non-convex end faces): STEP text, area, volume."""
    outline = np.array([[0, 0], [30, 0], [30, 10], [10, 10], [10, 25], [0, 25]], dtype=float)  # CCW
    h = 8.0
    n = len(outline)
    v = np.vstack([np.column_stack([outline, np.zeros(n)]), np.column_stack([outline, np.full(n, h)])])
    bottom = list(range(n))[::-1]
    top = list(range(n, 2 * n))
    sides = [[i, (i + 1) % n, n + (i + 1) % n, n + i] for i in range(n)]
    section = 30 * 10 + 10 * 15
    perimeter = float(np.sum(np.linalg.norm(np.roll(outline, -1, axis=0) - outline, axis=1)))
    return polyhedron_step(v, [bottom, top, *sides], name="lprism"), 2 * section + perimeter * h, section * h


# ---------------------------------------------------------------------------------------
# round trip on the test's own solids
# ---------------------------------------------------------------------------------------


def test_box_round_trip_in_mm(tmp_path):
    path = tmp_path / "box.step"
    path.write_text(box_step(10.0, 20.0, 30.0))
    part = load_part(path)
    m = part.mesh
    assert m.is_watertight and m.is_winding_consistent
    assert np.allclose(m.extents, [10, 20, 30], atol=1e-4)
    assert m.area == pytest.approx(2 * (200 + 300 + 600), rel=1e-6)
    assert m.volume == pytest.approx(6000.0, rel=1e-6)
    assert part.report["source_format"] == "step"
    step = part.report["step"]
    assert step["declared_length_unit"] == "millimetre"
    assert step["linear_tol_mm"] == 0.05 and step["angular_tol_deg"] == 5.0
    assert step["solids"] == 1 and step["dropped_open_shells"] == []
    json.dumps(part.report)


def test_box_in_inches_comes_out_in_mm(tmp_path):
    path = tmp_path / "box_in.stp"
    path.write_text(box_step(1.0, 2.0, 3.0, unit="in"))
    part = load_part(path, units="in")  # --units is ignored for STEP, with a warning
    assert part.report["step"]["declared_length_unit"] == "inch"
    assert np.allclose(part.mesh.extents, [25.4, 50.8, 76.2], atol=1e-4)
    assert part.mesh.volume == pytest.approx(6 * 25.4**3, rel=1e-6)
    assert any("ignored" in w and "STEP" in w for w in part.report["warnings"])


def test_non_convex_faces_round_trip(tmp_path):
    text, area, volume = l_prism_step()
    path = tmp_path / "l.step"
    path.write_text(text)
    part = load_part(path)
    assert part.mesh.is_watertight
    assert part.mesh.area == pytest.approx(area, rel=1e-6)
    assert part.mesh.volume == pytest.approx(volume, rel=1e-6)


def test_step_from_bytes_and_tolerances_recorded():
    part = load_mesh_bytes(box_step(5, 5, 5).encode(), file_type="stp", step_linear_tol_mm=0.2, step_angular_tol_deg=10.0)
    assert part.mesh.volume == pytest.approx(125.0, rel=1e-6)
    assert part.report["step"]["linear_tol_mm"] == 0.2
    assert part.report["step"]["angular_tol_deg"] == 10.0
    assert part.report["step"]["weld_tol_mm"] == pytest.approx(0.002)


def test_step_then_refinement(tmp_path):
    path = tmp_path / "box.step"
    path.write_text(box_step(10.0, 20.0, 30.0))
    part = load_part(path, max_edge_mm=2.0)
    assert part.mesh.is_watertight
    assert part.report["refinement"]["max_edge_after_mm"] <= 2.0
    assert part.mesh.volume == pytest.approx(6000.0, rel=1e-6)


def test_length_unit_parsing():
    assert step_length_unit(box_step(1, 1, 1)) == "millimetre"
    assert step_length_unit(box_step(1, 1, 1, unit="in")) == "inch"
    assert step_length_unit("ISO-10303-21; nothing here") == "unknown"


@pytest.mark.parametrize(
    "content, words",
    [
        (b"this is not a STEP file at all\n" * 20, "not a STEP file"),
        (b"ISO-10303-21;\nHEADER;\nENDSEC;\nDATA;\n#1=GARBAGE((;\nENDSEC;\nEND-ISO-10303-21;\n", "STEP"),
    ],
)
def test_corrupt_step_is_refused(tmp_path, content, words):
    path = tmp_path / "bad.step"
    path.write_bytes(content)
    with pytest.raises(PartError, match=words):
        load_part(path)


def test_bad_tolerances_are_refused(tmp_path):
    path = tmp_path / "box.step"
    path.write_text(box_step(1, 1, 1))
    with pytest.raises(PartError, match="linear tolerance"):
        read_step(path, linear_tol_mm=0.0)
    with pytest.raises(PartError, match="angular tolerance"):
        read_step(path, angular_tol_deg=95.0)


# ---------------------------------------------------------------------------------------
# the shared NIST STEP files against their tessellated STLs
# ---------------------------------------------------------------------------------------

NIST = [
    ("nist_ctc_01_asme1_rd.stp", "nist_ctc01_plate.stl"),
    ("nist_ctc_03_asme1_rc.stp", "nist_ctc03_bracket.stl"),
    ("nist_ctc_05_asme1_rd.stp", "nist_ctc05_flange.stl"),
    ("nist_ftc_06_asme1_rd.stp", "nist_ftc06_block.stl"),
]


@pytest.mark.shared
@pytest.mark.parametrize("step_name, stl_name", NIST)
def test_nist_step_matches_its_stl(shared_parts, step_name, stl_name):
    part = load_part(shared_parts / "step" / step_name)
    ref = load_part(shared_parts / stl_name)
    assert part.mesh.is_watertight and part.mesh.is_winding_consistent
    assert part.report["bodies"] == 1
    assert part.mesh.area == pytest.approx(ref.mesh.area, rel=0.01)
    assert part.mesh.volume == pytest.approx(ref.mesh.volume, rel=0.01)
    assert np.allclose(part.mesh.extents, ref.mesh.extents, rtol=0.01, atol=0.5)
    if step_name.startswith("nist_ctc_05"):  # a loose 2-face sheet beside the solid
        dropped = part.report["step"]["dropped_open_shells"]
        assert len(dropped) == 1 and dropped[0]["faces"] == 2
        assert any("dropped open surface" in w for w in part.report["warnings"])
    else:
        assert part.report["step"]["dropped_open_shells"] == []


@pytest.mark.shared
def test_nist_tolerances_pass_through(shared_parts):
    path = shared_parts / "step" / "nist_ctc_01_asme1_rd.stp"
    coarse = load_part(path, step_linear_tol_mm=1.0, step_angular_tol_deg=30.0)
    fine = load_part(path, step_linear_tol_mm=0.05, step_angular_tol_deg=5.0)
    assert coarse.report["faces_out"] < fine.report["faces_out"]
    assert coarse.report["step"]["linear_tol_mm"] == 1.0
    assert coarse.mesh.is_watertight and fine.mesh.is_watertight
