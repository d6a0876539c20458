"""Controller programs read back by small readers of their own and replayed through independent kinematics.

The readers here parse each language's text (not the writers' code); the replay maps the
controller's values back by the conventions stated in the README (written out again here)
and runs them through ur-analytic-ik (UR) or py-opw-kinematics (OPW arms).
"""

import math
import re

import numpy as np
import pytest
import trimesh

from viewplan.robot.config import RobotConfig, build_cell
from viewplan.robot.models import get_model
from viewplan.robot.motion import LegPlan
from viewplan.robot.post import PostOptions, write_format
from viewplan.robot.program import build_program

yaml = pytest.importorskip("yaml")

#: OPW parameters (m), offsets (rad) and sign flips as py-opw-kinematics takes them, from
#: opw_kinematics' examples and ROS-Industrial's descriptions (written here independently)
OPW = {
    "irb2400_10": dict(a1=0.100, a2=-0.135, b=0.0, c1=0.615, c2=0.705, c3=0.755, c4=0.085,
                       offsets=(0, 0, -math.pi / 2, 0, 0, 0), flip_axes=(False,) * 6),
    "kr6_r700_sixx": dict(a1=0.025, a2=-0.035, b=0.0, c1=0.400, c2=0.315, c3=0.365, c4=0.080,
                          offsets=(0, -math.pi / 2, 0, 0, 0, 0), flip_axes=(True, False, False, True, False, True)),
    "m10ia": dict(a1=0.150, a2=-0.200, b=0.0, c1=0.450, c2=0.600, c3=0.640, c4=0.100,
                  offsets=(0, 0, -math.pi / 2, 0, 0, 0), flip_axes=(False, False, True, True, True, True)),
}
#: default home in the controller's convention, deg
HOME_DEG = {"ur5e": (0, -90, 0, -90, 0, 0), "irb2400_10": (0, 0, 0, 0, 30, 0), "kr6_r700_sixx": (0, -90, 90, 0, 0, 0),
            "m10ia": (0, 0, 0, 0, -90, 0)}
NATIVE = {"ur5e": "urscript", "irb2400_10": "rapid", "kr6_r700_sixx": "krl", "m10ia": "tp"}
AWKWARD = 'Pièce "A" d\'essai Ø12\\x'


def _controller_to_planner_rad(model: str, v) -> np.ndarray:
    v = np.asarray(v, float)
    if model == "ur5e":
        return v  # URScript: radians, the DH angles
    v = v.copy()
    if model == "m10ia":  # FANUC's J3 is against the horizontal: the serial angle is J2 + J3
        v[2] = v[2] + v[1]
    return np.radians(v)


def _fk_m(model: str, q_rad: np.ndarray) -> np.ndarray:
    if model == "ur5e":
        uik = pytest.importorskip("ur_analytic_ik")
        return np.asarray(uik.ur5e.forward_kinematics(*q_rad))
    opw = pytest.importorskip("py_opw_kinematics")
    robot = opw.Robot(opw.KinematicModel(**OPW[model]), degrees=False)
    return np.asarray(robot.forward(tuple(float(x) for x in q_rad)).as_matrix())


def _leg(a, b, status="direct"):
    mid = (np.asarray(a) + np.asarray(b)) / 2
    return LegPlan(waypoints=np.stack([a, mid, b]), segment_time_s=np.array([0.5, 0.7]), time_s=1.2, status=status,
                   detail="end in collision" if status == "failed" else "")


def _program(model: str, n: int = 4, failed: int | None = None) -> dict:
    m = get_model(model)
    mesh = trimesh.creation.box(extents=(120, 80, 60))
    cell = build_cell(RobotConfig(model=model), mesh.vertices, mesh.faces)
    lo, hi = np.asarray(m.q_min_rad), np.asarray(m.q_max_rad)
    q = lo + (hi - lo) * np.random.default_rng(3).uniform(0.35, 0.65, (n, 6))
    home = _controller_to_planner_rad(model, np.radians(HOME_DEG[model]) if model == "ur5e" else HOME_DEG[model])
    ends = [home, *q, home]
    legs = [_leg(a, b, "failed" if i == failed else "direct") for i, (a, b) in enumerate(zip(ends[:-1], ends[1:]))]
    return build_program(cell, np.arange(10, 10 + n), q, legs, home=home, closed=True, dwell_s=0.5)


_NUM = r"-?\d+(?:\.\d+)?"


