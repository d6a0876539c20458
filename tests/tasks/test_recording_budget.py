"""The recording's display budget: whole-part meshes and per-face points bounded, small parts unchanged."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import trimesh
from rerun.chunk import RrdReader

from rerun_blueprints import Paths
from tasks import store
from tasks.recording import coverage, diagnosis, display, selection
from tasks.recording.display import display_mesh, display_points
from tests.tasks.test_recording import _write, build_run


def _sphere(subdivisions: int = 4) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=10.0)


# ---------------------------------------------------------------- display_mesh


def test_a_mesh_within_the_budget_is_returned_as_it_is():
    mesh = _sphere(2)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    values = np.arange(f.shape[0]) % 7
    out_v, out_f, out_values, face_map = display_mesh(v, f, values, max_faces=f.shape[0])
    assert out_v is v and out_f is f and out_values is values
    assert np.array_equal(face_map, np.arange(f.shape[0]))


def _triplets(faces: np.ndarray) -> np.ndarray:
    return np.unique(np.sort(faces, axis=1), axis=0)


@pytest.mark.parametrize("max_faces", [2000, 500, 37])
def test_a_larger_mesh_is_clustered_within_the_budget_from_real_faces(max_faces):
    mesh = _sphere(4)  # 5120 faces
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    values = np.random.default_rng(3).integers(0, 9, f.shape[0])
    out_v, out_f, out_values, face_map = display_mesh(v, f, values, max_faces=max_faces)
    assert 0 < out_f.shape[0] <= max_faces
    assert out_f.dtype == np.int64 and out_f.min() >= 0 and out_f.max() < out_v.shape[0]
    # every vertex drawn, no degenerate or repeated face
    assert np.array_equal(np.unique(out_f), np.arange(out_v.shape[0]))
    assert (out_f[:, 0] != out_f[:, 1]).all() and (out_f[:, 1] != out_f[:, 2]).all() and (out_f[:, 0] != out_f[:, 2]).all()
    assert _triplets(out_f).shape[0] == out_f.shape[0]
    # values are real faces' values, and the vertices stay on the part's scale
    assert face_map.shape == (out_f.shape[0],) and face_map.min() >= 0 and face_map.max() < f.shape[0]
    assert np.array_equal(out_values, values[face_map])
    radius = np.linalg.norm(out_v, axis=1)
    assert radius.max() <= 10.0 + 1e-9 and radius.min() > 5.0


def test_clustering_is_deterministic():
    mesh = _sphere(4)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    values = np.random.default_rng(4).integers(0, 9, (f.shape[0], 2)).astype(np.int32)
    a = display_mesh(v, f, values, max_faces=700)
    b = display_mesh(v.copy(), f.copy(), values.copy(), max_faces=700)
    for x, y in zip(a, b):
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes()


def test_an_uncovered_face_stays_visible_with_the_minimum():
    """One face of value 0 among 5120 of value 3: the drawn copy shows it, on one face."""
    mesh = _sphere(4)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    for hole in (0, 1234, f.shape[0] - 1):
        values = np.full(f.shape[0], 3, dtype=np.int64)
        values[hole] = 0
        _, out_f, out_values, face_map = display_mesh(v, f, values, max_faces=300)
        assert (out_values == 0).sum() == 1 and face_map[out_values == 0][0] == hole


def test_first_prefers_the_lowest_face_as_min_of_the_index_does():
    mesh = _sphere(4)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    by_index = display_mesh(v, f, np.arange(f.shape[0]), max_faces=300)
    rank = np.random.default_rng(0).permutation(f.shape[0])  # values that disagree with the index
    first = display_mesh(v, f, rank, max_faces=300, prefer="first")
    assert np.array_equal(first[3], by_index[3]) and np.array_equal(first[1], by_index[1])
    assert not np.array_equal(display_mesh(v, f, rank, max_faces=300)[3], first[3])


def test_two_column_values_are_compared_first_column_first():
    mesh = _sphere(3)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    values = np.stack([np.ones(f.shape[0], np.int32), np.zeros(f.shape[0], np.int32)], axis=1)
    values[7] = (1, -5)  # ties on the first column, least on the second
    values[11] = (0, 9)  # least on the first column
    _, _, out_values, face_map = display_mesh(v, f, values, max_faces=60)
    assert 11 in face_map and tuple(out_values[face_map == 11][0]) == (0, 9)


def test_display_mesh_refuses_what_it_cannot_draw():
    mesh = _sphere(1)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    values = np.zeros(f.shape[0])
    with pytest.raises(ValueError, match="vertices"):
        display_mesh(v[:, :2], f, values, max_faces=10)
    with pytest.raises(ValueError, match="faces"):
        display_mesh(v, f.astype(float), values, max_faces=10)
    with pytest.raises(ValueError, match="face_values"):
        display_mesh(v, f, values[:-1], max_faces=10)
    with pytest.raises(ValueError, match="max_faces"):
        display_mesh(v, f, values, max_faces=0)
    with pytest.raises(ValueError, match="outside"):
        display_mesh(v, np.where(f == 0, v.shape[0], f), values, max_faces=10)
    with pytest.raises(ValueError, match="prefer"):
        display_mesh(v, f, values, max_faces=f.shape[0], prefer="mean")  # even within the budget


def test_display_points_keeps_every_kth_within_the_budget():
    lengths = np.array([5, 0, 12, 3], dtype=np.int64)
    index, kept, stride = display_points(lengths, max_points=100)
    assert stride == 1 and np.array_equal(index, np.arange(20)) and np.array_equal(kept, lengths)
    index, kept, stride = display_points(lengths, max_points=6)
    assert stride == 4 and np.array_equal(index, [0, 4, 8, 12, 16]) and index.size <= 6
    # 0 and 4 in row 0 (0..4), 8, 12, 16 in row 2 (5..16)
    assert np.array_equal(kept, [2, 0, 3, 0])
    with pytest.raises(ValueError, match="max_points"):
        display_points(lengths, max_points=0)


# ---------------------------------------------------------------- loggers


def _visibility_with_units(run_dir: Path, refs: dict) -> dict:
    """The fixture's visibility artifact in the layout with units (here the faces themselves)."""
    if "unit_element" in store.array_names(refs["visibility"]):
        return refs["visibility"]
    v = store.read_artifact(refs["visibility"])
    f = v["face_element"].size
    return _write(run_dir, "visibility", {
        "element_indptr": v["element_indptr"], "element_indices": v["element_indices"],
        "unit_element": v["face_element"], "element_area": v["element_area"], "element_unit": v["element_face"],
        "viewpoint_candidate": v["viewpoint_candidate"], "measurable_unit": v["measurable_face"],
        "unit_face": np.arange(f, dtype=np.int64), "face_unit": np.arange(f, dtype=np.int64),
        "measurable_face": v["measurable_face"],
    }, params={"layout": "units"})


