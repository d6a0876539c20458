"""An arm from its URDF: the chain, its refusals, analytic and numerical IK, and the link envelopes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from viewplan.robot import kinematics as kin
from viewplan.robot.envelopes import fit_capsule, outside_distance_m
from viewplan.robot.urdf import UrdfError, chain_fk, load_urdf
from viewplan.robot.urdf_kinematics import detect_ur, fk_difference_mm, ik_numeric, ur_model_from_chain

ROOT = Path(__file__).resolve().parents[3]
ROBOTS = ROOT.parent / "shared" / "robots"
UR5 = ROBOTS / "ur_description" / "urdf" / "ur5_robot.urdf"
UR10 = ROBOTS / "ur_description" / "urdf" / "ur10_robot.urdf"
PANDA = ROBOTS / "panda_description" / "urdf" / "panda.urdf"
needs_robots = pytest.mark.skipif(not UR5.is_file(), reason="../shared/robots is not here (the example-robot-data URDFs)")


def _wrap(x):
    return np.mod(x + math.pi, 2 * math.pi) - math.pi


@needs_robots
def test_urdf_ur5_fk_and_analytic_ik_agree_with_ur_analytic_ik():
    uik = pytest.importorskip("ur_analytic_ik")
    chain = load_urdf(UR5, "base", "tool0")  # 'base': the controller's frame, ur-analytic-ik's
    model = ur_model_from_chain(chain, name="ur5")
    assert fk_difference_mm(chain, model)[0] < 1e-6
    q = np.random.default_rng(3).uniform(-math.pi, math.pi, (40, 6))
    T = chain_fk(chain, q)
    theirs_fk = np.stack([np.asarray(uik.ur5.forward_kinematics(*row)) for row in q])
    assert np.max(np.linalg.norm(T[:, :3, 3] - theirs_fk[:, :3, 3], axis=1)) * 1000 < 1e-6
    sols, ok = kin.ik(model, T)
    eight = 0
    for k in range(q.shape[0]):
        theirs = np.asarray(uik.ur5.inverse_kinematics(T[k])).reshape(-1, 6)
        mine = sols[k, ok[k]]
        assert len(mine) == len(theirs)
        eight += len(theirs) == 8
        for s in theirs:
            assert np.abs(_wrap(mine - s)).max(axis=1).min() < 1e-6
    assert eight > 5  # the 8-branch case is exercised


@needs_robots
def test_urdf_ur_from_base_link_and_ur10_checked_at_1000_configurations():
    for path, base in ((UR5, "base_link"), (UR10, "base")):
        chain = load_urdf(path, base, "tool0")
        assert detect_ur(chain) == ""
        model = ur_model_from_chain(chain, name=path.stem)  # raises unless FK agrees to 1e-6 mm
        q = np.random.default_rng(1).uniform(-3, 3, (20, 6))
        sols, ok = kin.ik(model, chain_fk(chain, q))
        assert ok.any(axis=1).all()
        assert np.allclose(chain_fk(chain, np.where(ok[..., None], sols, 0.0))[ok], chain_fk(chain, q)[np.nonzero(ok)[0]], atol=1e-9)


@needs_robots
def test_panda_numerical_ik_reaches_a_reachable_pose_within_limits():
    chain = load_urdf(PANDA, "panda_link0", "panda_hand")
    assert chain.dof == 7 and detect_ur(chain) != ""
    q_true = np.array([0.3, -0.4, 0.2, -2.0, 0.1, 1.8, 0.5])
    T = chain_fk(chain, q_true)[None]
    q, found = ik_numeric(chain, T, redundancy_step_deg=30.0)
    assert found[0].sum() >= 2  # several points of the self-motion
    got = q[0, found[0]]
    assert np.all(got >= chain.q_min - 1e-12) and np.all(got <= chain.q_max + 1e-12)
    err = chain_fk(chain, got) - T[0]
    assert np.abs(err).max() < 1e-8
    again, _ = ik_numeric(chain, T, redundancy_step_deg=30.0)
    assert np.array_equal(np.nan_to_num(q), np.nan_to_num(again))  # deterministic


def _panda_cell(**robot):
    import trimesh

    from viewplan.robot.config import RobotConfig, build_cell

    box = trimesh.creation.box(extents=(120, 80, 60))
    return build_cell(RobotConfig(urdf=str(PANDA), tip_link="panda_hand", **robot), box.vertices, box.faces)


def _panda_poses(cell, count: int, seed: int) -> np.ndarray:
    """(count, 4, 4) camera poses in the part frame, mm: 300 mm above the box's top, looking down at it."""
    rng = np.random.default_rng(seed)
    out = np.zeros((count, 4, 4))
    for i in range(count):
        p = rng.uniform([-60, -40, 30], [60, 40, 30])
        d = rng.normal(size=3)
        d[2] = abs(d[2]) + 1.0
        d /= np.linalg.norm(d)
        x = np.cross([0.0, 1.0, 0.0], -d)
        x /= np.linalg.norm(x)
        out[i, :3, :3] = np.stack([x, np.cross(-d, x), -d], axis=1)
        out[i, :3, 3] = p + 300.0 * d
        out[i, 3, 3] = 1.0
    return out


