"""The run's Rerun recording, written from synthetic artifacts and read back from the .rrd."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import rerun.blueprint as rrb
import trimesh
from rerun.chunk import RrdReader

from rerun_blueprints import DEFAULT_RBL, METHODS, Paths, Timelines, plan_blueprint, save_plan_blueprint
from tasks import segments, store
from viewplan.constants import DIAGNOSIS_SLUGS
from tasks.recording import _common

SCAN_MM = 20.0
K_SA_TRACE = 50_000  # longer than the decimation limit


def _write(run_dir: Path, stage: str, arrays: dict, *, params: dict | None = None, attrs: dict | None = None,
           inputs: dict | None = None) -> dict:
    key = store.stage_key(stage, params or {}, inputs or {})
    return store.write_artifact(run_dir, stage, key, arrays, params=params or {}, inputs=inputs or {}, attrs=attrs)


def compute_poses(mesh: trimesh.Trimesh, seed_index: np.ndarray, *, scan_distance_mm: float) -> np.ndarray:
    """Poses as the pipeline makes them (origin on the normal, +Z = -normal), without the ray-cast import."""
    z = -np.asarray(mesh.face_normals)[seed_index]
    helper = np.where(np.abs(z[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    poses = np.zeros((seed_index.size, 4, 4))
    poses[:, :3, 0], poses[:, :3, 1], poses[:, :3, 2] = x, np.cross(z, x), z
    poses[:, :3, 3] = np.asarray(mesh.triangles_center)[seed_index] - scan_distance_mm * z
    poses[:, 3, 3] = 1.0
    return poses


def _greedy(m_faces: list[np.ndarray], area: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    covered = np.zeros(area.size, dtype=bool)
    order, added, missing = [], [], []
    total = area[np.unique(np.concatenate(m_faces))].sum()
    while True:
        gain = np.array([area[f[~covered[f]]].sum() for f in m_faces])
        j = int(gain.argmax())
        if gain[j] <= 0:
            break
        covered[m_faces[j]] = True
        order.append(j)
        added.append(gain[j])
        missing.append(total - area[covered].sum())
    return np.array(order, dtype=np.int64), np.array(added), np.array(missing)


def build_run(run_dir: Path, *, with_later: bool = True) -> dict:
    """Small artifacts with the pipeline's layout: an icosphere part and everything after it."""
    rng = np.random.default_rng(7)
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    f = len(mesh.faces)
    refs: dict = {}
    refs["part"] = _write(run_dir, "part", {
        "vertices": np.asarray(mesh.vertices, dtype=np.float64), "faces": np.asarray(mesh.faces, dtype=np.int64),
        "face_area": np.asarray(mesh.area_faces), "face_normal": np.asarray(mesh.face_normals),
        "face_centroid": np.asarray(mesh.triangles_center),
    }, attrs={"faces": f})
    points, face_index = trimesh.sample.sample_surface(mesh, 60, seed=1)
    refs["samples"] = _write(run_dir, "samples", {"points": np.asarray(points), "face_index": np.asarray(face_index)})
    seed_index = np.sort(rng.choice(f, 40, replace=False)).astype(np.int64)
    refs["seeds"] = _write(run_dir, "seeds", {"seed_index": seed_index})
    poses = compute_poses(mesh, seed_index, scan_distance_mm=SCAN_MM)
    refs["poses"] = _write(run_dir, "poses", {"poses": poses}, params={"scan_distance_mm": SCAN_MM})
    reason = np.zeros(seed_index.size, dtype=np.uint8)
    reason[[1, 5, 9]] = 1
    reason[[2]] = 2
    reason[[3, 7]] = 3
    valid_index = np.flatnonzero(reason == 0).astype(np.int64)
    refs["validity"] = _write(run_dir, "validity", {"reason": reason, "valid_index": valid_index})
    # a face is measurable from a pose when it faces the camera within 50 degrees
    axis = poses[valid_index, :3, 2]
    cosines = -np.asarray(mesh.face_normals) @ axis.T  # (f, p)
    cols = [np.flatnonzero(cosines[:, j] > np.cos(np.radians(50))).astype(np.int32) for j in range(valid_index.size)]
    indptr = np.concatenate([[0], np.cumsum([c.size for c in cols])]).astype(np.int64)
    measurable = np.zeros(f, dtype=bool)
    measurable[np.concatenate(cols)] = True
    # the visibility artifact's reduced form, without merging: one element per measurable face
    face_element = np.full(f, -1, dtype=np.int32)
    face_element[measurable] = np.arange(int(measurable.sum()), dtype=np.int32)
    refs["visibility"] = _write(run_dir, "visibility", {
        "element_indptr": indptr, "element_indices": face_element[np.concatenate(cols)].astype(np.int32),
        "unit_element": face_element, "element_area": np.asarray(mesh.area_faces)[measurable],
        "element_unit": np.flatnonzero(measurable).astype(np.int64),
        "viewpoint_candidate": valid_index, "measurable_unit": measurable, "measurable_face": measurable,
        "unit_face": np.arange(f, dtype=np.int64), "face_unit": np.arange(f, dtype=np.int64),
    }, attrs={"faces": f, "viewpoints": int(valid_index.size)})
    refs["visibility_chunk"] = [_write(run_dir, "visibility_chunk", {"indptr": indptr, "indices": np.concatenate(cols)},
                                       params={"span": [0, int(valid_index.size)],
                                               "criteria": {"fov_h_deg": 90.0, "fov_v_deg": 70.0}})]
    area = np.asarray(mesh.area_faces)
    order, added, missing = _greedy(cols, area)
    counts = np.zeros(f, dtype=np.int32)
    for j in order:
        counts[cols[j]] += 1
    refs["select_greedy"] = _write(run_dir, "select_greedy", {
        "selected_index": order, "coverage_count": counts, "trace_area_added": added, "trace_missing_area": missing,
    }, attrs={"count": int(order.size)})
    sa_order = rng.permutation(order)
    refs["select_annealing"] = _write(run_dir, "select_annealing", {
        "selected_index": sa_order, "coverage_count": counts,
        "trace_cost": rng.random(K_SA_TRACE), "trace_temperature": 10 * np.exp(-5e-5 * np.arange(K_SA_TRACE)),
    }, attrs={"count": int(order.size)})
    if not with_later:
        return refs
    n = order.size
    # occupancy grid: a sphere of radius 10 in a 24^3 grid
    g = np.linspace(-12.0, 12.0, 24)
    xx, yy, zz = np.meshgrid(g, g, g, indexing="ij")
    refs["grid"] = _write(run_dir, "grid", {"occupied": xx**2 + yy**2 + zz**2 <= 100.0},
                          attrs={"origin_mm": [-12.0, -12.0, -12.0], "spacing_mm": float(g[1] - g[0])})
    stops = poses[valid_index[order], :3, 3]
    refs["distances"] = _write(run_dir, "distances",
                               {"matrix": np.linalg.norm(stops[:, None] - stops[None], axis=-1)},
                               inputs={"selection": refs["select_greedy"]["hash"]})
    tour_order = rng.permutation(n).astype(np.int64)
    refs["tour"] = _write(run_dir, "tour", {"order": tour_order, "trace_best_length": np.linspace(900, 500, 200)},
                          inputs={"selection": refs["select_greedy"]["hash"], "distances": refs["distances"]["hash"]})
    h, w = 32, 48
    yy2, xx2 = np.mgrid[:h, :w]
    masks = np.stack([(yy2 - 16) ** 2 + (xx2 - 24 - i % 5) ** 2 < 100 for i in range(n)])
    refs["masks"] = _write(run_dir, "masks", {"masks": masks},
                           attrs={"intrinsics": {"fx": 20.0, "fy": 20.0, "cx": 24.0, "cy": 16.0,
                                                 "width": w, "height": h}})
    refs["diagnosis"] = _write(run_dir, "diagnosis", {"reason": (rng.integers(0, 6, f) * ~measurable).astype(np.uint8)})
    refs["toolpath"] = [np.linspace(stops[tour_order[i - 1]] if i else stops[tour_order[0]], stops[tour_order[i]], 4)
                        for i in range(n)]
    return refs