@pytest.fixture
def run(tmp_path) -> tuple[Path, dict]:
    refs = build_run(tmp_path, with_later=False)
    refs["visibility"] = _visibility_with_units(tmp_path, refs)
    f = store.read_artifact(refs["part"], ["faces"])["faces"].shape[0]
    rng = np.random.default_rng(5)
    refs["diagnosis"] = _write(tmp_path, "diagnosis", {"reason": rng.integers(0, 3, f).astype(np.uint8)})
    return tmp_path, refs


def _record(path: Path, log) -> dict[str, dict[str, list]]:
    """Entity -> component -> every value logged, through a file recording read back."""
    rec = rr.RecordingStream("viewplan-test", recording_id="budget")
    rec.save(str(path))
    log(rec)
    rec.flush()
    rec.disconnect()
    out: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            out.setdefault(chunk.entity_path, {}).setdefault(name, []).extend(batch.column(name).to_pylist())
    return out


def _log_all(refs: dict):
    def log(rec):
        for method in ("greedy", "annealing"):
            selection.log_selection(rec, refs["part"], refs["visibility"], refs[f"select_{method}"], method,
                                    poses=refs["poses"])
        coverage.log_measurable(rec, refs["part"], refs["visibility"])
        diagnosis.log_diagnosis(rec, refs["part"], refs["diagnosis"])
    return log


def _mesh_vertices(logged: dict, path: str) -> int:
    (positions,) = logged["/" + path]["Mesh3D:vertex_positions"]
    return len(positions)


def _points(logged: dict, path: str) -> int:
    return sum(len(row) for row in logged["/" + path]["Points3D:positions"] if row)


def test_loggers_draw_the_whole_part_below_the_budget(run):
    run_dir, refs = run
    f = store.read_artifact(refs["part"], ["faces"])["faces"].shape[0]
    logged = _record(run_dir / "small.rrd", _log_all(refs))
    for path in (Paths.coverage("greedy"), Paths.coverage("annealing"), Paths.MEASURABLE):
        assert _mesh_vertices(logged, path) == 3 * f
        assert "display_note" not in logged["/" + path]
    measurable = store.read_artifact(refs["visibility"], ["measurable_face"])["measurable_face"]
    assert _points(logged, Paths.faces_added("greedy")) == int(measurable.sum())
    assert "display_note" not in logged["/" + Paths.faces_added("greedy")]