@needs_robots
def test_the_panda_from_its_urdf_reaches_a_reachable_pose_sampling_the_redundancy_at_the_stated_step():
    """Seven axes: the URDF's chain with the numerical IK; every returned configuration's FK is the
    pose, inside the URDF's limits, its third joint at one of the values the stated step samples."""
    from viewplan.robot.numeric_ik import redundancy_values
    from viewplan.robot.urdf_model import arm_from_urdf

    arm = arm_from_urdf(PANDA, "panda_link0", "panda_hand")
    model, chain = arm.model, arm.chain
    assert model.family == "chain" and model.dof == 7 and model.redundancy_step_deg == 30.0
    q_true = np.array([0.3, -0.4, 0.2, -2.0, 0.1, 1.8, 0.5])
    T = kin.fk(model, q_true)[None]
    assert np.abs(T[0] - chain_fk(chain, q_true)).max() < 1e-12
    for step in (30.0, 20.0):
        m = arm_from_urdf(PANDA, "panda_link0", "panda_hand", redundancy_step_deg=step).model
        q, ok = kin.ik(m, T)
        assert q.shape == (1, kin.IK_BRANCHES, 7) and ok[0].sum() >= 4  # several points of the self-motion
        got = q[0, ok[0]]
        lo, hi = np.asarray(m.q_min_rad), np.asarray(m.q_max_rad)
        assert np.all(got >= lo - 1e-12) and np.all(got <= hi + 1e-12)  # limits hold
        assert np.abs(chain_fk(chain, got) - T[0]).max() < 1e-7  # every configuration's FK is the pose
        held = redundancy_values(chain, 2, step)
        assert np.allclose(held[1:] - held[:-1], math.radians(step))
        assert all(np.abs(held - v).min() < 1e-12 for v in got[:, 2])  # the third joint at the sampled values
        assert len(np.unique(np.round(got[:, 2], 9))) >= 4  # spread over the self-motion
        again, ok2 = kin.ik(m, T)
        assert np.array_equal(ok, ok2) and np.array_equal(np.nan_to_num(q), np.nan_to_num(again))  # deterministic
    far = T.copy()
    far[0, :3, 3] = [2.0, 0.0, 0.5]  # beyond its reach
    assert not kin.ik(model, far)[1].any()


@needs_robots
def test_the_panda_plans_a_tour_and_writes_its_programs_in_seven_joints(tmp_path):
    """Reach, the joint-space tour with its motion checks and the programs take the seven joints."""
    from viewplan.constants import REASON_VALID
    from viewplan.robot.collision import motion_valid, state_valid
    from viewplan.robot.pipeline import plan_robot_tour, reach_configs
    from viewplan.robot.post import write_format
    from viewplan.robot.post.conventions import convention_for, urdf_home_deg
    from viewplan.robot.program import csv_header, program_csv
    from viewplan.robot.reach import compute_reach

    cell = _panda_cell()
    model = cell.model
    r = compute_reach(cell, _panda_poses(cell, 40, seed=1), (0.0, 180.0))
    assert r.q.shape == (40, 2 * kin.IK_BRANCHES, 7)
    found = np.isfinite(r.q).all(axis=2)
    got = kin.fk(model, np.where(found[..., None], r.q, 0.0))[found]
    assert found.any() and np.all(np.isfinite(got))
    valid = r.reason == REASON_VALID
    assert valid.any(axis=1).sum() >= 10
    assert state_valid(cell, r.q[valid]).all()  # the one state checker agrees with reach
    stops = np.flatnonzero(valid.any(axis=1))[:6]
    configs, ok = reach_configs(r, stops, turntable=False)
    assert configs.shape[2] == 7
    home_deg = urdf_home_deg(model.q_min_rad, model.q_max_rad)
    assert home_deg[:3] == (0.0, 0.0, 0.0) and -92 < home_deg[3] < -88  # the elbow's limits leave out 0
    home = convention_for(model.name, "chain", model.joint_names, home_deg).home_rad
    assert home.shape == (7,) and state_valid(cell, home[None])[0]
    rt = plan_robot_tour(cell, configs, ok, stops.astype(np.int64), home=home, closed=True, dwell_s=0.5)
    doc = rt.program
    assert doc["robot"]["family"] == "chain" and len(doc["robot"]["joint_names"]) == 7
    assert all(len(s["joints_rad"]) == 7 and s["turntable_deg"] is None for s in doc["stops"])
    legs = [s["leg"] for s in doc["stops"] if s["leg"] is not None] + [doc["closing_leg"]]
    executable = [leg for leg in legs if leg["executable"]]
    assert executable
    for leg in executable:  # every executed motion free at the cell's resolution
        w = np.asarray(leg["waypoints_rad"])
        assert w.shape[1] == 7
        assert all(motion_valid(cell, a, b)[0] for a, b in zip(w[:-1], w[1:]))
    for s in doc["stops"]:
        T = np.asarray(s["flange_pose_base_mm"])
        F = kin.fk(model, np.asarray(s["joints_rad"]))
        assert np.abs(F[:3, 3] * 1000.0 - T[:3, 3]).max() < 1e-6
    text = "".join(write_format(doc, "ros2").values())
    assert "joint_names: [" + ", ".join(model.joint_names) + "]" in text
    points = [ln for ln in text.splitlines() if ln.startswith("- positions: [")]
    assert points and all(ln.count(",") == 6 for ln in points)
    csv = program_csv(doc).splitlines()
    assert csv[0] == csv_header(7) and "q7_rad" in csv[0]
    assert all(len(row.split(",")) == len(csv[0].split(",")) for row in csv[1:])


