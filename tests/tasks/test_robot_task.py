"""The robot stages on a tmp run folder through ``.fn`` (no Prefect engine): reach round trip,
reachable-only visibility, the joint-space tour, its exports, the rolls, and its recording."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh
from rerun.chunk import RrdReader

from rerun_blueprints.paths import Paths, Timelines
from tasks import segments, store
from tasks._stops import selected_poses
from tasks.export import export_files_task
from tasks.part import load_part_task
from tasks.robot import LEG_STATUS_CODES, cell_for, reach_task, robot_tour_task
from tasks.selection_greedy import select_greedy_task
from tasks.viewpoints import check_validity_task, compute_poses_task, sample_surface_task, select_seeds_task
from tasks.visibility import assemble_visibility_task, cast_visibility_chunk_task, visibility_chunks
from viewplan.config import PlanConfig
from viewplan.constants import REASON_VALID, ROBOT_REASON_NAMES
from viewplan.robot.collision import motion_valid
from viewplan.robot.program import PROGRAM_SCHEMA
from viewplan.coverage.visibility import ViewCriteria

jsonschema = pytest.importorskip("jsonschema")


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict:
    """A 30 x 30 x 12 mm block with a 4 mm step, in the default UR5e cell, stage by stage."""
    tmp = tmp_path_factory.mktemp("robot")
    block = trimesh.creation.box(extents=(30, 30, 12))
    step = trimesh.creation.box(extents=(12, 30, 4), transform=trimesh.transformations.translation_matrix((9, 0, 8)))
    path = tmp / "stepped_block.stl"
    block.union(step, engine="manifold").export(path)
    # the robot stages' logic, not the candidates' density: no small-part floor (`sampling.min_candidates`)
    cfg = PlanConfig().updated(robot={"model": "ur5e"}, mesh={"max_edge_mm": 4.0}, sampling={"min_candidates": 0})
    cam, s = cfg.camera, cfg.sampling
    run_dir = str(tmp / "run")
    mesh = {**cfg.mesh.model_dump(), "max_edge_mm_resolved": cfg.resolved_max_edge_mm()}
    part = load_part_task.fn(run_dir, str(path), store.hash_file(path), mesh, cam.scan_distance_mm)
    samples = sample_surface_task.fn(run_dir, part, s.rule, s.seed_fraction, cfg.candidate_spacing(), cfg.seed)
    seeds = select_seeds_task.fn(run_dir, part, samples, s.rule)
    poses = compute_poses_task.fn(run_dir, part, seeds, cam.scan_distance_mm)
    validity = check_validity_task.fn(run_dir, part, seeds, poses, cam.sphere_radius_mm)
    criteria = ViewCriteria.from_camera(cam).__dict__
    chunks = [cast_visibility_chunk_task.fn(run_dir, part, poses, validity, span, criteria)
              for span in visibility_chunks(validity["meta"]["valid"], 40)]
    robot = cfg.robot.model_dump()
    reach = reach_task.fn(run_dir, part, poses, validity, robot, cam.fov_h_deg, cam.fov_v_deg)
    vis_all = assemble_visibility_task.fn(run_dir, part, validity, chunks)
    vis = assemble_visibility_task.fn(run_dir, part, validity, chunks, reach)
    greedy = select_greedy_task.fn(run_dir, part, vis)
    k = int(store.read_attrs(greedy)["attrs"]["count"])
    # a Cartesian tour in selection order (the tour stage is tested elsewhere)
    tour = store.write_artifact(run_dir, "tour", "selection-order", {"order": np.arange(k, dtype=np.int64)})
    rt = robot_tour_task.fn(run_dir, part, vis, greedy, tour, reach, robot)
    exports = export_files_task.fn(run_dir, None, None, rt)
    return {"cfg": cfg, "run_dir": run_dir, "part": part, "poses": poses, "validity": validity, "reach": reach,
            "vis_all": vis_all, "vis": vis, "selection": greedy, "tour": tour, "robot_tour": rt, "exports": exports,
            "chunks": chunks}


def test_reach_round_trip(run):
    a = store.read_artifact(run["reach"])
    v = store.read_artifact(run["validity"], ["reason", "valid_index"])
    p = v["valid_index"].size
    c = a["reason"].shape[1]
    assert c == 4 * 8  # square field of view: four rolls, eight IK branches
    assert a["q"].shape == (p, c, 6) and a["reason"].dtype == np.uint8
    assert np.array_equal(a["candidate"], v["valid_index"])
    assert np.array_equal(a["reachable"], (a["reason"] == REASON_VALID).any(axis=1))
    assert set(np.unique(a["reason"])) <= set(ROBOT_REASON_NAMES)
    # every valid configuration has finite joints; the candidates' reason carries the reach reason
    assert np.isfinite(a["q"][a["reason"] == REASON_VALID]).all()
    assert np.array_equal(a["candidate_reason"][v["valid_index"]], a["best_reason"])
    others = np.setdiff1d(np.arange(v["reason"].size), v["valid_index"])
    assert np.array_equal(a["candidate_reason"][others], v["reason"][others])
    attrs = store.read_attrs(run["reach"])
    assert attrs["attrs"]["reachable"] == int(a["reachable"].sum()) and 0 < attrs["attrs"]["reachable"] < p
    assert attrs["lineage"]["inputs"]["validity"] == run["validity"]["hash"]
    assert store.verify_artifact(run["reach"], deep=True)


def test_visibility_keeps_reachable_viewpoints_only(run):
    reach = store.read_artifact(run["reach"], ["candidate", "reachable"])
    cand = store.read_artifact(run["vis"], ["viewpoint_candidate"])["viewpoint_candidate"]
    assert np.array_equal(cand, reach["candidate"][reach["reachable"]])
    from tasks._io import load_measurable

    full = load_measurable(run["vis_all"]).tocsc()
    kept = load_measurable(run["vis"]).tocsc()
    cols = np.flatnonzero(reach["reachable"])
    assert (abs(full[:, cols] - kept) != 0).nnz == 0  # the same columns, nothing else
    assert store.read_attrs(run["vis"])["attrs"]["nnz"] == kept.nnz


def test_robot_tour_legs_rechecked_and_rolls(run):
    a = store.read_artifact(run["robot_tour"])
    attrs = store.read_attrs(run["robot_tour"])["attrs"]
    k = store.read_artifact(run["selection"], ["selected_index"])["selected_index"].size
    assert sorted(a["order"].tolist()) == list(range(k))
    assert attrs["unplannable_legs"] == 0 and attrs["recheck_failed_legs"] == 0
    cell = cell_for(run["part"], run["cfg"].robot.model_dump())
    ip = a["waypoint_indptr"]
    for li in range(ip.size - 1):
        wp = a["waypoints"][ip[li] : ip[li + 1]]
        assert a["leg_status"][li] != LEG_STATUS_CODES["failed"]
        for w0, w1 in zip(wp[:-1], wp[1:]):
            assert motion_valid(cell, w0, w1, resolution_deg=1.0)[0]  # against part, table, boxes, itself
    assert attrs["cycle_time_s"] == pytest.approx(attrs["motion_time_s"] + attrs["dwell_s"])
    assert attrs["cycle_time_s"] <= attrs["cartesian_dp_cycle_time_s"] + 1e-9 or attrs["replanned_legs"] > 0
    # the roll per selected viewpoint is the chosen configuration's, and the poses carry it
    reach = store.read_artifact(run["reach"], ["config_roll_deg"])
    roll = np.zeros(k)
    roll[a["order"]] = reach["config_roll_deg"][a["config_index"]]
    assert np.array_equal(a["roll_deg"], roll)
    plain = selected_poses(run["poses"], run["vis"], run["selection"])
    rolled = selected_poses(run["poses"], run["vis"], run["selection"], run["robot_tour"])
    for T0, T1, r in zip(plain, rolled, roll):
        assert np.allclose(T1[:3, 2], T0[:3, 2]) and np.allclose(T1[:3, 3], T0[:3, 3])  # same axis and origin
        cos = float(T0[:3, 0] @ T1[:3, 0])
        assert cos == pytest.approx(math.cos(math.radians(r)), abs=1e-9)


_NUM = r"-?\d+\.\d+"
_MOVEJ = re.compile(rf"^  movej\(\[({_NUM}), ({_NUM}), ({_NUM}), ({_NUM}), ({_NUM}), ({_NUM})\], a=({_NUM}), v=({_NUM})\)$")


def test_exports_validate(run):
    folder = Path(run["run_dir"])
    doc = json.loads((folder / "robot_program.json").read_text())
    jsonschema.validate(doc, PROGRAM_SCHEMA)
    ids = store.read_artifact(run["robot_tour"], ["viewpoint_id"])["viewpoint_id"]
    assert [s["viewpoint_id"] for s in doc["stops"]] == ids.tolist()
    script = (folder / "program.script").read_text().splitlines()
    moves = [ln for ln in script if "movej" in ln]
    assert moves and all(_MOVEJ.match(ln) for ln in moves)
    assert all(math.isfinite(float(x)) for ln in moves for x in _MOVEJ.match(ln).groups())
    trigger = run["cfg"].robot.trigger_line
    assert sum(ln.strip() == trigger for ln in script) == len(doc["stops"])
    rows = (folder / "robot_program.csv").read_text().splitlines()
    assert rows[0].startswith("leg,waypoint,stop,viewpoint_id,time_s,q1_rad")
    # one row per waypoint of every leg (the tour starts and ends at the default home)
    assert doc["robot"]["home_joints_rad"] is not None
    assert len(rows) - 1 == len(store.read_artifact(run["robot_tour"], ["waypoints"])["waypoints"])


def test_recording_segments(run):
    refs = {k: run[k] for k in ("part", "poses", "reach", "selection", "tour", "robot_tour")}
    refs["visibility"] = run["vis"]
    entities: dict[str, set[str]] = {}
    for stage in ("reach", "robot_tour"):
        path = segments.write_segment(run[stage], segments.Context(dict(refs), run["run_dir"]))
        for chunk in RrdReader(path).stream():
            entities.setdefault(chunk.entity_path, set()).update(chunk.timeline_names)
    assert Timelines.ROBOT_TIME in entities["/" + Paths.ROBOT_ARM]
    assert "/" + Paths.ROBOT_REACH in entities and "/" + Paths.ROBOT_BASE in entities
    best = store.read_artifact(run["reach"], ["best_reason"])["best_reason"]
    for code in np.unique(best[best != REASON_VALID]):
        assert "/" + Paths.rejected(ROBOT_REASON_NAMES[int(code)]) in entities
    assert Timelines.ROBOT_TIME in entities["/" + Paths.robot_joint(0)]


def test_a_bottom_the_table_hides_gets_a_second_setup_whose_program_measures_it(run):
    """Setups: the block's bottom rests on the table; a further setup measures it, and its
    program is planned and re-checked in that setup's own cell."""
    from tasks.setups import setup_robot, setup_tour_task, setups_task

    from flows.plan import setup_alternatives

    cam, robot = run["cfg"].camera, run["cfg"].robot.model_dump()
    setups = setups_task.fn(run["run_dir"], run["part"], run["poses"], run["validity"], run["chunks"], run["vis"],
                            run["robot_tour"], robot, [cam.fov_h_deg, cam.fov_v_deg],
                            alternatives=setup_alternatives(run["cfg"]))
    run["setups"] = setups
    a = store.read_attrs(setups)["attrs"]
    arr = store.read_artifact(setups)
    assert len(a["opened"]) >= 2 and a["opened"][0]["label"] == "as given"
    area = store.read_attrs(run["vis"])["attrs"]["area_mm2"]
    no_arm = store.read_attrs(run["vis_all"])["attrs"]["measurable_area_mm2"]
    first = store.read_attrs(run["vis"])["attrs"]["measurable_area_mm2"]
    # the setups add what the first leaves, never more than the plan without the arm measures
    assert a["measured_area_fraction"] * area > first + 1.0
    assert a["measured_area_fraction"] * area <= no_arm + 1e-6
    # nor more than the tool-limited bound of any setup, which counts the setups' arm alternatives too
    candidates_bound = store.read_attrs(run["vis"])["attrs"]["tool_limited_any_setup_area_mm2"]
    assert a["measured_area_fraction"] * area <= a["tool_limited_any_setup_area_mm2"] + 1e-6
    assert candidates_bound - 1e-6 <= a["tool_limited_any_setup_area_mm2"] <= no_arm + 1e-6
    # the bottom (faces facing -z in the part frame) is measured by a further setup, not by the first
    from tasks._io import load_mesh

    part_mesh = load_mesh(run["part"])
    bottom = part_mesh.face_normals[:, 2] < -0.99
    covered = arr["covered_face"]
    assert not covered[0][bottom].any() and covered[1:, bottom].any(axis=0).mean() > 0.9
    # setup 2's program: planned and re-checked in its own cell, one stop per viewpoint
    rpy = setups["meta"]["part_rpy_deg"][1]
    rt2 = setup_tour_task.fn(run["run_dir"], run["part"], setups, 1, setup_robot(robot, rpy))
    t = store.read_attrs(rt2)["attrs"]
    assert t["setup"] == 2 and t["recheck_failed_legs"] == 0 and t["stops"] == a["opened"][1]["viewpoints"]
    doc = json.loads(store.read_artifact(rt2, ["program_json"])["program_json"].tobytes())
    jsonschema.validate(doc, PROGRAM_SCHEMA)
    assert doc["setup"]["index"] == 2 and np.allclose(doc["setup"]["part_rpy_deg"], rpy)
    cell = cell_for(run["part"], setup_robot(robot, rpy))
    assert np.allclose(np.asarray(doc["T_base_part_mm"]), cell.T_base_part)
    with pytest.raises(ValueError, match="rests at rpy"):
        setup_tour_task.fn(run["run_dir"], run["part"], setups, 1, robot)
    run["setup_tour_2"] = rt2


