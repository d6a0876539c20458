"""The recording of the cell: an arm's real link meshes along its program, and the cell objects in place."""

from __future__ import annotations

import numpy as np
import rerun as rr
import trimesh

from tasks.recording.robot import _log_cell_objects, _log_link_meshes
from viewplan.robot.config import CellObjectConfig, RobotConfig, build_cell

_ARM = ('<robot name="t"><link name="a"><collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision></link>'
        '<link name="b"><collision><origin xyz="0 0 0.2"/><geometry><cylinder radius="0.03" length="0.4"/></geometry>'
        '</collision></link><joint name="j" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0 0 0.1"/>'
        '<axis xyz="0 0 1"/><limit lower="-3" upper="3" velocity="1" effort="1"/></joint></robot>')


def _entities(path):
    from rerun.chunk import RrdReader

    return {c.entity_path for c in RrdReader(str(path)).stream()}


def test_link_meshes_and_objects_are_logged(tmp_path):
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(_ARM)
    fixture = tmp_path / "fixture.stl"
    trimesh.creation.box(extents=(30, 30, 30)).export(fixture)
    ring = tmp_path / "ring.stl"
    trimesh.creation.annulus(r_min=30, r_max=50, height=10).export(ring)
    cube = trimesh.creation.box(extents=(100, 100, 100))
    cell = build_cell(RobotConfig(model="ur5e", objects=(
        CellObjectConfig(name="fixture", mesh=str(fixture), frame="part", xyz_mm=(80, 0, 0)),
        CellObjectConfig(name="ring", mesh=str(ring), frame="camera"),
    )), cube.vertices, cube.faces)
    rec = rr.RecordingStream("viewplan-test")
    out = tmp_path / "cell.rrd"
    rec.save(str(out))
    t = np.array([0.0, 0.5, 1.0])
    index = [rr.TimeColumn("robot_time", duration=t)]
    _log_link_meshes(rec, None, {"urdf": str(urdf), "base_link": "a", "tip_link": "b"}, "world/robot/base/links",
                     np.array([[0.0], [0.5], [1.0]]), index)
    _log_cell_objects(rec, cell, "world/robot/base", np.zeros((3, 6)), index, 1)
    rec.flush()
    del rec
    paths = _entities(out)
    assert {"/world/robot/base/links/a", "/world/robot/base/links/b", "/world/cell/fixture",
            "/world/robot/base/objects/ring"} <= paths, paths