def read_back(path: str | Path) -> tuple[dict[str, set[str]], dict[str, int]]:
    """Entity path -> timelines, and entity path -> rows, of a recording."""
    timelines: dict[str, set[str]] = defaultdict(set)
    rows: dict[str, int] = defaultdict(int)
    for chunk in RrdReader(path).stream():
        entity = chunk.entity_path
        timelines[entity] |= set(chunk.timeline_names)
        rows[entity] += chunk.num_rows
    return dict(timelines), dict(rows)


def blueprint_views(path: str | Path) -> list[tuple[str, str, str]]:
    """(kind, name, origin) of every view of the first blueprint in a .rbl or .rrd file."""
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    views = []
    for chunk in reader.stream(store=bp):
        if not chunk.entity_path.startswith("/view/"):
            continue
        for row in chunk.to_record_batch().to_pylist():
            if row.get("ViewBlueprint:class_identifier"):
                views.append((row["ViewBlueprint:class_identifier"][0], row["ViewBlueprint:display_name"][0],
                              row["ViewBlueprint:space_origin"][0]))
    return sorted(views)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, dict, str]:
    run_dir = tmp_path_factory.mktemp("run")
    refs = build_run(run_dir)
    return run_dir, refs, segments.record_run(str(run_dir), refs)


def _e(path: str) -> str:
    return "/" + path