def test_the_bound_of_any_setup_counts_what_the_setups_arm_alternatives_measure(run):
    """An arm alternative made in a further setup is a pose the candidates never held: what it measures
    enters the tool-limited bound, so the measured area with setups stays below the bound."""
    from tasks.coverage_samples import read_units
    from tasks._io import load_mesh
    from tasks.setups import _any_setup_bound

    vis = store.read_artifact(run["vis"], ["measurable_unit", "part_free_measurable_unit"])
    units = read_units(run["part"], None, load_mesh(run["part"]))["area"].size
    before = _any_setup_bound(run["vis"], [], units)
    assert np.array_equal(before, vis["measurable_unit"] | vis["part_free_measurable_unit"])
    beyond = np.flatnonzero(~before)
    assert beyond.size  # the table hides the bottom from every candidate of the first setup
    offer = {"units": [beyond[:3], beyond[3:5]], "alternative": np.array([True, True])}
    after = _any_setup_bound(run["vis"], [offer], units)
    assert after[beyond[:5]].all() and np.array_equal(after & ~before, np.isin(np.arange(units), beyond[:5]))


def test_further_setups_get_arm_alternatives_made_in_their_own_cells(run):
    """Arm alternatives in every offered setup: each kept one is a new pose the arm takes in that
    setup, measuring what it records; the setups then measure at least what they measure without."""
    from flows.plan import setup_alternatives
    from tasks.setups import setups_task
    from tasks.visibility import chunk_stream, measure_poses

    if "setups" not in run:
        pytest.skip("needs the setups of the test before")
    cam, robot, setups = run["cfg"].camera, run["cfg"].robot.model_dump(), run["setups"]
    a, attrs = store.read_artifact(setups), store.read_attrs(setups)["attrs"]
    made = [o["alternatives"] for o in attrs["offered"][1:] if o["alternatives"] is not None]
    assert made and all(m["kept"] <= m["points"] for m in made)
    alt = a["viewpoint_alternative"]
    assert alt.any() and sum(o["arm_alternatives"] or 0 for o in attrs["opened"]) == int(alt.sum())
    n_poses = store.read_artifact(run["poses"], ["poses"])["poses"].shape[0]
    assert (a["viewpoint_row"][alt] == -1).all() and (a["viewpoint_candidate"][alt] >= n_poses).all()
    assert (a["reason"] == REASON_VALID).any(axis=1).all()
    uptr, units = a["viewpoint_unit_indptr"], a["viewpoint_unit"]
    indptr, indices = measure_poses(run["part"], a["viewpoint_pose"][alt],
                                    ViewCriteria.from_camera(cam).__dict__)
    for j, i in enumerate(np.flatnonzero(alt)):
        assert np.array_equal(np.sort(indices[indptr[j]:indptr[j + 1]]), np.sort(units[uptr[i]:uptr[i + 1]]))
    rows = [seg for p, ix in chunk_stream(run["chunks"])() for seg in np.split(ix, p[1:-1])]
    pose = store.read_artifact(run["poses"], ["poses"])["poses"]
    for i in np.flatnonzero(~alt):
        assert np.array_equal(np.sort(rows[a["viewpoint_row"][i]]), np.sort(units[uptr[i]:uptr[i + 1]]))
        assert np.array_equal(a["viewpoint_pose"][i], pose[a["viewpoint_candidate"][i]])
    without = setups_task.fn(run["run_dir"], run["part"], run["poses"], run["validity"], run["chunks"], run["vis"],
                             run["robot_tour"], robot, [cam.fov_h_deg, cam.fov_v_deg])
    assert not store.read_artifact(without)["viewpoint_alternative"].any()
    assert attrs["measured_area_fraction"] >= store.read_attrs(without)["attrs"]["measured_area_fraction"] - 1e-12
    assert setup_alternatives(run["cfg"].updated(robot={"model": "ur5e", "alternatives": "none"})) is None