def read_urscript(files: dict) -> list:
    events = []
    for ln in files["program.script"].splitlines():
        s = ln.strip()
        if s.startswith("movej(["):
            events.append(("move", [float(x) for x in s[len("movej(["):s.index("]")].split(",")]))
        elif s.startswith("popup(") and "error=True" in s:
            events.append(("halt", None))
        elif s.startswith("popup("):
            events.append(("confirm", s))
        elif s == "set_standard_digital_out(0, True)":
            events.append(("trigger", None))
    return events


def read_rapid(files: dict) -> list:
    (text,) = files.values()
    targets = {m.group(1): [float(x) for x in m.group(2).split(",")]
               for m in re.finditer(r"CONST jointtarget (\w+) := \[\[([^\]]*)\]", text)}
    body = text[text.index("PROC main()"):text.index("ENDPROC")]
    events = []
    for ln in body.splitlines():
        s = ln.strip()
        if s.startswith("MoveAbsJ "):
            events.append(("move", targets[re.match(r"MoveAbsJ (\w+)", s).group(1)]))
        elif s.startswith("TPReadFK"):
            events.append(("confirm", s))
        elif s == "Stop;":
            events.append(("halt", None))
        elif re.match(r"SetDO \w+, 1;", s):
            events.append(("trigger", None))
    return events


def read_krl(files: dict, name: str | None = None) -> list:
    if name is None:  # the main module: the one no other module calls
        mains = [k[:-4] for k in files if k.endswith(".src")]
        name = min(mains, key=len)
    points = {m.group(1): [float(v) for v in re.findall(rf"A\d ({_NUM})", m.group(2))]
              for m in re.finditer(r"DECL E6AXIS (\w+)=\{([^}]*)\}", files[name + ".dat"])}
    events, previous = [], ""
    for ln in files[name + ".src"].splitlines():
        s = ln.strip()
        if s.startswith("PTP "):
            events.append(("move", points[s[4:]]))
        elif s == "HALT":  # the setup message ends with the operator's "Confirm" line
            events.append(("confirm" if previous.startswith(";Confirm") else "halt", None))
        elif re.match(r"^\$OUT\[\d+\] = TRUE$", s):
            events.append(("trigger", None))
        elif re.match(r"^\w+\( \)$", s) and s[:-3] + ".src" in files:
            events += read_krl(files, s[:-3])
        previous = s
    return events


def read_tp(files: dict) -> list:
    (text,) = files.values()
    pos = {int(m.group(1)): [float(v) for v in re.findall(rf"J\d= ({_NUM}) deg", m.group(2))]
           for m in re.finditer(r"P\[(\d+)\]\{(.*?)\};", text, re.S)}
    mn = text[text.index("/MN"):text.index("/POS")]
    events = []
    for ln in mn.splitlines()[1:]:
        s = ln.split(":", 1)[1].strip()
        if s.startswith("J P["):
            events.append(("move", pos[int(re.match(r"J P\[(\d+)\]", s).group(1))]))
        elif s.startswith("PAUSE"):
            events.append(("confirm", s))
        elif s.startswith("ABORT"):
            events.append(("halt", None))
        elif re.match(r"DO\[\d+\]=ON", s):
            events.append(("trigger", None))
    return events


def read_ros2(files: dict) -> list:
    doc = yaml.safe_load(files["trajectory.yaml"])
    assert set(doc) == {"header", "joint_names", "points"} and len(doc["joint_names"]) == 6
    times = [p["time_from_start"]["sec"] + 1e-9 * p["time_from_start"]["nanosec"] for p in doc["points"]]
    assert all(b >= a for a, b in zip(times[:-1], times[1:]))
    events, last = [], None
    for p in doc["points"]:
        if p["positions"] != last:  # a repeated point is the dwell, not a move
            events.append(("move", p["positions"]))
        last = p["positions"]
    return events


READERS = {"urscript": read_urscript, "rapid": read_rapid, "krl": read_krl, "tp": read_tp, "ros2": read_ros2}
DECIMALS = {"urscript": 9, "rapid": 6, "krl": 6, "tp": 5, "ros2": 9}
CASES = [(m, f) for m in NATIVE for f in (NATIVE[m], "ros2")]


def _expected_moves(prog: dict) -> list:
    """Planner joints of every move in order: home, then each executable leg's waypoints after its start."""
    out = [prog["robot"]["home_joints_rad"]]
    legs = [s["leg"] for s in prog["stops"]] + [prog["closing_leg"]]
    for leg in legs:
        if not leg["executable"]:
            break
        out += leg["waypoints_rad"][1:]
    return out