def test_record_run_writes_recording_atomically(recorded):
    run_dir, _, path = recorded
    assert Path(path) == run_dir / "recording.rrd"
    assert Path(path).stat().st_size > 0
    assert not list(run_dir.glob(".recording-*"))


def test_a_rerun_from_the_same_references_keeps_the_recording_and_a_changed_one_rewrites_it(tmp_path):
    run_dir = tmp_path / "run"
    refs = {k: v for k, v in build_run(run_dir).items() if k != "toolpath"}  # (legs given as arrays: no digest)
    path = Path(segments.record_run(str(run_dir), refs))
    stamp = path.stat().st_mtime_ns
    assert segments.record_run(str(run_dir), refs) == str(path) and path.stat().st_mtime_ns == stamp  # kept
    segment = segments.segment_path(refs["select_greedy"])
    segment.unlink()  # a segment gone: assembled again (and the segment written again)
    segments.record_run(str(run_dir), refs)
    assert path.stat().st_mtime_ns != stamp and segment.is_file()
    stamp = path.stat().st_mtime_ns
    path.write_bytes(path.read_bytes()[:100])  # the file cut short: assembled again
    segments.record_run(str(run_dir), refs)
    assert path.stat().st_mtime_ns != stamp and path.stat().st_size > 100
    stamp = path.stat().st_mtime_ns
    fewer = {k: v for k, v in refs.items() if k != "select_annealing"}  # other references: assembled again
    segments.record_run(str(run_dir), fewer)
    assert path.stat().st_mtime_ns != stamp


