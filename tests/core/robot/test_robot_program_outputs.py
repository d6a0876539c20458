"""Program outputs: a leg that could not be planned is never a move; the setup block."""

import json
import math

import numpy as np
import pytest
import trimesh

from viewplan.robot.config import RobotConfig, build_cell, pose_from_xyz_rpy
from viewplan.robot.motion import LegPlan
from viewplan.robot.program import (
    CSV_HEADER,
    PROGRAM_SCHEMA,
    build_program,
    program_csv,
    program_json,
    program_urscript,
    setup_from_pose,
)

jsonschema = pytest.importorskip("jsonschema")


@pytest.fixture(scope="module")
def cell():
    mesh = trimesh.creation.box(extents=(120, 80, 60))
    return build_cell(RobotConfig(model="ur5e", part_rpy_deg=(0.0, 0.0, 30.0), part_position_mm=(-450.0, 50.0, 0.0)),
                      mesh.vertices, mesh.faces)


def _leg(qa, qb, status="direct", detail=""):
    mid = (np.asarray(qa) + np.asarray(qb)) / 2
    return LegPlan(waypoints=np.stack([qa, mid, qb]), segment_time_s=np.array([0.5, 0.5]), time_s=1.0, status=status,
                   detail=detail)


def _stops(n=4):
    q = np.zeros((n, 6))
    q[:, 0] = np.linspace(-0.6, 0.6, n)
    q[:, 1] = -1.2
    q[:, 2] = 1.0
    return q


def _program(cell, failed_leg, *, home=None, closed=True, **kw):
    q = _stops()
    ends = ([home] if home is not None else []) + list(q) + ([home if home is not None else q[0]] if closed else [])
    legs = [_leg(a, b, "failed" if i == failed_leg else "direct", "end in collision" if i == failed_leg else "")
            for i, (a, b) in enumerate(zip(ends[:-1], ends[1:]))]
    return build_program(cell, np.array([11, 12, 13, 14]), q, legs, home=home, closed=closed, dwell_s=0.25, **kw)


@pytest.mark.parametrize("home", [None, np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])])
def test_failed_leg_halts_the_script_before_it(cell, home):
    prog = _program(cell, 2, home=home)
    jsonschema.validate(prog, PROGRAM_SCHEMA)
    halt = prog["halted_before_leg"]
    to_stop = 3 if home is None else 2  # leg i arrives at stop i + 1 (without home) or i (with home)
    assert halt == {"leg": 2, "to_stop": to_stop, "viewpoint_id": 11 + to_stop, "detail": "end in collision",
                    "stops_reached": to_stop}
    script = program_urscript(prog, trigger_line="fire()", dwell_s=0.25).splitlines()
    assert script[-2:] == ["end", "viewplan_program()"]
    i = script.index("  halt")
    popup = script[i - 1]
    assert popup.startswith('  popup("') and "blocking=True" in popup and "error=True" in popup
    assert f"to stop {to_stop} (viewpoint {11 + to_stop})" in popup
    assert script[i + 1:] == ["end", "viewplan_program()"]  # nothing after the halt moves or triggers
    assert sum(ln.strip() == "fire()" for ln in script) == to_stop  # the stops before it are measured
    # the failed leg's waypoints are not moves: the last movej is the stop before it
    moves = [ln for ln in script[:i] if "movej" in ln]
    assert moves[-1].startswith("  movej([" + f"{prog['stops'][to_stop - 1]['joints_rad'][0]:.9f}")
    # JSON: the failed leg and everything after it is not executable, its stop and later not reached
    assert [s["reached"] for s in prog["stops"]] == [k < to_stop for k in range(4)]
    legs = [s["leg"] for s in prog["stops"] if s["leg"] is not None] + [prog["closing_leg"]]
    assert [leg["executable"] for leg in legs] == [li < 2 for li in range(len(legs))]
    assert legs[2]["status"] == "failed"


