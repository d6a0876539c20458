"""Mesh input: every bad input refused by name, every repair counted, on analytic shapes."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import trimesh

import viewplan.geometry.mesh as vmesh
from viewplan.geometry.mesh import PartError, boundary_loops, load_mesh_bytes, load_part, mesh_content_hash, prepare_part


def box(size=(10.0, 10.0, 10.0), origin=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=size)
    m.apply_translation(np.asarray(origin) + np.asarray(size) / 2.0)
    return trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.faces), process=False)


def stl_bytes(mesh: trimesh.Trimesh) -> bytes:
    return mesh.export(file_type="stl")


def write(tmp_path, name, data):
    path = tmp_path / name
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    return path


# ---------------------------------------------------------------------------------------
# refusals
# ---------------------------------------------------------------------------------------


def test_missing_file(tmp_path):
    with pytest.raises(PartError, match="not found"):
        load_part(tmp_path / "nope.stl")


def test_empty_file(tmp_path):
    with pytest.raises(PartError, match="empty"):
        load_part(write(tmp_path, "empty.stl", b""))


@pytest.mark.parametrize(
    "name, data",
    [
        ("garbage.stl", bytes(range(256)) * 7),
        ("garbage.ply", b"\x00\x01not a ply at all" * 20),
        ("truncated.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 100\nproperty float x\n"),
        ("garbage.obj", b"hello world\nthis is text\n"),
    ],
)
def test_corrupt_file(tmp_path, name, data):
    with pytest.raises(PartError, match="corrupt|no faces"):
        load_part(write(tmp_path, name, data))


def test_point_cloud_has_no_faces(tmp_path):
    ply = (
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n0 0 0\n1 0 0\n0 1 0\n"
    )
    with pytest.raises(PartError, match="no faces"):
        load_part(write(tmp_path, "cloud.ply", ply))


def test_nan_coordinates(tmp_path):
    obj = "v 0 0 0\nv 1 0 0\nv 0 nan 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    with pytest.raises(PartError, match="NaN or infinite"):
        load_part(write(tmp_path, "nan.obj", obj))


def test_unknown_units(tmp_path):
    with pytest.raises(PartError, match="unknown units 'ft'"):
        load_part(write(tmp_path, "b.stl", stl_bytes(box())), units="ft")


def _open_box(drop: list[int]) -> trimesh.Trimesh:
    m = box()
    keep = np.setdiff1d(np.arange(len(m.faces)), drop)
    return trimesh.Trimesh(m.vertices, m.faces[keep], process=False)


def test_open_mesh_refused_with_holes_and_boundary_edges(tmp_path):
    m = box()
    # the two triangles of one side: find them by their normal
    side = np.flatnonzero(m.face_normals[:, 2] > 0.5)
    top = np.flatnonzero(m.face_normals[:, 2] < -0.5)
    path = write(tmp_path, "open.stl", stl_bytes(_open_box([*side, top[0]])))
    with pytest.raises(PartError, match=r"mesh is not closed: 2 holes, 7 boundary edges; pass --repair"):
        load_part(path)


def test_open_mesh_repaired(tmp_path):
    m = box()
    side = np.flatnonzero(m.face_normals[:, 2] > 0.5)
    part = load_part(write(tmp_path, "open.stl", stl_bytes(_open_box(list(side)))), repair=True)
    assert part.mesh.is_watertight and part.mesh.is_winding_consistent
    assert part.mesh.volume == pytest.approx(1000.0)
    assert part.mesh.area == pytest.approx(600.0)
    r = part.report
    assert (r["holes"], r["boundary_edges"], r["holes_filled"], r["fill_faces_added"]) == (1, 4, 1, 2)


@pytest.mark.parametrize("force_fan", [False, True])
def test_repair_fills_a_large_hole(monkeypatch, force_fan):
    # a sphere with a cap cut off leaves one big, nearly planar boundary loop
    if force_fan:  # loops longer than this are fanned around their centroid
        monkeypatch.setattr(vmesh, "mesh_tol", dataclasses.replace(vmesh.mesh_tol, earclip_max_vertices=0))
    s = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    keep = s.triangles_center[:, 2] < 6.0
    m = trimesh.Trimesh(s.vertices, s.faces[keep], process=False)
    part = prepare_part(m, repair=True)
    assert part.mesh.is_watertight and part.mesh.is_winding_consistent
    assert part.report["holes"] == 1 and part.report["holes_filled"] == 1
    method = part.report["fill_method"]
    expected = {"earclip_best_fit_plane": 0, "centroid_fan": 1} if force_fan else {"earclip_best_fit_plane": 1, "centroid_fan": 0}
    assert method == expected
    assert part.mesh.volume > 0.9 * trimesh.Trimesh(s.vertices, s.faces).volume


def test_still_open_after_repair_is_refused(monkeypatch):
    monkeypatch.setattr(vmesh, "fill_holes", lambda v, f, loops: (v, f, {"earclipped": 0, "fanned": 0, "faces_added": 0}))
    with pytest.raises(PartError, match="still not closed after repair: 1 holes, 3 boundary edges"):
        prepare_part(_open_box([0]), repair=True)


def test_zero_volume_refused():
    # a closed tetrahedron whose four vertices lie in one plane
    v = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [2, 2, 0]], dtype=float)
    f = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]])
    with pytest.raises(PartError, match="zero volume"):
        prepare_part(trimesh.Trimesh(v, f, process=False))


def test_non_manifold_edge_refused():
    a = box()
    b = box(origin=(10.0, 10.0, 0.0))  # shares one edge with a
    m = trimesh.util.concatenate([a, b])
    with pytest.raises(PartError, match="non-manifold edges"):
        prepare_part(m)


# ---------------------------------------------------------------------------------------
# units and size warnings
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("units, factor", [("mm", 1.0), ("cm", 10.0), ("m", 1000.0), ("in", 25.4)])
def test_units_scale_to_mm(tmp_path, units, factor):
    size = {"mm": 50.0, "cm": 5.0, "m": 0.05, "in": 2.0}[units]
    part = load_part(write(tmp_path, "b.stl", stl_bytes(box((size,) * 3))), units=units)
    assert np.allclose(part.mesh.extents, size * factor)
    assert part.report["scale_to_mm"] == factor
    assert part.report["warnings"] == []


def test_part_in_metres_read_as_mm_warns_naming_metres(tmp_path):
    part = load_part(write(tmp_path, "b.stl", stl_bytes(box((0.156, 0.12, 0.15)))))
    (w,) = part.report["warnings"]
    assert "0.156 mm across" in w and "metres" in w and "--units m" in w


def test_huge_part_warns(tmp_path):
    part = load_part(write(tmp_path, "b.stl", stl_bytes(box((100.0, 50.0, 20.0)))), units="m")
    (w,) = part.report["warnings"]
    assert "implausibly large" in w and "--units mm" in w


# ---------------------------------------------------------------------------------------
# cleaning, counted
# ---------------------------------------------------------------------------------------


def test_stl_vertices_are_merged_and_counted(tmp_path):
    part = load_part(write(tmp_path, "b.stl", stl_bytes(box())))
    assert part.report["vertices_in"] == 36 and part.report["merged_vertices"] == 28
    assert part.report["vertices_out"] == 8 and part.mesh.is_watertight


def test_collapsed_and_duplicate_faces_removed():
    m = box()
    faces = np.vstack([m.faces, [[0, 0, 1]], m.faces[:2], m.faces[3][::-1]])
    part = prepare_part(trimesh.Trimesh(m.vertices, faces, process=False))
    r = part.report
    assert r["collapsed_faces_removed"] == 1 and r["degenerate_faces_removed"] == 1
    assert r["duplicate_faces_removed"] == 3
    assert r["faces_out"] == 12 and part.mesh.is_watertight


def test_zero_area_face_removed_and_mesh_stays_closed():
    """A needle face on edge a-b (vertex m at its middle) is removed by splitting its neighbour."""
    m = box()
    v = np.vstack([m.vertices, np.zeros((1, 3))])
    faces = m.faces.tolist()
    # an edge a->b used by face i1; its twin b->a by face i2 = (b, a, d)
    i1 = 0
    a, b, _ = faces[i1]
    i2 = next(i for i, f in enumerate(faces) if any((f[k], f[(k + 1) % 3]) == (b, a) for k in range(3)))
    f2 = faces[i2]
    k = next(k for k in range(3) if (f2[k], f2[(k + 1) % 3]) == (b, a))
    d = f2[(k + 2) % 3]
    mid = len(v) - 1
    v[mid] = 0.5 * (v[a] + v[b])
    faces[i2] = [mid, a, d]
    faces.append([b, mid, d])
    faces.append([b, a, mid])  # zero area: three distinct collinear vertices
    mesh = trimesh.Trimesh(v, np.asarray(faces), process=False)
    assert mesh.is_watertight and (mesh.area_faces < 1e-12).sum() == 1
    part = prepare_part(mesh)
    r = part.report
    assert r["zero_area_faces_removed"] == 1 and r["degenerate_faces_removed"] == 1
    assert part.mesh.is_watertight and part.mesh.is_winding_consistent
    assert (part.mesh.area_faces < 1e-12).sum() == 0
    assert part.mesh.volume == pytest.approx(1000.0) and part.mesh.area == pytest.approx(600.0)


def test_inconsistent_normals_fixed_and_counted():
    m = box()
    faces = m.faces.copy()
    faces[[1, 4, 7]] = faces[[1, 4, 7]][:, ::-1]
    part = prepare_part(trimesh.Trimesh(m.vertices, faces, process=False))
    assert part.report["inconsistent_faces_fixed"] == 3
    assert part.report["bodies_flipped"] == 0
    assert part.mesh.is_winding_consistent and part.mesh.volume == pytest.approx(1000.0)


def test_inside_out_body_flipped():
    m = box()
    part = prepare_part(trimesh.Trimesh(m.vertices, m.faces[:, ::-1], process=False))
    assert part.report["bodies_flipped"] == 1 and part.report["inconsistent_faces_fixed"] == 0
    assert part.report["faces_reoriented"] == 12
    assert part.mesh.volume == pytest.approx(1000.0)


def test_several_bodies_each_outward(tmp_path):
    a = box()
    b = box(origin=(20.0, 0.0, 0.0))
    b = trimesh.Trimesh(b.vertices, b.faces[:, ::-1], process=False)  # inside out
    scene = trimesh.Scene([a, b])
    part = load_mesh_bytes(scene.export(file_type="glb"), file_type="glb")
    assert part.report["bodies"] == 2 and part.report["bodies_flipped"] == 1
    assert part.mesh.volume == pytest.approx(2000.0)


def test_cavity_stays_inward():
    outer = box((20.0, 20.0, 20.0))
    inner = box((10.0, 10.0, 10.0), origin=(5.0, 5.0, 5.0))  # wound outward: must become a cavity
    part = prepare_part(trimesh.util.concatenate([outer, inner]))
    assert part.report["bodies"] == 2 and part.report["bodies_flipped"] == 1
    assert part.report["volume_mm3"] == pytest.approx(8000.0 - 1000.0)


def test_report_is_json_and_loading_is_deterministic(tmp_path):
    s = trimesh.creation.icosphere(subdivisions=2, radius=15.0)
    path = write(tmp_path, "s.ply", s.export(file_type="ply"))
    one, two = load_part(path, max_edge_mm=3.0), load_part(path, max_edge_mm=3.0)
    json.dumps(one.report)
    assert one.content_hash == two.content_hash == mesh_content_hash(one.mesh.vertices, one.mesh.faces)
    assert one.mesh.vertices.tobytes() == two.mesh.vertices.tobytes()
    assert one.mesh.faces.tobytes() == two.mesh.faces.tobytes()
    assert one.report["refinement"]["max_edge_after_mm"] <= 3.0
    assert one.report["max_edge_mm"] <= 3.0


def test_boundary_loops_of_a_closed_mesh_are_empty():
    assert boundary_loops(box().faces) == []


# ---------------------------------------------------------------------------------------
# the shared reference parts
# ---------------------------------------------------------------------------------------


@pytest.mark.shared
def test_open_bunny_refused_then_repaired(shared_parts):
    path = shared_parts / "bunny_open.ply"
    with pytest.raises(PartError, match=r"mesh is not closed: 5 holes, 223 boundary edges; pass --repair"):
        load_part(path, units="m")
    part = load_part(path, units="m", repair=True)
    assert part.mesh.is_watertight and part.mesh.is_winding_consistent
    assert part.report["holes_filled"] == 5 and part.report["bodies_flipped"] == 1  # the file is wound inward
    assert part.mesh.volume > 0 and part.report["warnings"]
    json.dumps(part.report)
    # read as mm it is 0.156 mm across: the warning names metres
    as_mm = load_part(path, repair=True)
    assert any("--units m" in w for w in as_mm.report["warnings"])


@pytest.mark.shared
def test_seven_gears(shared_parts):
    part = load_part(shared_parts / "gears_7body.stl")
    assert part.report["bodies"] == 7 and part.report["bodies_flipped"] == 0
    assert part.mesh.is_watertight


@pytest.mark.shared
def test_inch_part(shared_parts):
    part = load_part(shared_parts / "featuretype_inch.stl", units="in")
    assert np.allclose(part.mesh.extents, [127.0, 63.5, 34.925], atol=1e-3)
    assert part.report["warnings"] == []


@pytest.mark.shared
def test_cast_part_loses_its_three_zero_area_faces(shared_parts):
    part = load_part(shared_parts / "cast_idgh.stl")
    assert part.report["degenerate_faces_removed"] == 3
    assert part.mesh.is_watertight and (part.mesh.area_faces < 1e-12).sum() == 0
    assert part.report["faces_out"] == part.report["faces_in"]  # their neighbours were split


@pytest.mark.shared
def test_benchmark_bunny_unchanged(shared_parts):
    part = load_part(shared_parts / "bunny_45k.ply")
    r = part.report
    assert (r["faces_out"], r["degenerate_faces_removed"], r["duplicate_faces_removed"]) == (45596, 0, 0)
    assert r["warnings"] == [] and part.mesh.is_watertight


# ---------------------------------------------------------------------------------------
# refusals name the remedy; the module layout
# ---------------------------------------------------------------------------------------


def test_truncated_binary_stl_is_named_with_its_sizes(tmp_path):
    data = stl_bytes(box())  # 12 triangles: 84 + 12 * 50 bytes
    with pytest.raises(PartError, match=r"truncated binary STL: its header announces 12 triangles \(684 bytes\), "
                                        r"the file has 300 bytes; export the part again"):
        load_part(write(tmp_path, "cut.stl", data[:300]))


def test_implausible_size_is_refused_when_asked(tmp_path):
    path = write(tmp_path, "b.stl", stl_bytes(box((0.156, 0.12, 0.15))))
    with pytest.raises(PartError, match=r"--units m .*mesh\.implausible_size = \"warn\""):
        load_part(path, implausible_size="refuse")
    assert load_part(path, implausible_size="warn").report["warnings"]
    with pytest.raises(ValueError, match="implausible_size"):
        load_part(path, implausible_size="maybe")


def test_refusals_are_one_line_input_errors(tmp_path):
    from viewplan.errors import InputError

    assert issubclass(PartError, InputError)
    for name, data in [("g.stl", bytes(range(256)) * 7), ("g.obj", b"hello\nworld\n"), ("e.ply", b"")]:
        with pytest.raises(PartError) as info:
            load_part(write(tmp_path, name, data))
        assert "\n" not in str(info.value)


def test_check_part_file_refuses_without_parsing(tmp_path):
    from viewplan.errors import check_part_file

    with pytest.raises(PartError, match=r"unsupported part format \('\.xyz'\)"):
        check_part_file(write(tmp_path, "p.xyz", "1 2 3"))
    with pytest.raises(PartError, match="directory"):
        check_part_file(tmp_path)
    with pytest.raises(PartError, match="not found"):
        check_part_file(tmp_path / "none.stl")
    path = write(tmp_path, "b.stl", stl_bytes(box()))
    assert check_part_file(path) == path


def test_step_reader_does_not_import_the_mesh_module():
    """No import cycle: viewplan.geometry.mesh imports viewplan.geometry.step, never the other way round."""
    import ast
    from pathlib import Path

    import viewplan.geometry.step

    tree = ast.parse(Path(viewplan.geometry.step.__file__).read_text(encoding="utf-8"))
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert "viewplan.geometry.mesh" not in imported
    assert vmesh.weld_vertices is viewplan.geometry.step.weld_vertices and vmesh.PartError is viewplan.geometry.step.PartError