@pytest.mark.parametrize("model,fmt", CASES)
def test_program_reads_back_and_replays_to_the_planned_camera_poses(model, fmt):
    prog = _program(model)
    files = write_format(prog, fmt, PostOptions(name=f"{AWKWARD}_s1", part_name=AWKWARD, dwell_s=0.5,
                                                krl_points_per_module=4))
    events = READERS[fmt](files)
    moves = [np.asarray(v, float) for kind, v in events if kind == "move"]
    expected = _expected_moves(prog)
    assert len(moves) == len(expected)
    tol = 0.5 * 10.0 ** -DECIMALS[fmt] + 1e-12
    for got, q in zip(moves, expected):
        if fmt == "ros2":
            assert np.allclose(got, q, atol=tol, rtol=0)
            continue
        want = np.asarray(q) if model == "ur5e" else np.degrees(q)
        if model == "m10ia":
            want[2] = want[2] - want[1]
        assert np.allclose(got, want, atol=tol, rtol=0)
    # the stops: the move that arrives at each, replayed through the independent FK
    T_flange_cam = np.asarray(prog["robot"]["T_flange_cam_mm"])
    arrivals = np.cumsum([len(s["leg"]["waypoints_rad"]) - 1 for s in prog["stops"]])  # index after home
    for s, i in zip(prog["stops"], arrivals):
        q = moves[i] if fmt == "ros2" else _controller_to_planner_rad(model, moves[i])
        T = _fk_m(model, q)
        T[:3, 3] *= 1000.0
        T_cam = T @ T_flange_cam
        planned = np.asarray(s["camera_pose_base_mm"])
        assert np.linalg.norm(T_cam[:3, 3] - planned[:3, 3]) < 0.01
        assert np.allclose(T_cam[:3, :3], planned[:3, :3], atol=1e-6)


@pytest.mark.parametrize("model,fmt", CASES)
def test_first_motion_goes_home_after_the_setup_message(model, fmt):
    prog = _program(model)
    events = READERS[fmt](write_format(prog, fmt, PostOptions(dwell_s=0.5)))
    first_move = next(i for i, (kind, _) in enumerate(events) if kind == "move")
    if fmt != "ros2":  # a trajectory has no message; the sender confirms (its comments name the setup)
        assert [k for k, _ in events[:first_move]] == ["confirm"]
    got = np.asarray(events[first_move][1], float)
    home = np.asarray(HOME_DEG[model], float)
    if fmt == "ros2" or model == "ur5e":
        home = _controller_to_planner_rad(model, home) if fmt == "ros2" and model != "ur5e" else np.radians(home)
    assert np.allclose(got, home, atol=1e-5)


@pytest.mark.parametrize("model,fmt", CASES)
def test_program_stops_before_an_unplannable_leg_and_nothing_moves_after(model, fmt):
    prog = _program(model, failed=2)
    files = write_format(prog, fmt, PostOptions(dwell_s=0.5, krl_points_per_module=3))
    events = READERS[fmt](files)
    moves = [e for e in events if e[0] == "move"]
    assert len(moves) == 1 + 2 * 2  # home, then two legs of two segments
    assert sum(e[0] == "trigger" for e in events) == (0 if fmt == "ros2" else 2)
    if fmt != "ros2":
        halt = [k for k, _ in events].index("halt")
        assert all(k != "move" for k, _ in events[halt:])
        text = "\n".join(files.values())
        assert "to stop 2" in text and "viewpoint 12" in text.replace("\n", " ")
    else:
        assert "HALT" in files["trajectory.yaml"]


def test_a_long_krl_tour_is_split_into_modules_and_complete():
    krllint = pytest.importorskip("krllint")
    prog = _program("kr6_r700_sixx", n=12)
    files = write_format(prog, "krl", PostOptions(name="long tour", krl_points_per_module=5))
    parts = [k for k in files if k.endswith(".src") and k != "LONG_TOUR.src"]
    assert len(parts) == math.ceil((12 + 1) * 2 / 5) and "LONG_TOUR.src" in files
    assert all(len(re.findall(r"DECL E6AXIS", files[p[:-4] + ".dat"])) <= 5 for p in parts)
    moves = [v for k, v in read_krl(files) if k == "move"]
    assert len(moves) == len(_expected_moves(prog))
    assert krllint is not None