@needs_robots
def test_a_seven_axis_configuration_that_does_not_fit_the_arm_is_refused_in_one_line(tmp_path):
    from viewplan.errors import InputError
    from viewplan.robot.config import RobotConfig, check_cell_files

    with pytest.raises(ValueError, match="one value per joint"):
        RobotConfig(model="ur5e", home_joints_deg=(0, 0, 0, 0, 0, 0, 0))
    config = RobotConfig(urdf=str(PANDA), tip_link="panda_hand", home_joints_deg=(0, 0, 0, -90, 0, 90))
    with pytest.raises(InputError) as err:
        check_cell_files(config)
    assert "\n" not in str(err.value) and "lists 6 joints" in str(err.value) and "has 7" in str(err.value)
    check_cell_files(config.model_copy(update={"home_joints_deg": (0, 0, 0, -90, 0, 90, 45)}))


@needs_robots
@pytest.mark.parametrize("path,base,tip", [(UR5, "base", "tool0"), (UR10, "base", "tool0"), (PANDA, "panda_link0", "panda_hand")],
                         ids=["ur5", "ur10", "panda"])
def test_every_link_vertex_lies_inside_its_envelope(path, base, tip):
    """The one to three capsules `fit_envelopes` makes of a link hold every vertex of its mesh; the
    UR5's upper arm is cut so its shoulder housing no longer reaches the table from the shoulder."""
    from viewplan.robot.envelopes import fit_envelopes

    chain = load_urdf(path, base, tip)
    assert chain.geometry
    for g in chain.geometry:
        envs = fit_envelopes(g.vertices_m, faces=g.faces, link=g.link)
        assert 1 <= len(envs) <= 3 and all(e.link == g.link and e.inflation > 0 for e in envs)
        out = np.min([outside_distance_m(g.vertices_m, e.a_m, e.b_m, e.radius_m) for e in envs], axis=0)
        assert out.max() <= 0.0, g.link
        # the whole surface too, not only the corners: points across every face (capsules are convex,
        # their union is not)
        assert _outside_m(_face_points(g.vertices_m, g.faces), envs).max() <= 1e-9, g.link
        assert max(e.radius_m for e in envs) <= fit_capsule(g.vertices_m).radius_m + 1e-12
    if path == UR5:
        upper = [g for g in chain.geometry if g.link == "upper_arm_link"][0]
        assert max(e.radius_m for e in fit_envelopes(upper.vertices_m, faces=upper.faces)) < 0.080  # one capsule: 89 mm
    if path == PANDA:  # fitted to the vertices alone, faces across a cut bulge out of both pieces
        link5 = [g for g in chain.geometry if g.link == "panda_link5"][0]
        assert _outside_m(_face_points(link5.vertices_m, link5.faces), fit_envelopes(link5.vertices_m)).max() > 0.01


def _face_points(vertices: np.ndarray, faces: np.ndarray, n: int = 8) -> np.ndarray:
    """(f * m, 3): points of a barycentric grid of n steps on every face."""
    w = np.array([(i, j, n - i - j) for i in range(n + 1) for j in range(n + 1 - i)], float) / n  # (m, 3)
    return np.einsum("mk,fkd->fmd", w, vertices[faces]).reshape(-1, 3)


def _outside_m(points: np.ndarray, envs) -> np.ndarray:
    """(p,) how far each point lies outside the nearest of the capsules, m."""
    return np.min([outside_distance_m(points, e.a_m, e.b_m, e.radius_m) for e in envs], axis=0)


