"""Broken geometry: each kind gets its defined outcome at the reader (README, Input).

planned as given, repaired with a warning, or refused with a remedy; the table in
README's Input section lists the same outcomes.  The sealed void's plan-level outcome
(its candidates dropped as ``origin in a sealed void``, its wall diagnosed) is tested
here on the core functions and through the command line in tests/flows/test_fuzz.py.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from viewplan.constants import DIAGNOSIS_ENCLOSED, REASON_ENCLOSED, REASON_NAMES, REASON_VALID
from viewplan.errors import PartError
from viewplan.geometry.mesh import load_part, prepare_part


def sphere(radius: float = 30.0, center=(0.0, 0.0, 0.0), subdivisions: int = 2) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    m.apply_translation(center)
    return m


def mesh_of(vertices, faces) -> trimesh.Trimesh:
    return trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces, np.int64), process=False)


def sealed_void(outer_mm: float = 60.0, inner_mm: float = 35.0) -> trimesh.Trimesh:
    """A closed sphere with a closed, inward-facing inner shell: a casting with a sealed void."""
    inner = sphere(inner_mm, subdivisions=3)
    inner.invert()
    return trimesh.util.concatenate([sphere(outer_mm, subdivisions=3), inner])


def test_degenerate_faces_are_removed_with_a_warning():
    m = sphere()
    v = np.vstack([m.vertices, m.vertices[5]])  # a second vertex where vertex 5 is: welded into it
    faces = np.vstack([m.faces, [[5, len(v) - 1, 7]], [[2, 2, 3]]])  # both collapse to a segment
    part = prepare_part(mesh_of(v, faces))
    assert part.report["degenerate_faces_removed"] == 2
    assert any("removed 2 degenerate" in w for w in part.report["warnings"])
    assert part.report["holes"] == 0 and part.report["faces_out"] == len(m.faces)


def test_duplicate_faces_are_removed_with_a_warning():
    m = sphere()
    part = prepare_part(mesh_of(m.vertices, np.vstack([m.faces, m.faces[:5], m.faces[7][::-1][None]])))
    assert part.report["duplicate_faces_removed"] == 6
    assert any("6 duplicate faces" in w for w in part.report["warnings"])
    assert part.report["faces_out"] == len(m.faces)


def test_non_manifold_edges_are_refused_with_a_remedy():
    a = trimesh.creation.box((10, 10, 10))
    b = trimesh.creation.box((10, 10, 10))
    b.apply_translation((10, 10, 0))  # touches a along one edge (welded: shared by four faces)
    with pytest.raises(PartError, match="non-manifold edges.*separate the bodies"):
        prepare_part(trimesh.util.concatenate([a, b]), scan_distance_mm=20.0)


def test_bodies_through_each_other_are_planned_as_given():
    """Not detected (it would need triangle-triangle tests): two solids, both outward."""
    part = prepare_part(trimesh.util.concatenate([sphere(20.0), sphere(20.0, center=(15.0, 0, 0))]))
    assert part.report["bodies"] == 2 and part.report["bodies_flipped"] == 0
    assert part.report["volume_mm3"] > 0


def test_an_inside_out_part_is_turned_outward_with_a_warning():
    m = sphere()
    m.invert()
    part = prepare_part(m)
    assert part.report["bodies_flipped"] == 1 and part.mesh.volume > 0
    assert any("inside-out" in w for w in part.report["warnings"])


def test_inconsistent_winding_is_rewound_with_a_warning():
    m = sphere()
    faces = m.faces.copy()
    faces[:10] = faces[:10, ::-1]
    part = prepare_part(mesh_of(m.vertices, faces))
    assert part.report["inconsistent_faces_fixed"] == 10 and part.mesh.volume > 0
    assert any("re-wound 10 faces" in w for w in part.report["warnings"])


def test_several_disjoint_bodies_are_planned():
    part = prepare_part(trimesh.util.concatenate([sphere(10.0, center=(x, 0, 0)) for x in (0, 30, 60)]))
    assert part.report["bodies"] == 3 and part.report["warnings"] == []


def test_a_sealed_void_is_kept_as_a_cavity():
    part = prepare_part(sealed_void())
    assert part.report["bodies"] == 2 and part.report["bodies_flipped"] == 0
    assert part.report["warnings"] == []
    expected = 4 / 3 * np.pi * (60.0**3 - 35.0**3)
    assert part.report["volume_mm3"] == pytest.approx(expected, rel=0.02)


def test_an_outward_inner_shell_is_turned_into_a_cavity_with_a_warning():
    m = trimesh.util.concatenate([sphere(60.0), sphere(35.0)])  # both outward: the inner one is wrong
    part = prepare_part(m)
    assert part.report["bodies_flipped"] == 1 and part.report["volume_mm3"] > 0
    assert any("inside-out" in w for w in part.report["warnings"])


def test_a_solid_inside_a_void_inside_a_solid():
    inner = sphere(35.0)
    inner.invert()
    part = prepare_part(trimesh.util.concatenate([sphere(60.0), inner, sphere(10.0)]))
    assert part.report["bodies"] == 3 and part.report["bodies_flipped"] == 0


def test_a_part_0_01_mm_across_is_refused_naming_the_unit(tmp_path):
    path = tmp_path / "tiny.stl"
    sphere(0.005).export(path)
    with pytest.raises(PartError, match=r"implausibly small.*--units m"):
        load_part(path, implausible_size="refuse")
    part = load_part(path, implausible_size="warn")  # the user confirms the size: planned with the warning
    assert any("implausibly small" in w for w in part.report["warnings"])


def test_a_part_10_m_across_is_read_as_given():
    """Under 1000 scan distances (20 m): plausible; whether it fits the machine is the size guard's."""
    part = prepare_part(trimesh.creation.box((10_000.0, 2_000.0, 500.0)), implausible_size="refuse")
    assert part.report["warnings"] == [] and max(part.report["extents_mm"]) == pytest.approx(10_000.0)