def test_recording_has_expected_entities_and_timelines(recorded):
    _, refs, path = recorded
    timelines, rows = read_back(path)
    static = [Paths.PART, Paths.SAMPLES, Paths.SEEDS, Paths.CANDIDATES_VALID, Paths.rejected("collision"),
              Paths.rejected("inside"), Paths.rejected("occluded"), Paths.coverage("greedy"), Paths.coverage("annealing"),
              Paths.times_seen("greedy"), Paths.GRID_OCCUPIED, Paths.GRID_BOUNDS, Paths.TOUR_PATH, Paths.TOUR_STOPS,
              Paths.CAMERA_IMAGE, Paths.DISTANCE_MATRIX, Paths.DIAGNOSIS_PLOT]
    for p in static:
        assert _e(p) in timelines, p
    k = store.read_artifact(refs["select_greedy"], ["selected_index"])["selected_index"].size
    for method in ("greedy", "annealing"):
        for p in (Paths.faces_added(method), Paths.selected_poses(method), Paths.selected_camera(method)):
            assert Timelines.SELECTION_STEP in timelines[_e(p)], p
    # one row per selection step (plus the static styling row)
    assert rows[_e(Paths.faces_added("greedy"))] == k + 1
    for series in ("area_added", "missing_area"):
        assert Timelines.SELECTION_STEP in timelines[_e(Paths.plot("greedy", series))]
    # traces that are not per step get the method's own timeline, decimated
    for series in ("cost", "temperature"):
        entity = _e(Paths.plot("annealing", series))
        assert Timelines.iteration("annealing") in timelines[entity]
        assert 2 <= rows[entity] - 1 <= 20_002 < K_SA_TRACE
    n = store.read_artifact(refs["tour"], ["order"])["order"].size
    for p in (Paths.CAMERA, Paths.CAMERA_MASK, Paths.TOUR_LEG):
        assert Timelines.TOUR_STEP in timelines[_e(p)], p
    assert rows[_e(Paths.CAMERA_MASK)] == n + 1  # masks + the static annotation context
    assert Timelines.TOUR_ITERATION in timelines[_e(Paths.tour_plot("best_length"))]
    # diagnosis: a layer for every reason present
    reason = store.read_artifact(refs["diagnosis"], ["reason"])["reason"]
    for code in np.unique(reason):
        assert _e(Paths.diagnosis(DIAGNOSIS_SLUGS[int(code)])) in timelines
    # methods never run leave nothing behind
    assert not any(e.startswith(_e(Paths.selected("weighted"))) for e in timelines)


def test_recording_carries_the_default_blueprint(recorded):
    _, refs, path = recorded
    reader = RrdReader(path)
    (store_entry,) = reader.recordings()
    assert store_entry.application_id == "viewplan"
    assert store_entry.recording_id == segments.run_recording_id(recorded[0])
    assert reader.blueprints(), "no blueprint in the recording"
    views = blueprint_views(path)
    names = {name for _, name, _ in views}
    assert {"Candidates", "Tour", "Mask at this stop", "Distance matrix (tour order)"} <= names
    assert any(name.startswith("greedy") for name in names)
    assert any(name.startswith("annealing") for name in names)
    assert not any(name.startswith("weighted") for name in names)  # not run
    assert ("TimeSeries", "greedy: traces", Paths.plots("greedy")) in views
    assert ("2D", "Mask at this stop", Paths.CAMERA_IMAGE) in views


def test_recording_id_is_the_run_folder_s():
    """One id per run folder, whatever wrote the segment: every process agrees without being told."""
    assert segments.run_recording_id("/x/runs/bunny-0123456789ab") == "viewplan-bunny-0123456789ab"
    assert segments.run_recording_id(Path("/y/bunny-0123456789ab")) == segments.run_recording_id("/x/bunny-0123456789ab")


def test_missing_keys_are_skipped(tmp_path):
    refs = build_run(tmp_path, with_later=False)
    path = segments.record_run(str(tmp_path), {"part": refs["part"], "unknown": 3})
    timelines, _ = read_back(path)
    assert _e(Paths.PART) in timelines
    assert not any(e.startswith(_e(Paths.CANDIDATES)) or e.startswith(_e(Paths.SELECTED)) for e in timelines)