@needs_robots
@pytest.mark.parametrize("path,base,tip", [(UR5, "base", "tool0"), (UR10, "base_link", "tool0"),
                                           (PANDA, "panda_link0", "panda_hand")], ids=["ur5", "ur10", "panda"])
def test_the_planning_models_capsules_hold_every_vertex_in_every_configuration(path, base, tip):
    """The property the collision checks rest on: at seeded configurations within the limits, every
    vertex of every link's collision mesh (posed by the URDF chain) lies inside one of that link's
    capsules (posed by the model's own frames, as the checker poses them)."""
    from viewplan.robot.collision import Cell, Tool, arm_capsules_mm
    from viewplan.robot.urdf import chain_frames
    from viewplan.robot.urdf_model import arm_from_urdf

    arm = arm_from_urdf(path, base, tip)
    model, chain = arm.model, arm.chain
    cell = Cell(model=model, T_base_part=np.eye(4), part_scene=None, part_min_mm=np.zeros(3), part_max_mm=np.zeros(3),
                table_z_mm=None, boxes=(), tool=Tool(np.eye(4), 10.0, 10.0), q_min_rad=np.asarray(model.q_min_rad),
                q_max_rad=np.asarray(model.q_max_rad))
    lo, hi = np.maximum(model.q_min_rad, -math.pi), np.minimum(model.q_max_rad, math.pi)
    q = lo + (hi - lo) * np.random.default_rng(5).random((12, model.dof))
    a, b = arm_capsules_mm(cell, q)  # (12, m, 3) mm, links then the camera body
    F = chain_frames(chain, q)  # (12, k + 1, 4, 4) m
    index = {n: i for i, n in enumerate(chain.link_names)}
    names = [c.name for c in model.link_capsules]
    for g in chain.geometry:
        caps = [i for i, n in enumerate(names) if n == g.link]
        assert caps, g.link
        for t in range(q.shape[0]):
            v = (g.vertices_m @ F[t, index[g.link], :3, :3].T + F[t, index[g.link], :3, 3]) * 1000.0
            out = np.min([outside_distance_m(v, a[t, i], b[t, i], model.link_capsules[i].radius_m * 1000.0)
                          for i in caps], axis=0)
            assert out.max() <= 1e-6, (g.link, t, out.max())  # mm


def test_envelope_holds_random_clouds():
    rng = np.random.default_rng(0)
    for k in range(20):
        v = rng.normal(size=(200, 3)) * rng.uniform(0.01, 0.3, 3) + rng.normal(size=3)
        env = fit_capsule(v, hull_volume_m3=1.0)
        assert outside_distance_m(v, env.a_m, env.b_m, env.radius_m).max() <= 0.0


# ---------------------------------------------------------------- refusals (synthetic files, no ../shared)

_LINK = '<link name="{n}"><collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision></link>'
_JOINT = ('<joint name="{n}" type="{t}"><parent link="{p}"/><child link="{c}"/><origin xyz="0 0 0.1" rpy="0 0 0"/>'
          '<axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1" effort="1"/>{extra}</joint>')


def _urdf(tmp_path: Path, joints, links=("a", "b", "c"), body: str = "") -> Path:
    text = '<robot name="t">' + "".join(_LINK.format(n=n) for n in links) + body
    for n, t, p, c, extra in joints:
        text += _JOINT.format(n=n, t=t, p=p, c=c, extra=extra)
    text += '<transmission name="x"><type>t</type></transmission><gazebo><plugin name="p"/></gazebo><unknown/></robot>'
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    return path


def test_a_good_chain_ignores_transmissions_gazebo_and_unknown_tags(tmp_path):
    chain = load_urdf(_urdf(tmp_path, [("j1", "revolute", "a", "b", ""), ("j2", "continuous", "b", "c", "")]), "a", "c")
    assert chain.joint_names == ("j1", "j2") and chain.q_max[1] == pytest.approx(2 * math.pi)
    assert np.allclose(chain_fk(chain, np.zeros(2))[:3, 3], [0, 0, 0.2])


@pytest.mark.parametrize(
    "joints,body,match",
    [
        ([("j1", "revolute", "a", "b", "")], "", "no chain"),  # c is not reached
        ([("j1", "floating", "a", "b", ""), ("j2", "revolute", "b", "c", "")], "", "floating joint"),
        ([("j1", "revolute", "a", "b", ""), ("j2", "revolute", "b", "c", '<mimic joint="j1"/>')], "", "mimic joint"),
        ([("j1", "revolute", "a", "b", ""), ("j2", "revolute", "b", "c", "")], "", None),
    ],
    ids=["no-chain", "floating", "mimic", "ok"],
)
def test_bad_chains_are_refused_in_one_line(tmp_path, joints, body, match):
    path = _urdf(tmp_path, joints, body=body)
    if match is None:
        load_urdf(path, "a", "c")
        return
    with pytest.raises(UrdfError, match=match) as err:
        load_urdf(path, "a", "c")
    assert "\n" not in str(err.value)