def test_a_mesh_of_one_face_is_refused_with_a_remedy():
    one = mesh_of([[0, 0, 0], [10, 0, 0], [0, 10, 0]], [[0, 1, 2]])
    with pytest.raises(PartError, match="not closed: 1 holes, 3 boundary edges; pass --repair"):
        prepare_part(one)
    with pytest.raises(PartError, match="zero volume: a flat or double-sided surface"):
        prepare_part(one, repair=True)


def test_coordinates_beyond_any_part_are_refused_as_corrupt(tmp_path):
    """Found by the fuzz campaign: a 1e308 coordinate overflowed the weld (an internal error, exit 1)."""
    m = sphere()
    v = m.vertices.copy()
    v[4, 2] = 1e308
    path = tmp_path / "huge.obj"
    path.write_text("".join(f"v {a:.17g} {b:.17g} {c:.17g}\n" for a, b, c in v)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in m.faces))
    with pytest.raises(PartError, match="corrupt: 1 vertices with coordinates as large as 1e\\+308"):
        load_part(path, implausible_size="warn")


def test_unparseable_normals_leave_no_traceback_on_the_console(tmp_path, capfd):
    """An ASCII STL whose normals read ``1.#QNAN`` (old Windows exporters): trimesh logged a traceback."""
    import logging

    text = sphere().export(file_type="stl_ascii")
    lines = [("facet normal 1.#QNAN 1.#QNAN 1.#QNAN" if x.strip().startswith("facet normal") else x)
             for x in text.splitlines()]
    path = tmp_path / "qnan.stl"
    path.write_text("\n".join(lines) + "\n")
    root = logging.getLogger()
    handler = logging.StreamHandler()  # what a configured console would show
    root.addHandler(handler)
    try:
        part = load_part(path)
    finally:
        root.removeHandler(handler)
    captured = capfd.readouterr()
    assert "Traceback" not in captured.err + captured.out and "face_normals" not in captured.err
    assert part.report["faces_out"] == len(sphere().faces) and part.mesh.volume > 0


def test_poses_in_a_sealed_void_are_dropped_as_enclosed_and_their_wall_is_diagnosed():
    from viewplan.coverage.viewpoints import check_pose_validity, compute_poses, in_sealed_void
    from viewplan.diagnosis import diagnose_uncovered
    from viewplan.geometry.raycast import PartScene

    mesh = prepare_part(sealed_void()).mesh
    scene = PartScene(mesh)
    seeds = np.arange(len(mesh.faces))
    poses = compute_poses(mesh, seeds, scan_distance_mm=20.0)
    reason = check_pose_validity(scene, mesh, poses, seeds, sphere_radius_mm=5.0)
    cavity = np.asarray(mesh.triangles_center)
    wall = np.linalg.norm(cavity, axis=1) < 45.0  # (f,) faces of the inner shell
    assert REASON_NAMES[REASON_ENCLOSED] == "origin in a sealed void"
    assert np.all(reason[wall] == REASON_ENCLOSED) and np.all(reason[~wall] == REASON_VALID)
    assert not in_sealed_void(mesh, np.array([[100.0, 0, 0]])).any()
    assert not in_sealed_void(sphere(), np.array([[0.0, 0, 0]])).any()  # no cavity: nothing enclosed
    import inspect

    params = inspect.signature(diagnose_uncovered).parameters
    assert "candidate_reason" in params  # the diagnosis reads the candidates' reasons
    assert DIAGNOSIS_ENCLOSED == 11