def test_a_failed_recording_keeps_the_previous_one(tmp_path):
    refs = build_run(tmp_path, with_later=False)
    good = segments.record_run(str(tmp_path), refs)
    before = Path(good).read_bytes()
    broken = dict(refs, select_greedy=dict(refs["select_greedy"], path=str(tmp_path / "gone.zarr")))
    with pytest.raises(FileNotFoundError):
        segments.record_run(str(tmp_path), broken)
    assert Path(good).read_bytes() == before
    assert not list(tmp_path.glob(".recording-*"))


def test_a_full_disk_fails_the_recording_with_its_error_not_a_hang(tmp_path, monkeypatch):
    """Rerun's file sink waits for ever when the disk fills; the recording's bytes are written by Python instead."""
    import builtins
    import errno

    refs = build_run(tmp_path, with_later=False)
    good = segments.record_run(str(tmp_path), refs)
    before = Path(good).read_bytes()
    real_open = builtins.open

    def full(path, mode="r", *args, **kwargs):
        if "w" in mode and Path(str(path)).name.startswith(".recording-"):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real_open(path, mode, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", full)
    with pytest.raises(OSError, match="No space left"):
        segments.assemble_recording(str(tmp_path), refs)  # (record_run would keep the recording it finds)
    monkeypatch.undo()
    assert Path(good).read_bytes() == before
    assert not list(tmp_path.glob(".recording-*"))
    assert sum(1 for _ in RrdReader(good).stream()) > 0


def test_tour_without_masks_or_legs_draws_straight_legs(tmp_path):
    refs = build_run(tmp_path)
    refs = {k: v for k, v in refs.items() if k not in ("masks", "toolpath")}
    timelines, rows = read_back(segments.record_run(str(tmp_path), refs))
    n = store.read_artifact(refs["tour"], ["order"])["order"].size
    assert rows[_e(Paths.TOUR_LEG)] == n + 1
    assert _e(Paths.CAMERA_MASK) not in timelines
    assert _e(Paths.CAMERA_IMAGE) in timelines


def test_quaternions_match_rotation_matrices():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(500, 3, 3))
    q_, _ = np.linalg.qr(a)
    rot = q_ * np.sign(np.linalg.det(q_))[:, None, None]  # proper rotations
    rot = np.concatenate([rot, np.eye(3)[None], np.diag([1.0, -1, -1])[None], np.diag([-1.0, 1, -1])[None],
                          np.diag([-1.0, -1, 1])[None]])
    q = _common._quaternions_xyzw(rot)
    x, y, z, w = q.T
    back = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], 1)
    np.testing.assert_allclose(back, rot, atol=1e-9)


def test_decimation_keeps_extremes():
    values = np.zeros(100_000)
    values[12_345] = 7.0
    values[77_777] = -3.0
    idx, vals = _common._decimate(values, max_points=1000)
    assert idx.size <= 1002 and np.all(np.diff(idx) > 0)
    assert 12_345 in idx and 77_777 in idx and vals.max() == 7.0 and vals.min() == -3.0
    short_idx, short = _common._decimate(np.arange(10.0), max_points=1000)
    np.testing.assert_array_equal(short, np.arange(10.0))


def test_blueprint_saves_and_loads(tmp_path):
    path = save_plan_blueprint(tmp_path / "plan.rbl")
    views = blueprint_views(path)
    assert len(views) == 1 + 4 * len(METHODS) + 1 + 4 + 4 + 1 + 2
    assert {origin for _, _, origin in views} >= {Paths.WORLD, Paths.CAMERA_IMAGE, Paths.DISTANCE_MATRIX,
                                                 Paths.TOUR_PLOTS, Paths.DIAGNOSIS_PLOT, Paths.ROBOT_JOINTS,
                                                 Paths.ROBOT_REACH_PLOT}
    assert {name for _, name, _ in views} >= {"Robot cell", "Reach per candidate", "Joint angles (deg)",
                                             "Candidates per reach reason", "Further setups"}
    assert isinstance(plan_blueprint(["greedy"], active="Tour"), rrb.Blueprint)
    with pytest.raises(ValueError, match="no tab named"):
        plan_blueprint(active="no such tab")