def test_krl_passes_krllint(tmp_path):
    pytest.importorskip("krllint")
    from argparse import Namespace

    from krllint import config as default_config
    from krllint.linter import Linter

    files = write_format(_program("kr6_r700_sixx", n=6, failed=3), "krl", PostOptions(name=AWKWARD, krl_points_per_module=4))
    for k, v in files.items():
        (tmp_path / k).write_text(v)
    messages = []

    class Collect(default_config.REPORTER):
        def report(self, message):
            messages.append(message)

    cfg = Namespace(**{k: getattr(default_config, k) for k in dir(default_config) if k.isupper()})
    cfg.REPORTER = Collect
    Linter(cli_args=Namespace(target=[str(tmp_path)], fix=False, generate_config=False, config=None), config=cfg).lint()
    assert messages == []
    assert len(files) >= 4


@pytest.mark.parametrize("model,fmt", CASES)
def test_awkward_part_names_give_valid_identifiers_and_strings(model, fmt):
    prog = _program(model, failed=1)
    prog["stops"][1]["leg"]["detail"] = 'quote " and \\ back; [x] \'y\' é\nnewline'
    files = write_format(prog, fmt, PostOptions(name=AWKWARD + "_s1", part_name=AWKWARD))
    for name, text in files.items():
        assert text.isascii() and name.isascii() and " " not in name
        stem = name.rsplit(".", 1)[0]
        assert re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", stem) or stem == "trajectory"
    text = "\n".join(files.values())
    if fmt == "rapid":
        assert re.search(r"^MODULE [A-Za-z][A-Za-z0-9_]{0,31}$", text, re.M)
        strings = re.findall(r'TPWrite "([^"\n]*)";', text)
        assert strings and all(len(s) <= 80 for s in strings)
        assert all(ln.count('"') % 2 == 0 for ln in text.splitlines())
    if fmt == "krl":
        assert all(len(re.search(r"^DEF (\w+)", t, re.M).group(1)) <= 24 for k, t in files.items() if k.endswith(".src"))
    if fmt == "tp":
        assert all(len(m) <= 24 and not set(m) & set("[]\";'") for m in re.findall(r"MESSAGE\[([^\]]*)\]", text))
        assert re.search(r"^/PROG  [A-Z][A-Z0-9_]{0,7}$", text, re.M)
    if fmt == "urscript":
        for m in re.findall(r'popup\("([^\n]*?)", title=', text):
            assert '"' not in m and "\\" not in m
    if fmt == "ros2":
        yaml.safe_load(files["trajectory.yaml"])


def test_vendor_languages_refuse_another_vendors_arm():
    prog = _program("irb2400_10")
    with pytest.raises(ValueError, match="KRL is for KUKA arms"):
        write_format(prog, "krl")
    with pytest.raises(ValueError, match="unknown program format"):
        write_format(prog, "gcode")


@pytest.mark.parametrize("model", ["ur5e", "ur10e", "irb2400_10", "kr6_r700_sixx", "m10ia"])
def test_every_default_home_is_within_limits_and_free_in_the_default_cell(model):
    from viewplan.demo import make_demo_part
    from viewplan.robot.collision import state_valid
    from viewplan.robot.post import convention_for

    part = make_demo_part()
    cell = build_cell(RobotConfig(model=model), part.vertices, part.faces)
    home = convention_for(model).home_rad
    assert np.all(home >= np.asarray(cell.model.q_min_rad)) and np.all(home <= np.asarray(cell.model.q_max_rad))
    assert bool(np.asarray(state_valid(cell, home[None]))[0])



@pytest.mark.parametrize("model,fmt,pattern", [("ur5e", "urscript", r"movel\(p\[0\.4000"),
                                               ("irb2400_10", "rapid", r"MoveL pL\d+, \[50\.0"),
                                               ("kr6_r700_sixx", "krl", r"LIN \{X 400\.0000,Y 0\.0000,Z 300\.0000")])
def test_linear_move_verb(model, fmt, pattern):
    from viewplan.robot.post import FORMATS

    post = FORMATS[fmt](_program(model), PostOptions())
    T = np.eye(4)
    T[:3, 3] = (400.0, 0.0, 300.0)
    post.linear_move(T, 50.0)
    assert re.search(pattern, "\n".join(post.lines + getattr(post, "current", post).__dict__.get("src", [])))


@pytest.mark.parametrize("model,fmt", [("m10ia", "tp"), ("ur5e", "ros2")])
def test_linear_move_is_refused_where_it_is_not_written(model, fmt):
    from viewplan.robot.post import FORMATS

    with pytest.raises(NotImplementedError, match="joint moves only"):
        FORMATS[fmt](_program(model), PostOptions()).linear_move(np.eye(4), 50.0)
