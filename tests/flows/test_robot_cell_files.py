"""A bad URDF or cell-object file is refused in one line, exit 2, before Prefect starts."""

from __future__ import annotations

import pytest

from tests.flows.test_cli_errors import assert_refused, run_viewplan, sphere

_ARM = ('<robot name="t"><link name="a"/><link name="b"><collision><geometry><mesh filename="{mesh}"/></geometry>'
        '</collision></link><joint name="j" type="revolute"><parent link="a"/><child link="b"/>'
        '<axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1" effort="1"/></joint></robot>')


def _case(kind: str, tmp_path):
    part = tmp_path / "part.stl"
    sphere().export(part)
    cfg = tmp_path / "cell.toml"
    if kind == "urdf_missing_mesh":
        (tmp_path / "arm.urdf").write_text(_ARM.format(mesh="package://gone/x.stl"))
        cfg.write_text(f'[robot]\nurdf = "{tmp_path / "arm.urdf"}"\nbase_link = "a"\ntip_link = "b"\n')
        return part, cfg, "not found"
    bodies = {  # inside the chain a -> b: a floating joint, a mimic joint, a non-finite origin; no chain at all
        "urdf_floating": ('<joint name="x" type="floating"><parent link="a"/><child link="b"/></joint>', "floating joint"),
        "urdf_mimic": ('<joint name="x" type="revolute"><parent link="a"/><child link="b"/><mimic joint="y"/>'
                       '<limit lower="-1" upper="1" velocity="1"/></joint>', "mimic joint"),
        "urdf_non_finite": ('<joint name="x" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0 nan 0"/>'
                            '<limit lower="-1" upper="1" velocity="1"/></joint>', "non-finite"),
        "urdf_no_chain": ('<link name="c"/><joint name="x" type="revolute"><parent link="a"/><child link="c"/>'
                          '<limit lower="-1" upper="1" velocity="1"/></joint>', "no chain"),
    }
    if kind in bodies:
        body, phrase = bodies[kind]
        (tmp_path / "arm.urdf").write_text(f'<robot name="t"><link name="a"/><link name="b"/>{body}</robot>')
        cfg.write_text(f'[robot]\nurdf = "{tmp_path / "arm.urdf"}"\nbase_link = "a"\ntip_link = "b"\n')
        return part, cfg, phrase
    if kind == "object_empty":
        (tmp_path / "fixture.stl").write_bytes(b"")
        cfg.write_text(f'[robot]\nmodel = "ur5e"\n[[robot.objects]]\nname = "fixture"\nmesh = "{tmp_path / "fixture.stl"}"\n')
        return part, cfg, "empty"
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["urdf_missing_mesh", "urdf_floating", "urdf_mimic", "urdf_non_finite", "urdf_no_chain",
                                  "object_empty"])
def test_bad_cell_files_are_one_line_exit_2_before_prefect(tmp_path, kind):
    part, cfg, phrase = _case(kind, tmp_path)
    out = tmp_path / "runs"
    proc, marker, _ = run_viewplan(["plan", str(part), "--out", str(out), "--config", str(cfg)], tmp_path)
    assert_refused(proc, phrase)
    assert marker.get("prefect") is False, marker
    assert not out.exists() or not any(p for p in out.iterdir() if not p.name.startswith("."))


@pytest.mark.parametrize("body,phrase", [
    ('<joint name="x" type="floating"><parent link="a"/><child link="b"/></joint>', "floating joint"),
    ('<joint name="x" type="revolute"><parent link="a"/><child link="b"/><mimic joint="y"/>'
     '<limit lower="-1" upper="1" velocity="1"/></joint>', "mimic joint"),
    ('<joint name="x" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0 inf 0"/>'
     '<limit lower="-1" upper="1" velocity="1"/></joint>', "non-finite"),
    ('<link name="c"/><joint name="x" type="revolute"><parent link="a"/><child link="c"/>'
     '<limit lower="-1" upper="1" velocity="1"/></joint>', "no chain"),
])
def test_check_cell_files_names_each_bad_urdf(tmp_path, body, phrase):
    from viewplan.errors import InputError
    from viewplan.robot.config import RobotConfig, check_cell_files

    path = tmp_path / "arm.urdf"
    path.write_text(f'<robot name="t"><link name="a"/><link name="b"/>{body}</robot>')
    with pytest.raises(InputError, match=phrase) as err:
        check_cell_files(RobotConfig(urdf=str(path), base_link="a", tip_link="b"))
    assert "\n" not in str(err.value)