def test_failed_leg_is_a_halt_row_in_the_csv(cell):
    prog = _program(cell, 2)
    rows = program_csv(prog).splitlines()
    assert rows[0] == CSV_HEADER and rows[-1].endswith(",halt")
    assert all(r.endswith(",move") for r in rows[1:-1])
    last = rows[-1].split(",")
    assert len(last) == len(CSV_HEADER.split(",")) and last[2] == "3" and last[3] == "14"
    assert all(x == "" for x in last[4:12])  # no joints: nothing a reader could execute
    # first move + two 3-waypoint legs, then the halt
    assert len(rows) == 1 + 1 + 3 + 3 + 1
    clean = program_csv(_program(cell, None)).splitlines()
    assert len(clean) == 1 + 1 + 4 * 3 and "halt" not in clean[-1]


def test_failed_closing_leg_halts_after_every_stop(cell):
    prog = _program(cell, 3)
    assert prog["halted_before_leg"]["to_stop"] is None and prog["halted_before_leg"]["stops_reached"] == 4
    assert prog["closing_leg"]["executable"] is False and all(s["reached"] for s in prog["stops"])
    script = program_urscript(prog, trigger_line="fire()").splitlines()
    assert "closing leg" in script[script.index("  halt") - 1]
    assert sum(ln.strip() == "fire()" for ln in script) == 4


def test_popup_text_is_a_safe_string_literal(cell):
    prog = _program(cell, 1)
    prog["stops"][2]["leg"]["detail"] = 'quote " and \\ backslash\nnewline'
    script = program_urscript(prog, trigger_line="fire()")
    popup = next(ln for ln in script.splitlines() if "popup(" in ln)
    text = popup.split('popup("', 1)[1].split('", title=', 1)[0]
    assert '"' not in text and "\\" not in text and "\n" not in text


def test_setup_block_defaults_from_the_cell(cell):
    prog = _program(cell, None)
    jsonschema.validate(prog, PROGRAM_SCHEMA)
    assert prog["schema_version"] == "2.0" and prog["halted_before_leg"] is None
    setup = prog["setup"]
    assert setup["index"] == 1 and setup["part_anchor"] == "bbox_bottom_center"
    np.testing.assert_allclose(setup["part_rpy_deg"], [0.0, 0.0, 30.0], atol=1e-9)
    np.testing.assert_allclose(setup["part_position_mm"], [-450.0, 50.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(prog["T_base_part_mm"], cell.T_base_part, atol=1e-9)
    assert prog["T_base_part_mm"] == prog["robot"]["T_base_part_mm"]
    assert json.loads(program_json(prog)) == prog


def test_setup_block_from_arguments(cell):
    prog = _program(cell, None, setup_index=2, part_rpy_deg=(180.0, 0.0, 0.0), part_position_mm=(-500.0, 0.0, 0.0),
                    part_anchor="origin")
    jsonschema.validate(prog, PROGRAM_SCHEMA)
    assert prog["setup"] == {"index": 2, "part_rpy_deg": [180.0, 0.0, 0.0], "part_position_mm": [-500.0, 0.0, 0.0],
                             "part_anchor": "origin"}
    with pytest.raises(ValueError, match="1-based"):
        _program(cell, None, setup_index=0)
    with pytest.raises(ValueError, match=r"must be \(3,\)"):
        _program(cell, None, part_rpy_deg=(1.0, 2.0))
    bad = json.loads(program_json(prog))
    del bad["setup"]["index"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, PROGRAM_SCHEMA)


@pytest.mark.parametrize("rpy", [(0.0, 0.0, 0.0), (10.0, -20.0, 135.0), (-170.0, 45.0, -60.0), (90.0, 0.0, 0.0)])
def test_rpy_round_trips(cell, rpy):
    import dataclasses

    T = pose_from_xyz_rpy((-400.0, 20.0, 5.0), rpy)
    rpy_back, origin = setup_from_pose(dataclasses.replace(cell, T_base_part=T), anchor="origin")
    np.testing.assert_allclose(pose_from_xyz_rpy(origin, rpy_back), T, atol=1e-9)
    assert math.isclose(origin[0], -400.0)