def test_every_setup_has_its_tool_path_and_masks_in_its_program_order(run):
    """A further setup's tool path visits its program's stops in order, clear of the part; its masks
    are what each stop's viewpoint measures; both land in setup_2/ beside its program."""
    from PIL import Image

    from tasks.grid import build_grid_task
    from tasks.setup_outputs import setup_masks_task, setup_stops, setup_toolpath_task

    if "setup_tour_2" not in run:
        pytest.skip("needs the second setup of the test before")
    cfg, setups, rt2 = run["cfg"], run["setups"], run["setup_tour_2"]
    cam = cfg.camera
    grid = build_grid_task.fn(run["run_dir"], run["part"], 40, cam.scan_distance_mm, cfg.clearance_mm)
    path = setup_toolpath_task.fn(run["run_dir"], run["part"], grid, setups, rt2, True)
    masks = setup_masks_task.fn(run["run_dir"], run["part"], run["vis"], setups, rt2, cfg.masks.model_dump(),
                                cam.fov_h_deg, cam.fov_v_deg)
    stops = setup_stops(setups, rt2)
    order, k = stops["order"], stops["order"].size
    doc = json.loads(store.read_artifact(path, ["toolpath_json"])["toolpath_json"].tobytes())
    assert store.read_attrs(path)["attrs"]["setup"] == 2 and store.read_attrs(path)["attrs"]["legs_below_clearance"] == 0
    # the program's stops, in its order, each camera as the program's stop takes it (its roll)
    program = json.loads(store.read_artifact(rt2, ["program_json"])["program_json"].tobytes())
    assert [s["viewpoint_id"] for s in doc["stops"]] == [int(stops["viewpoint_id"][i]) for i in order]
    assert [s["viewpoint_id"] for s in doc["stops"]] == [int(s["viewpoint_id"]) for s in program["stops"]]
    cell = cell_for(run["part"], setup_robot_of(run, setups))
    T_part_base = np.linalg.inv(cell.T_base_part)
    for s, p in zip(doc["stops"], program["stops"]):
        T_base = np.asarray(p["camera_pose_base_mm"], float)
        assert np.allclose(np.asarray(s["matrix"], float), T_part_base @ T_base, atol=1e-6)
    a = store.read_artifact(masks)
    assert a["masks"].shape[0] == k and a["masks"].reshape(k, -1).any(axis=1).all()
    assert a["viewpoint_id"].tolist() == [int(stops["viewpoint_id"][i]) for i in order]
    out = export_files_task.fn(run["run_dir"], None, None, [run["robot_tour"], rt2], None,
                               [{"toolpath": path, "masks": masks}])
    folder = Path(run["run_dir"]) / "setup_2"
    files = out["robot_setup_files"][1]
    assert files["toolpath"] == str(folder / "toolpath.json") and files["masks"] == k
    assert json.loads((folder / "toolpath.json").read_text()) == doc
    pngs = sorted((folder / "masks").glob("stop*_vp*.png"))
    assert len(pngs) == k and np.array_equal(np.asarray(Image.open(pngs[0])) > 0, a["masks"][0])
    assert out["robot_setup_files"][0].get("toolpath") is None  # the first setup's are at the top
    # a later plan of one setup leaves no stale setup files
    export_files_task.fn(run["run_dir"], None, None, [run["robot_tour"]])
    assert not folder.exists()
    # the recording: setup 2's arm on a timeline of its own, in its own base's subtree
    refs = {k: run[k] for k in ("part", "poses", "reach")}
    rrd = segments.write_segment(rt2, segments.Context({**refs, "robot_tour": rt2}, run["run_dir"]))
    entities: dict[str, set[str]] = {}
    for chunk in RrdReader(rrd).stream():
        entities.setdefault(chunk.entity_path, set()).update(chunk.timeline_names)
    assert entities["/world/setups/setup_2/base/arm"] == {Timelines.robot_setup_time(2)} == {"robot_time_setup_2"}
    assert not any(Timelines.ROBOT_TIME in t for t in entities.values())
    seg = segments.write_segment(path, segments.Context({**refs, "robot_tour": rt2}, run["run_dir"]))
    logged = {str(c.entity_path) for c in RrdReader(seg).stream()}
    assert {"/" + Paths.setup_toolpath(2), "/" + Paths.setup_toolpath(2) + "/stops"} <= logged