def test_missing_mesh_and_non_finite_values_are_refused(tmp_path):
    good = _urdf(tmp_path, [("j1", "revolute", "a", "b", ""), ("j2", "revolute", "b", "c", "")])
    text = good.read_text()
    missing = tmp_path / "missing.urdf"
    missing.write_text(text.replace('<box size="0.1 0.1 0.1"/>', '<mesh filename="package://nowhere/meshes/x.stl"/>', 1))
    with pytest.raises(UrdfError, match="not found"):
        load_urdf(missing, "a", "c")
    nan = tmp_path / "nan.urdf"
    nan.write_text(text.replace('xyz="0 0 0.1"', 'xyz="0 nan 0.1"', 1))
    with pytest.raises(UrdfError, match="non-finite"):
        load_urdf(nan, "a", "c")
    inf = tmp_path / "inf.urdf"
    inf.write_text(text.replace('velocity="1"', 'velocity="inf"', 1))
    with pytest.raises(UrdfError, match="non-finite"):
        load_urdf(inf, "a", "c")


def test_package_paths_resolve_meshes(tmp_path):
    import trimesh

    share = tmp_path / "share" / "mypkg" / "meshes"
    share.mkdir(parents=True)
    trimesh.creation.box(extents=(0.2, 0.1, 0.1)).export(share / "link.stl")
    good = _urdf(tmp_path, [("j1", "revolute", "a", "b", ""), ("j2", "revolute", "b", "c", "")])
    pkg = tmp_path / "pkg.urdf"
    pkg.write_text(good.read_text().replace('<box size="0.1 0.1 0.1"/>', '<mesh filename="package://mypkg/meshes/link.stl"/>', 1))
    with pytest.raises(UrdfError, match="not found"):
        load_urdf(pkg, "a", "c")
    chain = load_urdf(pkg, "a", "c", package_paths=(tmp_path / "share",))
    assert chain.geometry[0].vertices_m[:, 0].max() == pytest.approx(0.1)


def test_a_non_ur_chain_is_not_taken_for_one(tmp_path):
    chain = load_urdf(_urdf(tmp_path, [("j1", "revolute", "a", "b", ""), ("j2", "revolute", "b", "c", "")]), "a", "c")
    assert "not six revolute" in detect_ur(chain)
    with pytest.raises(UrdfError, match="not UR geometry"):
        ur_model_from_chain(chain, name="x")


@needs_robots
@pytest.mark.parametrize("path,builtin", [(UR5, "ur5e"), (UR10, "ur10e")], ids=["ur5e-on-ur5", "ur10e-on-ur10"])
def test_builtin_ur_envelopes_hold_every_vertex_of_the_real_links(path, builtin):
    """The built-in UR models' link capsules, put on the CB3 arm's DH frames, hold its real links."""
    import dataclasses

    from viewplan.robot import models
    from viewplan.robot.urdf import chain_frames
    from viewplan.robot.urdf_model import model_frame_of_links

    table = models._UR5_CB3_ENVELOPES_MM if builtin == "ur5e" else models._UR10_CB3_ENVELOPES_MM
    chain = load_urdf(path, "base", "tool0")
    cb3 = ur_model_from_chain(chain, name="cb3")
    caps = models._ur_link_capsules(cb3.d1_m, cb3.a2_m, cb3.a3_m, table)
    cb3 = dataclasses.replace(cb3, link_capsules=caps)
    F_model = kin.fk_frames(cb3, np.zeros(6))
    F_chain = chain_frames(chain, np.zeros(6))
    frame_of = model_frame_of_links(chain)
    index = {n: i for i, n in enumerate(chain.link_names)}
    own = {"base_link": "base", "shoulder_link": "shoulder", "upper_arm_link": "upper_arm", "forearm_link": "forearm",
           "wrist_1_link": "wrist1", "wrist_2_link": "wrist2", "wrist_3_link": "wrist3"}
    for g in chain.geometry:
        L = index[g.link]
        v = g.vertices_m @ F_chain[L][:3, :3].T + F_chain[L][:3, 3]
        (cap,) = [c for c in caps if c.name == own[g.link]]
        assert cap.frame == frame_of[L]
        T = F_model[cap.frame]
        a = T[:3, :3] @ np.asarray(cap.a_local_m) + T[:3, 3]
        b = T[:3, :3] @ np.asarray(cap.b_local_m) + T[:3, 3]
        assert outside_distance_m(v, a, b, cap.radius_m).max() <= 0.0, g.link
    # and the model the planner uses has them: zero pose free of self-collision
    model = models.get_model(builtin)
    assert [c.name for c in model.link_capsules][2:] == [c.name for c in caps][2:]