def test_loggers_keep_within_the_budget_and_say_so(run, monkeypatch):
    run_dir, refs = run
    f = store.read_artifact(refs["part"], ["faces"])["faces"].shape[0]
    budget_faces, budget_points = 60, 25
    monkeypatch.setattr(display, "DISPLAY_FACES", budget_faces)
    monkeypatch.setattr(display, "DISPLAY_POINTS", budget_points)
    logged = _record(run_dir / "big.rrd", _log_all(refs))
    for path in (Paths.coverage("greedy"), Paths.coverage("annealing"), Paths.MEASURABLE):
        n = _mesh_vertices(logged, path)
        assert 0 < n <= 3 * budget_faces and n % 3 == 0
        (total,) = logged["/" + path]["display_total"]
        assert total == [f]
        assert "display budget" in logged["/" + path]["display_note"][0][0]
    k = store.read_artifact(refs["select_greedy"], ["selected_index"])["selected_index"].size
    added = logged["/" + Paths.faces_added("greedy")]
    assert 0 < _points(logged, Paths.faces_added("greedy")) <= budget_points
    assert len(added["Points3D:positions"]) == k  # a row per step still
    assert "every" in added["display_note"][0][0]
    # the histogram still counts every face
    measurable = store.read_artifact(refs["visibility"], ["measurable_face"])["measurable_face"]
    (hist,) = logged["/" + Paths.times_seen("greedy")]["BarChart:values"]
    assert sum(hist[0]["buffer"]) == int(measurable.sum())
    # one-colour layers (diagnosis) are bounded too
    for entity, components in logged.items():
        if entity.startswith("/" + Paths.DIAGNOSIS + "/") and "Mesh3D:vertex_positions" in components:
            assert _mesh_vertices(logged, entity[1:]) <= 3 * budget_faces


def test_the_coverage_mesh_above_the_budget_shows_the_uncovered_faces(run, monkeypatch, tmp_path):
    """A gap of one face gets a red face of its own in the clustered mesh."""
    run_dir, refs = run
    counts = store.read_artifact(refs["select_greedy"], ["coverage_count"])["coverage_count"].copy()
    measurable = store.read_artifact(refs["visibility"], ["measurable_face"])["measurable_face"]
    p = store.read_artifact(refs["part"], ["vertices", "faces"])
    lowest = display_mesh(p["vertices"], p["faces"], counts, max_faces=60, prefer="first")[3]
    hole = int(np.setdiff1d(np.flatnonzero(measurable), lowest)[0])  # a face the lowest-index rule would hide
    counts[measurable & (counts == 0)] = 1
    counts[hole] = 0
    s = store.read_artifact(refs["select_greedy"])
    s["coverage_count"] = counts
    ref = _write(run_dir, "select_greedy", s, params={"hole": hole})
    monkeypatch.setattr(display, "DISPLAY_FACES", 60)
    logged = _record(tmp_path / "hole.rrd", lambda rec: selection.log_selection(
        rec, refs["part"], refs["visibility"], ref, "greedy"))
    (colors,) = logged["/" + Paths.coverage("greedy")]["Mesh3D:vertex_colors"]
    red = np.array(selection._UNCOVERED_COLOR, dtype=np.uint32)
    rgba = np.array(colors, dtype=np.uint32)  # packed 0xRRGGBBAA
    assert ((rgba >> 8) == ((red[0] << 16) | (red[1] << 8) | red[2])).sum() == 3  # one face, three corners


def test_faces_added_follow_the_columns_faces_with_coverage_samples(tmp_path):
    """With units that are not the faces, a step adds the faces `load_column_faces` names, first time seen."""
    from tasks._io import load_column_faces, load_reduced

    f, u = 6, 5
    # unit -> face, and each face's largest-share unit (face 5 has no unit of its own)
    unit_face = np.array([0, 1, 2, 3, 4], dtype=np.int64)
    face_unit = np.array([0, 1, 2, 3, 4, 2], dtype=np.int64)
    columns = [np.array([0, 2]), np.array([1, 2, 3]), np.array([4])]
    indptr = np.r_[0, np.cumsum([c.size for c in columns])].astype(np.int64)
    unit_element = np.arange(u, dtype=np.int32)  # no merging
    vis = _write(tmp_path, "visibility", {
        "element_indptr": indptr, "element_indices": np.concatenate(columns).astype(np.int32),
        "unit_element": unit_element, "element_area": np.ones(u), "element_unit": np.arange(u, dtype=np.int64),
        "viewpoint_candidate": np.arange(3, dtype=np.int64), "measurable_unit": np.ones(u, dtype=bool),
        "unit_face": unit_face, "face_unit": face_unit, "measurable_face": np.ones(f, dtype=bool),
    }, attrs={"unit": "samples"})  # as the visibility stage writes it
    selected = np.array([1, 0, 2], dtype=np.int64)
    covered = np.zeros(f, dtype=bool)
    expected = []
    for faces in load_column_faces(vis, selected):
        new = faces[~covered[faces]]
        covered[new] = True
        expected.append(np.sort(new))
    faces, lengths = selection._faces_added(load_reduced(vis), unit_face, face_unit, selected)
    assert np.array_equal(lengths, [e.size for e in expected])
    assert np.array_equal(faces, np.concatenate(expected))