def test_committed_blueprint_file_is_current(tmp_path):
    # after changing the layout, regenerate it: python -m rerun_blueprints
    assert DEFAULT_RBL.is_file(), "rerun_blueprints/plan.rbl missing"
    (bp,) = RrdReader(DEFAULT_RBL).blueprints()
    assert bp.application_id == "viewplan"
    assert blueprint_views(DEFAULT_RBL) == blueprint_views(save_plan_blueprint(tmp_path / "fresh.rbl"))


def _positions(path: str | Path, entity: str) -> np.ndarray:
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == _e(entity):
            for row in chunk.to_record_batch().to_pylist():
                if row.get("Points3D:positions"):
                    return np.asarray(row["Points3D:positions"], dtype=np.float64)
    raise AssertionError(f"no positions at {entity}")


def test_grid_shows_the_boundary_of_the_occupied_cells(tmp_path):
    occupied = np.zeros((7, 7, 7), dtype=bool)
    occupied[1:6, 1:6, 1:6] = True  # a 5^3 block: 98 boundary cells around a 3^3 core
    grid = _write(tmp_path, "grid", {"occupied": occupied}, attrs={"origin_mm": [10.0, 0.0, 0.0], "spacing_mm": 2.0})
    path = segments.record_run(str(tmp_path), {"grid": grid})
    pts = _positions(path, Paths.GRID_OCCUPIED)
    assert pts.shape == (98, 3)
    assert pts.min(axis=0).tolist() == [12.0, 2.0, 2.0] and pts.max(axis=0).tolist() == [20.0, 10.0, 10.0]
    core = (np.abs(pts - [16.0, 6.0, 6.0]) < 2.5).all(axis=1)
    assert not core.any()


def test_grid_without_its_placement_is_refused(tmp_path):
    grid = _write(tmp_path, "grid", {"occupied": np.ones((3, 3, 3), dtype=bool)})
    with pytest.raises(KeyError, match="origin_mm"):
        segments.record_run(str(tmp_path), {"grid": grid})
    assert not (tmp_path / "recording.rrd").exists() and not list(tmp_path.glob(".recording-*"))


def test_masks_that_disagree_with_their_intrinsics_are_refused(tmp_path):
    refs = build_run(tmp_path)
    masks = store.read_artifact(refs["masks"], ["masks"])["masks"]
    refs["masks"] = _write(tmp_path, "masks", {"masks": masks}, params={"other": 1},
                           attrs={"intrinsics": {"fx": 1.0, "fy": 1.0, "cx": 0.0, "cy": 0.0, "width": 640, "height": 480}})
    with pytest.raises(ValueError, match="intrinsics"):
        segments.record_run(str(tmp_path), refs)


# ---------------------------------------------------------------- per-stage segments


def _docs(path) -> list[dict]:
    return segments.segment_docs(path)


def test_assembly_writes_a_segment_per_artifact_and_holds_each_once(tmp_path):
    refs = build_run(tmp_path)
    path = segments.record_run(str(tmp_path), refs)
    artifacts = [r for v in refs.values() for r in (v if isinstance(v, list) else [v]) if isinstance(r, dict) and "hash" in r]
    for ref in artifacts:
        seg = segments.segment_path(ref)
        assert seg == Path(ref["path"]).with_suffix(".rrd") and seg.is_file()
        (doc,) = _docs(seg)
        assert (doc["stage"], doc["key"], doc["hash"]) == (ref["stage"], ref["key"], ref["hash"])
        assert doc["pid"] > 0
    held = [(d["stage"], d["key"]) for d in _docs(path)]
    assert sorted(held) == sorted({(r["stage"], r["key"]) for r in artifacts})
    # the part's segment holds the part, the greedy one its steps: each stage its own entities
    timelines, _ = read_back(segments.segment_path(refs["part"]))
    assert _e(Paths.PART) in timelines and not any(e.startswith(_e(Paths.SELECTED)) for e in timelines)
    timelines, _ = read_back(segments.segment_path(refs["select_greedy"]))
    assert Timelines.SELECTION_STEP in timelines[_e(Paths.faces_added("greedy"))]
    assert _e(Paths.PART) not in timelines