# ---------------------------------------------------------------- ortho-parallel arms from their URDF (no ../shared)


@pytest.mark.parametrize("builtin", ["irb2400_10", "kr6_r700_sixx", "m10ia"])
def test_an_opw_urdf_gets_the_analytic_opw_model_of_its_arm(tmp_path, builtin):
    """A URDF written from a built-in OPW arm: detected, its parameters extracted, accepted by the
    1,000-configuration FK check, and its FK and IK those of py-opw-kinematics' model of the arm."""
    from tests.core.robot.test_robot_post import OPW
    from viewplan.robot.models import get_model
    from viewplan.robot.opw_urdf import opw_urdf_text
    from viewplan.robot.urdf_kinematics import detect_opw, opw_model_from_chain
    from viewplan.robot.urdf_model import arm_from_urdf

    opw = pytest.importorskip("py_opw_kinematics")
    m = get_model(builtin)
    path = tmp_path / f"{builtin}.urdf"
    path.write_text(opw_urdf_text(m))
    chain = load_urdf(path, "base_link", "tool0")
    assert detect_opw(chain) == "" and detect_ur(chain) != ""
    model = opw_model_from_chain(chain, name="x")
    assert fk_difference_mm(chain, model) == pytest.approx((0.0, 0.0), abs=1e-9)
    for k in ("a1_m", "a2_m", "b_m", "c1_m", "c2_m", "c3_m", "c4_m"):  # the published form
        assert getattr(model, k) == pytest.approx(getattr(m, k), abs=1e-12), k
    arm = arm_from_urdf(path, "base_link", "tool0")
    assert arm.model.family == "opw" and arm.model.joint_names == tuple(f"joint_{i}" for i in range(1, 7))
    robot = opw.Robot(opw.KinematicModel(**OPW[builtin]), degrees=False)
    rng = np.random.default_rng(5)
    lo, hi = np.asarray(m.q_min_rad), np.asarray(m.q_max_rad)
    q = lo + (hi - lo) * rng.uniform(0.1, 0.9, (20, 6))
    T = kin.fk(arm.model, q)
    for qi, Ti in zip(q, T):
        ref = np.asarray(robot.forward(tuple(float(x) for x in qi)).as_matrix())
        assert np.abs(Ti[:3, 3] - ref[:3, 3]).max() * 1000.0 < 1e-6 and np.abs(Ti[:3, :3] - ref[:3, :3]).max() < 1e-9
    sols, ok = kin.ik(arm.model, T)
    for i in range(len(q)):
        theirs = [np.asarray(s) for s in robot.inverse(opw.RigidTransform.from_matrix(T[i]))]
        assert theirs
        mine = _wrap(sols[i, ok[i]])
        assert any(np.abs(_wrap(mine - _wrap(q[i]))).max(axis=1) < 1e-7)  # the configuration it came from
        assert np.abs(chain_fk(chain, sols[i, ok[i]]) - T[i]).max() < 1e-9
        for s in theirs:  # every branch the independent solver finds, ours finds
            assert np.abs(_wrap(mine - _wrap(s))).max(axis=1).min() < 1e-6