def setup_robot_of(run, setups) -> dict:
    from tasks.setups import setup_robot

    return setup_robot(run["cfg"].robot.model_dump(), setups["meta"]["part_rpy_deg"][1])


def test_programs_of_a_real_plan_read_back_and_replay(run, tmp_path):
    """The export's programs per format, and ``write_run_programs`` adding one to the run without planning."""
    from tests.core.robot.test_robot_post import _expected_moves, _fk_m, read_ros2, read_urscript
    from tasks.programs import write_run_programs

    robot = {**run["cfg"].robot.model_dump(), "program_formats": ("urscript", "ros2", "json")}
    out = export_files_task.fn(run["run_dir"], None, None, run["robot_tour"],
                               {"robot": robot, "part_path": "/x/Pièce \"A\" 1.stl"})
    folder = Path(run["run_dir"]) / "setup_1"
    assert set(out["robot_setup_files"][0]["programs"]) == {"urscript", "ros2", "json"}
    assert not (folder / "robot_program.csv").exists() and not (Path(run["run_dir"]) / "robot_program.csv").exists()
    doc = json.loads((folder / "robot_program.json").read_text())
    expected = _expected_moves(doc)
    script = (folder / "program.script").read_text()
    assert "Piece A 1: setup 1" in script and script.isascii()
    for reader, files in ((read_urscript, {"program.script": script}),
                          (read_ros2, {"trajectory.yaml": (folder / "ros2" / "trajectory.yaml").read_text()})):
        moves = [np.asarray(v) for k, v in reader(files) if k == "move"]
        assert len(moves) == len(expected) and np.allclose(moves, expected, atol=5e-9)
    for s in doc["stops"]:  # every stop's joints replay through ur-analytic-ik to its camera pose
        T = _fk_m("ur5e", np.asarray(s["joints_rad"]))
        T[:3, 3] *= 1000.0
        cam = T @ np.asarray(doc["robot"]["T_flange_cam_mm"])
        assert np.linalg.norm(cam[:3, 3] - np.asarray(s["camera_pose_base_mm"])[:3, 3]) < 0.01
    written = write_run_programs(run["run_dir"], ["csv"])
    assert (folder / "robot_program.csv").is_file() and list(written) == [1]
    assert (folder / "ros2" / "trajectory.yaml").is_file()  # another format stays
    with pytest.raises(ValueError, match="KRL is for KUKA arms"):
        write_run_programs(run["run_dir"], ["krl"])
    from viewplan.errors import InputError

    with pytest.raises(InputError, match="no setup_"):
        write_run_programs(tmp_path, ["ros2"])
    export_files_task.fn(run["run_dir"], None, None, run["robot_tour"],
                         {"robot": run["cfg"].robot.model_dump(), "part_path": "p.stl"})
    assert not (folder / "ros2").exists() and (folder / "robot_program.csv").is_file()  # back to the defaults


def test_a_home_that_collides_is_refused_naming_the_setting():
    from tasks.robot import _home_q
    from viewplan.errors import InputError
    from viewplan.robot.config import RobotConfig, build_cell

    mesh = trimesh.creation.box(extents=(400, 400, 400))
    config = RobotConfig(model="ur5e", home_joints_deg=(0, 0, 0, 0, 0, 0))  # stretched out through the part
    cell = build_cell(config, mesh.vertices, mesh.faces)
    with pytest.raises(InputError, match="robot.home_joints_deg"):
        _home_q(config, cell)
    fanuc = RobotConfig(model="m10ia", home_joints_deg=(0, 30, -20, 0, -90, 0))
    small = trimesh.creation.box(extents=(50, 50, 50))
    q = _home_q(fanuc, build_cell(fanuc, small.vertices, small.faces))
    assert np.allclose(np.degrees(q), (0, 30, 10, 0, -90, 0))  # FANUC's J3 against the horizontal: q3 = J2 + J3