def test_existing_segments_are_reused_and_a_missing_one_is_rewritten(tmp_path):
    refs = build_run(tmp_path)
    first = read_back(segments.record_run(str(tmp_path), refs))
    segs = {p: p.stat().st_mtime_ns for p in (tmp_path / "artifacts").glob("*.rrd")}
    gone = segments.segment_path(refs["grid"])
    gone.unlink()
    again = read_back(segments.record_run(str(tmp_path), refs))
    assert again == first
    assert gone.is_file()
    assert all(p.stat().st_mtime_ns == t for p, t in segs.items() if p != gone)


def test_a_segment_logger_finds_what_its_stage_did_not_get_through_the_lineage(tmp_path):
    """The seeds stage gets only the samples; the part comes through the samples' lineage."""
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=5.0)
    part_arrays = {"vertices": np.asarray(mesh.vertices), "faces": np.asarray(mesh.faces, dtype=np.int64),
                   "face_area": np.asarray(mesh.area_faces), "face_centroid": np.asarray(mesh.triangles_center)}
    part = _write(tmp_path, "part", part_arrays)
    samples = _write(tmp_path, "samples", {"points": np.zeros((3, 3)), "face_index": np.array([0, 4, 7])},
                     inputs={"part": part["hash"]})
    seeds = _write(tmp_path, "seeds", {"seed_index": np.array([0, 4, 7])}, inputs={"samples": samples["hash"]})
    ctx = segments.Context({"samples": samples, "seeds": seeds})
    assert ctx.get("part") == part and ctx.get("grid") is None
    seg = segments.write_segment(seeds, ctx)
    np.testing.assert_allclose(_positions(seg, Paths.SEEDS), part_arrays["face_centroid"][[0, 4, 7]], rtol=1e-6)
    # without the lineage link the stage logs only its document
    lonely = _write(tmp_path, "seeds", {"seed_index": np.array([1])})
    timelines, _ = read_back(segments.write_segment(lonely, {}))
    assert _e(Paths.SEEDS) not in timelines and any(e.startswith(_e(Paths.META_STAGES)) for e in timelines)


def test_stage_hook_never_fails_a_stage(tmp_path, caplog):
    bad = {"stage": "grid", "key": "k" * 20, "path": str(tmp_path / "artifacts" / "grid-x.zarr"), "hash": "0" * 64}
    segments.stage_finished("grid", {"run_dir": str(tmp_path)}, bad)  # no artifact behind it
    assert "not written" in caplog.text
    assert not list(tmp_path.rglob("*.rrd"))


def test_check_segments_names_missing_and_foreign_segments(tmp_path):
    refs = build_run(tmp_path, with_later=False)
    segments.record_run(str(tmp_path), refs)
    lineage = {"artifacts": [{"task": r["stage"], "key": r["key"], "content_hash": r["hash"],
                              "path": str(Path(r["path"]).relative_to(tmp_path))}
                             for k, r in refs.items() if isinstance(r, dict)]}
    assert segments.check_segments(tmp_path, lineage) == []
    segments.segment_path(refs["seeds"]).unlink()
    import shutil

    shutil.copy(segments.segment_path(refs["part"]), segments.segment_path(refs["samples"]))
    problems = segments.check_segments(tmp_path, lineage)
    assert any(p.startswith("seeds") and "no recording segment" in p for p in problems), problems
    assert any(p.startswith("samples") and "0 documents" in p for p in problems), problems