def test_a_six_axis_arm_without_a_spherical_wrist_is_planned_with_the_numerical_ik(tmp_path):
    """Neither UR nor OPW geometry: the chain's own FK and the seeded numerical IK, every branch
    its pose, inside the limits, the same twice; the reach stage takes it like any arm."""
    import trimesh

    from viewplan.robot.config import RobotConfig, build_cell
    from viewplan.robot.models import get_model
    from viewplan.robot.opw_urdf import opw_urdf_text
    from viewplan.robot.reach import compute_reach
    from viewplan.robot.urdf_kinematics import detect_opw
    from viewplan.robot.urdf_model import arm_from_urdf

    text = opw_urdf_text(get_model("irb2400_10"))
    # axis 6 moved 20 mm off the wrist centre: the wrist is not spherical
    head, tail = text.split('<joint name="joint_6"', 1)
    tail = tail.replace('<origin xyz="', '<origin xyz="0 0.02 0" data-x="', 1).replace(' data-x="0 0 0"', "", 1)
    path = tmp_path / "offset_wrist.urdf"
    path.write_text(head + '<joint name="joint_6"' + tail)
    chain = load_urdf(path, "base_link", "tool0")
    assert "no spherical wrist" in detect_opw(chain) and detect_ur(chain)
    model = arm_from_urdf(path, "base_link", "tool0").model
    assert model.family == "chain" and model.link_capsules
    lo, hi = np.asarray(model.q_min_rad), np.asarray(model.q_max_rad)
    q_true = lo + (hi - lo) * np.random.default_rng(2).uniform(0.3, 0.7, (6, 6))
    T = kin.fk(model, q_true)
    assert np.abs(T - chain_fk(chain, q_true)).max() < 1e-12
    q, ok = kin.ik(model, T)
    assert q.shape == (6, 8, 6) and ok.any(axis=1).all()
    assert np.abs(chain_fk(chain, q[ok]) - np.repeat(T[:, None], 8, axis=1)[ok]).max() < 1e-7
    again, ok2 = kin.ik(model, T)
    assert np.array_equal(ok, ok2) and np.array_equal(np.nan_to_num(q), np.nan_to_num(again))  # deterministic
    J = kin.jacobian(model, q_true[:1])[0]  # the chain's geometric Jacobian: a finite difference of its FK
    dq = np.zeros(6)
    dq[3] = 1e-7
    dp = (kin.fk(model, q_true[0] + dq)[:3, 3] - T[0, :3, 3]) / 1e-7
    assert np.allclose(J[:3, 3], dp, atol=1e-5)
    box = trimesh.creation.box(extents=(120, 80, 60))
    cell = build_cell(RobotConfig(urdf=str(path), base_link="base_link", tip_link="tool0"), box.vertices, box.faces)
    T_base_flange = T[:2].copy()
    T_base_flange[:, :3, 3] *= 1000.0  # mm
    T_part_cam = np.linalg.inv(cell.T_base_part) @ T_base_flange @ cell.tool.T_flange_cam
    r = compute_reach(cell, T_part_cam, (0.0,))
    assert r.q.shape == (2, 8, 6)
    found = np.isfinite(r.q).all(axis=2)  # (2, 8) configurations IK found, valid or not
    assert found.any(axis=1).all()
    got = kin.fk(model, np.where(found[..., None], r.q, 0.0))[found]
    assert np.abs(got - np.repeat(T[:2, None], 8, axis=1)[found]).max() < 1e-7


def test_a_chain_of_another_length_is_refused_in_one_line(tmp_path):
    from viewplan.robot.urdf_model import arm_from_urdf

    path = _urdf(tmp_path, [("j1", "revolute", "a", "b", ""), ("j2", "revolute", "b", "c", "")])
    with pytest.raises(UrdfError) as err:
        arm_from_urdf(path, "a", "c")
    assert "\n" not in str(err.value) and "has 2 joints" in str(err.value)


def test_an_extracted_model_whose_fk_differs_is_refused_with_the_difference(tmp_path, monkeypatch):
    from viewplan.robot import urdf_kinematics
    from viewplan.robot.models import get_model
    from viewplan.robot.opw_urdf import opw_urdf_text

    path = tmp_path / "irb.urdf"
    path.write_text(opw_urdf_text(get_model("irb2400_10")))
    chain = load_urdf(path, "base_link", "tool0")
    monkeypatch.setattr(urdf_kinematics, "fk_difference_mm", lambda *a, **k: (0.25, 0.0))
    with pytest.raises(UrdfError, match=r"OPW model's FK differs from the URDF chain's by 0.25 mm"):
        urdf_kinematics.opw_model_from_chain(chain, name="x")


def test_an_opw_arm_from_its_urdf_writes_programs_in_the_urdfs_joints(tmp_path):
    """Its programs: ROS 2 by default, the URDF's joint names, home at the URDF's zero; no vendor language."""
    import trimesh

    from tasks.programs import resolved_formats
    from tests.core.robot.test_robot_post import _leg
    from viewplan.errors import InputError
    from viewplan.robot.config import RobotConfig, build_cell, check_cell_files, default_part_position_mm
    from viewplan.robot.models import get_model
    from viewplan.robot.opw_urdf import opw_urdf_text
    from viewplan.robot.post import write_format
    from viewplan.robot.post.conventions import convention_for
    from viewplan.robot.program import build_program

    path = tmp_path / "irb.urdf"
    path.write_text(opw_urdf_text(get_model("irb2400_10")).replace('name="joint_', 'name="axis_'))
    config = RobotConfig(urdf=str(path), base_link="base_link", tip_link="tool0")
    assert resolved_formats(config) == ("ros2", "json", "csv")
    with pytest.raises(InputError, match="'urscript' is for UR arms"):
        check_cell_files(config.model_copy(update={"program_formats": ("urscript",)}))
    x, y, _ = default_part_position_mm(config)
    assert x > 400 and abs(y) < 1e-9  # in front of the arm, where its zero points
    box = trimesh.creation.box(extents=(120, 80, 60))
    cell = build_cell(config, box.vertices, box.faces)
    conv = convention_for("urdf", "opw", cell.model.joint_names)
    assert conv.native_format == "ros2" and np.allclose(conv.home_rad, 0.0)
    q = np.radians([[10, 20, -10, 0, 30, 0], [20, 10, 0, 10, 40, 5]])
    home = np.zeros(6)
    ends = [home, *q, home]
    program = build_program(cell, np.array([3, 4]), q, [_leg(a, b) for a, b in zip(ends[:-1], ends[1:])], home=home,
                            closed=True, dwell_s=0.5)
    assert program["robot"]["family"] == "opw" and program["robot"]["joint_names"][0] == "axis_1"
    text = "".join(write_format(program, "ros2").values())
    assert "joint_names: [axis_1, axis_2, axis_3, axis_4, axis_5, axis_6]" in text
    with pytest.raises(ValueError, match="RAPID is for ABB arms"):
        write_format(program, "rapid")


