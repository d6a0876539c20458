"""The files a [robot] section names are inputs of the stages that read them.

A URDF, a link mesh it references or a fixture mesh edited in place must change the stage's cache
key (so the stage recomputes), while a cell with built-in models only keeps the key it had.
"""

from __future__ import annotations

import trimesh

from tasks._prefect import call_key, cell_file_hashes, split_arguments

URDF = """<robot name="arm">
  <link name="base"><collision><geometry><mesh filename="package://arm/meshes/base.stl"/></geometry></collision></link>
</robot>
"""


def _cell(tmp_path):
    (tmp_path / "arm" / "meshes").mkdir(parents=True)
    trimesh.creation.box((0.1, 0.1, 0.1)).export(tmp_path / "arm" / "meshes" / "base.stl")
    (tmp_path / "arm" / "robot.urdf").write_text(URDF)
    trimesh.creation.box((50, 50, 5)).export(tmp_path / "plate.stl")
    return {"model": "urdf", "urdf": str(tmp_path / "arm" / "robot.urdf"),
            "objects": [{"name": "plate", "mesh": str(tmp_path / "plate.stl"), "frame": "part"}]}


def test_editing_a_urdf_its_link_mesh_or_a_fixture_changes_the_key(tmp_path):
    robot = _cell(tmp_path)
    key = call_key("reach", {"robot": robot})
    assert set(cell_file_hashes(robot)) == {"robot.urdf", "robot.objects[0]"}
    assert call_key("reach", {"robot": robot}) == key  # same files, same key

    trimesh.creation.box((0.2, 0.1, 0.1)).export(tmp_path / "arm" / "meshes" / "base.stl")
    key_mesh = call_key("reach", {"robot": robot})
    assert key_mesh != key

    (tmp_path / "arm" / "robot.urdf").write_text(URDF.replace('name="arm"', 'name="arm2"'))
    key_urdf = call_key("reach", {"robot": robot})
    assert key_urdf not in (key, key_mesh)

    trimesh.creation.box((60, 50, 5)).export(tmp_path / "plate.stl")
    assert call_key("reach", {"robot": robot}) not in (key, key_mesh, key_urdf)


def test_a_built_in_arm_adds_no_file_inputs():
    params, inputs = split_arguments({"robot": {"model": "ur5e", "clearance_mm": 10.0}})
    assert inputs == {} and params == {"robot": {"model": "ur5e", "clearance_mm": 10.0}}
