"""End to end with a robot cell: the demo part planned for a UR5e through the Prefect flow, then cached (through
the flow, then from the plan's record)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from tests.flows.conftest import run_cli
from flows.cli import CACHED_LINE
from tests.flows.test_plan_flow import FAST_SELECTION, _rerun_without_a_server, _states, _without_wall_time

ROBOT_STAGES = ["reach", "reach_topup", "visibility", "select_greedy", "selection", "tour", "robot_tour", "setups",
                "toolpath", "masks", "setup_toolpath", "setup_masks", "setup_views"]
_NUM = r"-?\d+\.\d+"
_MOVEJ = re.compile(rf"^  movej\(\[({_NUM}), ({_NUM}), ({_NUM}), ({_NUM}), ({_NUM}), ({_NUM})\], a=({_NUM}), v=({_NUM})\)$")


@pytest.mark.slow
def test_robot_plan_then_cached_rerun(tmp_path, demo_part, prefect_server):
    jsonschema = pytest.importorskip("jsonschema")
    out, state = tmp_path / "runs", tmp_path / "prefect"
    # the program's form, not the candidates' density: the demo part's candidates without the small-part
    # floor, the small plan's grid, colony and masks
    small = FAST_SELECTION + ("[masks]\nwidth_px = 64\nheight_px = 48\n[sampling]\nmin_candidates = 0\n"
                              "[grid]\npoints_per_axis = 64\n[tour]\niterations = 40\n")
    cfg = tmp_path / "robot.toml"
    cfg.write_text(small + '[robot]\nmodel = "ur5e"\n')
    first = run_cli(["plan", str(demo_part), "--out", str(out), "--config", str(cfg)], state, api_url=prefect_server)
    assert first.returncode == 0, first.stderr[-3000:]
    states = _states(first.stderr + first.stdout)
    assert not {s: states.get(s) for s in ROBOT_STAGES if states.get(s) != {"Completed"}}
    assert "robot cycle time" in first.stdout

    (run_dir,) = [p for p in out.iterdir() if not p.name.startswith(".")]
    summary = json.loads((run_dir / "summary.json").read_text())
    robot = summary["robot"]
    for key in ("model", "reachable_viewpoints", "cycle_time_s", "motion_time_s", "dwell_s", "replanned_legs",
                "unplannable_legs", "robot_program", "robot_script", "reach_seconds", "rejected"):
        assert key in robot, key
    assert robot["model"] == "ur5e" and robot["unplannable_legs"] == 0
    assert robot["reachable_viewpoints"] == summary["valid_viewpoints"]  # selection saw reachable ones only
    assert robot["cycle_time_s"] == pytest.approx(robot["motion_time_s"] + robot["dwell_s"])

    # robot_program.json validates; URScript passes the grammar check
    from viewplan.robot.program import PROGRAM_SCHEMA

    doc = json.loads(Path(robot["robot_program"]).read_text())
    jsonschema.validate(doc, PROGRAM_SCHEMA)
    assert len(doc["stops"]) == summary["selected_count"]
    lines = Path(robot["robot_script"]).read_text().splitlines()
    name = re.fullmatch(r"def (\w+)\(\):", lines[0]).group(1)  # named for the part and setup
    assert name == f"{demo_part.stem}_s1" and lines[-1] == f"{name}()"
    assert "setup 1" in next(ln for ln in lines if "popup(" in ln)  # the setup message comes first
    moves = [ln for ln in lines if "movej" in ln]
    assert moves and all(_MOVEJ.match(ln) for ln in moves)
    assert all(math.isfinite(float(x)) for ln in moves for x in _MOVEJ.match(ln).groups())
    assert sum(ln.strip() == "set_standard_digital_out(0, True)" for ln in lines) == len(doc["stops"])

    # every exported leg re-checked against the part and the table at 1 deg
    import trimesh

    from viewplan.config import load_config
    from viewplan.robot.collision import motion_valid
    from viewplan.robot.config import build_cell

    part = trimesh.load(demo_part, force="mesh")
    cell = build_cell(load_config(cfg).robot, part.vertices, part.faces)
    legs = [s["leg"] for s in doc["stops"] if s["leg"] is not None] + [doc["closing_leg"]]
    for leg in legs:
        wp = np.asarray(leg["waypoints_rad"])
        for w0, w1 in zip(wp[:-1], wp[1:]):
            assert motion_valid(cell, w0, w1, resolution_deg=1.0)[0]
    assert (run_dir / "robot_program.csv").is_file()
    assert len(list((run_dir / "masks").glob("stop*_vp*.png"))) == summary["selected_count"]

    _check_setups(robot, summary, demo_part, cfg, jsonschema, PROGRAM_SCHEMA)
    for k in range(2, len(robot["setups"]["per_setup"]) + 1):  # each further setup: its tool path and masks
        folder = run_dir / f"setup_{k}"
        program = json.loads((folder / "robot_program.json").read_text())
        path = json.loads((folder / "toolpath.json").read_text())
        assert [s["viewpoint_id"] for s in path["stops"]] == [s["viewpoint_id"] for s in program["stops"]]
        assert len(list((folder / "masks").glob("stop*_vp*.png"))) == len(program["stops"])
        assert len(list((folder / "views").glob("stop*_vp*.png"))) == len(program["stops"])
    # the recording shows each further setup's program in its own subtree, on robot_time
    from rerun.chunk import RrdReader

    entities: dict[str, set] = {}
    for chunk in RrdReader(str(run_dir / "recording.rrd")).stream():
        entities.setdefault(str(chunk.entity_path), set()).update(chunk.timeline_names)
    assert entities["/world/setups/setup_2/base/arm"] == {"robot_time_setup_2"}  # a timeline of its own

    # another format for the finished run, without planning: every setup gets it; a KUKA program is refused
    extra = run_cli(["program", str(run_dir), "--format", "ros2"], state, api_url=prefect_server)
    assert extra.returncode == 0, extra.stderr[-3000:]
    assert all((Path(r["program_dir"]) / "ros2" / "trajectory.yaml").is_file() for r in robot["setups"]["per_setup"])
    assert "setup 2 ros2:" in extra.stdout
    wrong = run_cli(["program", str(run_dir), "--format", "krl"], state, api_url=prefect_server)
    assert wrong.returncode == 2 and "KRL is for KUKA arms" in wrong.stderr
    assert not (run_dir / "setup_1" / "krl").exists()

    # the same cell from the --robot shortcut: everything cached
    plain = tmp_path / "plain.toml"
    plain.write_text(small)
    second = run_cli(["plan", str(demo_part), "--out", str(out), "--config", str(plain), "--robot", "ur5e"], state,
                     api_url=prefect_server)
    assert second.returncode == 0, second.stderr[-3000:]
    states2 = _states(second.stderr + second.stdout)
    assert not {s: states2.get(s) for s in ROBOT_STAGES if states2.get(s) != {"Cached"}}
    assert json.loads((run_dir / "summary.json").read_text())["robot"]["cycle_time_s"] == robot["cycle_time_s"]

    # once more without a server of the user's: the arm's plan of several setups answered from its record,
    # with the flow's table and summary.json
    flowed = (run_dir / "summary.json").read_bytes()
    third, prefect_imported = _rerun_without_a_server(
        ["plan", str(demo_part), "--out", str(out), "--config", str(plain), "--robot", "ur5e"], tmp_path)
    assert third.returncode == 0 and not prefect_imported, third.stderr[-3000:]
    assert CACHED_LINE in third.stderr and "robot cycle time" in third.stdout
    assert _without_wall_time(third.stdout) == _without_wall_time(second.stdout)
    assert (run_dir / "summary.json").read_bytes() == flowed


def _check_setups(robot: dict, summary: dict, demo_part: Path, cfg: Path, jsonschema, schema) -> None:
    """The demo part's bottom is on the table: further setups measure it, each its own checked program."""
    import trimesh

    from viewplan.config import load_config
    from viewplan.robot.collision import motion_valid
    from viewplan.robot.config import build_cell

    setups = robot["setups"]
    rows = setups["per_setup"]
    assert len(rows) >= 2 and rows[0]["label"] == "as given"
    first = robot["measurable_area_fraction"]
    assert first < setups["measured_area_fraction"] <= robot["no_arm_measurable_area_fraction"] + 1e-9
    assert setups["measured_area_fraction"] == pytest.approx(sum(r["area_added_fraction"] for r in rows))
    assert setups["total_time_s"] == pytest.approx(sum(r["cycle_time_s"] for r in rows)
                                                   + setups["setup_cost_s"] * (len(rows) - 1))
    assert robot["tool_limited_any_setup_area_fraction"] >= setups["measured_area_fraction"] - 1e-9
    part = trimesh.load(demo_part, force="mesh")
    base = load_config(cfg).robot
    uik = pytest.importorskip("ur_analytic_ik")
    for row in rows:
        folder = Path(row["program_dir"])
        doc = json.loads((folder / "robot_program.json").read_text())
        jsonschema.validate(doc, schema)
        assert doc["setup"]["index"] == row["setup"] and len(doc["stops"]) == row["viewpoints"]
        assert (folder / "setup_sheet.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        # every leg re-checked against the part and the table in this setup's pose
        cell = build_cell(base.model_copy(update={"part_rpy_deg": tuple(doc["setup"]["part_rpy_deg"])}),
                          part.vertices, part.faces)
        assert np.allclose(cell.T_base_part, np.asarray(doc["T_base_part_mm"]), atol=1e-6)
        legs = [st["leg"] for st in doc["stops"] if st["leg"] is not None] + [doc["closing_leg"]]
        for leg in legs:
            wp = np.asarray(leg["waypoints_rad"])
            assert all(motion_valid(cell, w0, w1, resolution_deg=1.0)[0] for w0, w1 in zip(wp[:-1], wp[1:]))
        # the program replays to its own camera poses through an independent FK
        for st in doc["stops"]:
            T = np.asarray(uik.ur5e.forward_kinematics(*st["joints_rad"][:6]))
            T[:3, 3] *= 1000.0
            assert np.allclose(T, np.asarray(st["flange_pose_base_mm"]), atol=1e-6)
            assert np.allclose(T @ cell.tool.T_flange_cam, np.asarray(st["camera_pose_base_mm"]), atol=1e-6)