def _fcl_collide(meshes, i: int, j: int, T_i: np.ndarray, T_j: np.ndarray) -> np.ndarray:
    """(n,) bool: python-fcl's verdict on links i and j of ``meshes`` at poses (n, 4, 4) m (an independent check)."""
    fcl = pytest.importorskip("fcl")

    def body(k):
        m = fcl.BVHModel()
        m.beginModel(len(meshes.vertices[k]), len(meshes.faces[k]))
        m.addSubModel(meshes.vertices[k], meshes.faces[k])
        m.endModel()
        return fcl.CollisionObject(m, fcl.Transform())

    a, b = body(i), body(j)
    out = np.zeros(T_i.shape[0], bool)
    for s in range(T_i.shape[0]):
        a.setTransform(fcl.Transform(T_i[s, :3, :3], T_i[s, :3, 3]))
        b.setTransform(fcl.Transform(T_j[s, :3, :3], T_j[s, :3, 3]))
        out[s] = fcl.collide(a, b, fcl.CollisionRequest(), fcl.CollisionResult())
    return out


@needs_robots
def test_the_panda_self_collision_is_decided_on_its_meshes_for_the_pairs_an_srdf_would_check():
    """MoveIt-style disabled pairs (adjacent, default, always, never over seeded samples) and, for the
    checked pairs, the meshes deciding where the capsules overlap: the checker's verdict on the links
    equals python-fcl's on the meshes, where the capsules alone reject free states too."""
    import dataclasses

    from viewplan.robot.collision import arm_capsules_mm, capsules_self_collide
    from viewplan.robot.self_collision import classify_link_pairs
    from viewplan.robot.urdf_model import arm_from_urdf

    cell = _panda_cell()
    model = cell.model
    meshes = model.link_meshes
    why = {(a, b): w for a, b, w in meshes.classes}
    assert why[("panda_link5", "panda_link6")] == "adjacent" and why[("panda_link6", "panda_hand")] == "adjacent"
    assert why[("panda_link5", "panda_link7")] == "default"  # touching in MoveIt's default state (q6 = 0)
    assert why[("panda_link0", "panda_link2")] == "never"
    checked = {(meshes.names[i], meshes.names[j]) for i, j in meshes.checked}
    assert ("panda_link0", "panda_hand") in checked and ("panda_link2", "panda_link7") in checked
    assert not checked & set(why)
    again = classify_link_pairs(meshes, lambda q: kin.fk_frames(model, q), model.q_min_rad, model.q_max_rad)
    assert again == (meshes.checked, meshes.classes)  # deterministic (no broad phase: the same verdicts)
    assert arm_from_urdf(PANDA, "panda_link0", "panda_hand").model.self_collision_pairs == model.self_collision_pairs

    rng = np.random.default_rng(7)
    lo, hi = np.asarray(model.q_min_rad), np.asarray(model.q_max_rad)
    q = lo + (hi - lo) * rng.random((600, 7))
    tool = len(model.link_capsules)
    links_only = dataclasses.replace(model, self_collision_pairs=tuple(p for p in model.self_collision_pairs if p[1] != tool))
    c = dataclasses.replace(cell, model=links_only, _cache=cell._cache)
    a, b = arm_capsules_mm(c, q)
    mine = capsules_self_collide(c, a, b, q=q)
    T = meshes.link_poses(kin.fk_frames(model, q))
    ref = np.zeros(q.shape[0], bool)
    for i, j in meshes.checked:
        ref |= _fcl_collide(meshes, i, j, T[:, i], T[:, j])
    assert np.array_equal(mine, ref)
    capsules_alone = capsules_self_collide(c, a, b)  # the broad phase: never misses, rejects free states
    assert not (mine & ~capsules_alone).any() and capsules_alone.sum() > mine.sum()
