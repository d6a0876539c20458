"""Legs, replanning and the exports: every leg re-checked, URScript grammar, JSON Schema, CSV."""

import json
import math
import re

import numpy as np
import pytest
import trimesh

from viewplan.robot.collision import REASON_VALID, motion_valid, state_reasons
from viewplan.robot.config import BoxConfig, RobotConfig, build_cell
from viewplan.robot.motion import plan_leg, plan_legs
from viewplan.robot.pipeline import plan_robot_tour, reach_configs
from viewplan.robot.program import PROGRAM_SCHEMA, build_program, program_csv, program_json, program_urscript
from viewplan.robot.reach import compute_reach

jsonschema = pytest.importorskip("jsonschema")


def _poses_on_box(mesh, n, standoff_mm=20.0, seed=0):
    pts, fi = trimesh.sample.sample_surface_even(mesh, n, seed=seed)
    nrm = mesh.face_normals[fi]
    z = -nrm
    x = np.cross(z, [0.3, 0.5, 0.8])
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    T = np.tile(np.eye(4), (len(pts), 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = x, np.cross(z, x), z, pts + nrm * standoff_mm
    return T


@pytest.fixture(scope="module")
def planned():
    mesh = trimesh.creation.box(extents=(150, 150, 150))
    cfg = RobotConfig(model="ur5e")
    cell = build_cell(cfg, mesh.vertices, mesh.faces)
    T = _poses_on_box(mesh, 200)
    reach = compute_reach(cell, T, (0.0, 90.0, 180.0, 270.0))
    index = np.flatnonzero(reach.reachable)[::6][:16]
    configs, valid = reach_configs(reach, index, turntable=False)
    tour = plan_robot_tour(cell, configs, valid, index, dwell_s=cfg.dwell_s, closed=True)
    return cfg, cell, reach, tour


def test_reach_reasons_on_the_default_cell(planned):
    _, cell, reach, _ = planned
    assert reach.q.shape == (200, 32, 6) and reach.reason.shape == (200, 32)
    # bottom-face poses look up from under the table: their camera body hits it
    assert 0.2 < reach.reachable.mean() < 1.0
    assert set(np.unique(reach.best_reason).tolist()) <= {0, 4, 5, 6, 7, 8}
    assert np.array_equal(reach.valid_count > 0, reach.best_reason == 0)
    # every valid configuration passes the state checker on its own
    i, c = np.nonzero(reach.valid)
    assert np.all(state_reasons(cell, reach.q[i, c]) == REASON_VALID)


def test_every_leg_rechecked_at_the_resolution(planned):
    _, cell, _, tour = planned
    assert tour.program["totals"]["unplannable_legs"] == 0
    for leg in tour.legs:
        assert leg.status != "failed"
        for w0, w1 in zip(leg.waypoints[:-1], leg.waypoints[1:]):
            assert motion_valid(cell, w0, w1, resolution_deg=1.0)[0]
    # real times enter the cycle time
    assert math.isclose(tour.chosen.motion_time_s, sum(leg.time_s for leg in tour.legs))
    assert tour.chosen.cycle_time_s == pytest.approx(tour.chosen.motion_time_s + 0.5 * len(tour.stops_q))
    assert tour.joint_space.cycle_time_s <= tour.cartesian_dp.cycle_time_s + 1e-9


def test_blocked_leg_is_replanned_and_checked():
    mesh = trimesh.creation.box(extents=(50, 50, 50))
    box = BoxConfig(min_mm=(-30, -700, 100), max_mm=(30, -300, 260))
    cell = build_cell(RobotConfig(model="ur5e", keep_out=(box,)), mesh.vertices, mesh.faces)
    q0 = np.zeros(6)
    q1 = np.array([math.pi, 0, 0, 0, 0, 0])
    assert not motion_valid(cell, q0, q1)[0]
    leg = plan_leg(cell, q0, q1, seed=3, iterations=2000)
    assert leg.status in ("retract", "rrt")
    assert np.allclose(leg.waypoints[0], q0) and np.allclose(leg.waypoints[-1], q1)
    for w0, w1 in zip(leg.waypoints[:-1], leg.waypoints[1:]):
        assert motion_valid(cell, w0, w1)[0]
    again = plan_leg(cell, q0, q1, seed=3, iterations=2000)
    assert np.array_equal(leg.waypoints, again.waypoints)  # deterministic
    # an end that is itself in collision: reported, never dropped
    bad = np.array([math.pi / 2, 0, 0, 0, 0, 0])  # the upper arm inside the box
    legs = plan_legs(cell, np.stack([q0, bad]), closed=False)
    assert legs[0].status == "failed" and len(legs) == 1
    prog = build_program(cell, np.array([7, 9]), np.stack([q0, bad]), legs, closed=False, dwell_s=0.2)
    assert prog["totals"]["unplannable_legs"] == 1
    jsonschema.validate(prog, PROGRAM_SCHEMA)
    assert prog["halted_before_leg"]["leg"] == 0 and prog["halted_before_leg"]["to_stop"] == 1
    script = program_urscript(prog, trigger_line="fire()", dwell_s=0.2).splitlines()
    halt = script.index("  halt")
    assert "popup(" in script[halt - 1] and "blocking=True" in script[halt - 1]
    assert not any("movej" in ln for ln in script[halt:])  # the failed leg is never a move


_NUM = r"-?\d+\.\d+"
_MOVEJ = re.compile(rf"^  movej\(\[({_NUM}), ({_NUM}), ({_NUM}), ({_NUM}), ({_NUM}), ({_NUM})\], a=({_NUM}), v=({_NUM})\)$")


def test_urscript_grammar(planned):
    cfg, _, _, tour = planned
    prog = tour.program
    script = program_urscript(prog, trigger_line=cfg.trigger_line, trigger_reset_line=cfg.trigger_reset_line, dwell_s=cfg.dwell_s)
    lines = script.splitlines()
    assert lines[0] == "def viewplan_program():" and lines[-2] == "end" and lines[-1] == "viewplan_program()"
    moves = [ln for ln in lines if "movej" in ln]
    for ln in moves:
        m = _MOVEJ.match(ln)
        assert m, ln
        values = [float(g) for g in m.groups()]
        assert all(math.isfinite(v) for v in values) and values[6] > 0 and values[7] > 0
    legs = [s["leg"] for s in prog["stops"] if s["leg"] is not None] + [prog["closing_leg"]]
    expected = sum(len(leg["waypoints_rad"]) - 1 for leg in legs) + 1  # + the move to the first stop
    assert len(moves) == expected
    n = len(prog["stops"])
    assert sum(ln.strip() == cfg.trigger_line for ln in lines) == n
    # each stop's trigger follows a movej that ends at the stop's joints
    for k, s in enumerate(prog["stops"]):
        i = lines.index(f"  # stop {k} viewpoint {s['viewpoint_id']}")
        assert lines[i + 1].strip() == cfg.trigger_line
        q = [float(g) for g in _MOVEJ.match(lines[i - 1]).groups()[:6]]
        assert np.allclose(q, s["joints_rad"], atol=1e-8)
    with pytest.raises(ValueError, match="single lines"):
        program_urscript(prog, trigger_line="a\nb")


def test_program_json_validates_and_is_consistent(planned):
    _, cell, _, tour = planned
    prog = tour.program
    jsonschema.validate(prog, PROGRAM_SCHEMA)
    text = program_json(prog)
    assert json.loads(text) == json.loads(program_json(json.loads(text)))
    assert prog["schema_version"] == "2.0" and prog["halted_before_leg"] is None
    t = prog["totals"]
    assert t["cycle_time_s"] == pytest.approx(t["motion_time_s"] + t["dwell_time_s"])
    for s in prog["stops"]:
        T_f = np.asarray(s["flange_pose_base_mm"])
        T_c = np.asarray(s["camera_pose_base_mm"])
        assert np.allclose(T_f @ cell.tool.T_flange_cam, T_c, atol=1e-6)
        if s["leg"] is not None:
            assert np.allclose(s["leg"]["waypoints_rad"][-1], s["joints_rad"])
    bad = json.loads(text)
    bad["stops"][0]["joints_rad"] = [0.0] * 5
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, PROGRAM_SCHEMA)
    csv = program_csv(prog).splitlines()
    legs = [s["leg"] for s in prog["stops"] if s["leg"] is not None] + [prog["closing_leg"]]
    assert len(csv) == 1 + 1 + sum(len(leg["waypoints_rad"]) for leg in legs)
    assert csv[0].startswith("leg,waypoint,stop,viewpoint_id,time_s,q1_rad")


def test_urscript_refused_for_opw_arms():
    mesh = trimesh.creation.box(extents=(50, 50, 50))
    cell = build_cell(RobotConfig(model="irb2400_10"), mesh.vertices, mesh.faces)
    q = np.zeros((1, 6))
    prog = build_program(cell, np.array([0]), q, [], closed=False)
    jsonschema.validate(prog, PROGRAM_SCHEMA)
    with pytest.raises(ValueError, match="URScript is for UR arms"):
        program_urscript(prog, trigger_line="x()")


def test_a_stop_whose_leg_failed_takes_another_of_its_configurations(planned):
    """`repair_failed_legs`: the stop a failed leg goes to gets the nearest other valid configuration with
    which both its legs are planned (the same camera pose); without another configuration the leg stays failed."""
    from viewplan.robot.motion import LegPlan
    from viewplan.robot.pipeline import repair_failed_legs

    _, cell, reach, tour = planned
    index = np.asarray(tour.viewpoint_ids)[np.argsort(tour.chosen.order)]  # the selection's stops, as planned
    configs, valid = reach_configs(reach, index, turntable=False)
    order, ci = np.asarray(tour.chosen.order), np.asarray(tour.chosen.config_index)
    p = 1 + int(np.argmax(valid[order[1:]].sum(axis=1) > 1))  # a tour position whose stop has another configuration
    assert valid[order[p]].sum() > 1
    failed = LegPlan(waypoints=np.stack([tour.stops_q[p - 1], tour.stops_q[p]]), segment_time_s=np.ones(1), time_s=1.0,
                     status="failed", detail="no path found")
    legs = list(tour.legs)
    legs[p - 1] = failed  # the leg into position p (no home: leg m goes from stop m to stop m + 1)
    kw = dict(home=None, closed=True, retract_mm=60.0)
    ci2, q2, legs2 = repair_failed_legs(cell, configs, valid, order, ci, tour.stops_q, legs, **kw)
    assert ci2[p] != ci[p] and valid[order[p], ci2[p]] and np.array_equal(q2[p], configs[order[p], ci2[p]])
    assert np.array_equal(np.delete(ci2, p), np.delete(ci, p))
    assert all(leg.status != "failed" for leg in legs2)
    for m in (p - 1, p):  # both legs of the stop end or start at its new configuration
        assert np.allclose(legs2[m].waypoints[-1 if m == p - 1 else 0], q2[p])
        w = legs2[m].waypoints
        assert all(motion_valid(cell, a, b)[0] for a, b in zip(w[:-1], w[1:]))
    only = valid.copy()
    only[order[p]] = False
    only[order[p], ci[p]] = True
    only[order[p - 1]] = False  # neither end has another configuration
    only[order[p - 1], ci[p - 1]] = True
    ci3, _, legs3 = repair_failed_legs(cell, configs, only, order, ci, tour.stops_q, legs, **kw)
    assert np.array_equal(ci3, ci) and legs3[p - 1].status == "failed"
