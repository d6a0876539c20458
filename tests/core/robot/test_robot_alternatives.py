"""Candidates the arm can take: poses aimed at a point from off its normal, checked like any other."""

import numpy as np
import pytest
import trimesh

from viewplan.geometry.raycast import PartScene
from viewplan.robot.alternatives import alternative_slots, arm_alternatives, dov_standoffs
from viewplan.robot.collision import REASON_TOOL_COLLIDES, state_reasons
from viewplan.robot.config import RobotConfig, build_cell
from viewplan.robot.reach import compute_reach

SCAN, GLANCE, SPHERE = 20.0, 60.0, 4.0
#: the point looked at: on the slab's top, 15 mm from the wall's face (the camera body has a 25 mm radius)
POINT = np.array([[15.0, 0.0, 0.0]])
NORMAL = np.array([[0.0, 0.0, 1.0]])


def _wall_beside_a_point() -> trimesh.Trimesh:
    """A 200 x 200 x 20 mm slab (top at z = 0) with a 20 mm thick, 80 mm tall wall whose face is at x = 0."""
    slab = trimesh.creation.box(extents=(200, 200, 20))
    slab.apply_translation((0, 0, -10))
    wall = trimesh.creation.box(extents=(20, 200, 80))
    wall.apply_translation((-10, 0, 40))
    return trimesh.util.concatenate([slab, wall])


@pytest.fixture(scope="module")
def world():
    mesh = _wall_beside_a_point()
    cell = build_cell(RobotConfig(model="ur5e"), mesh.vertices, mesh.faces)
    return mesh, PartScene(mesh), cell


def _face_of(mesh, point):
    return np.asarray(mesh.nearest.on_surface(point)[2], np.int64)


def test_straight_pose_hits_the_wall_and_a_tilted_one_does_not(world):
    mesh, scene, cell = world
    straight, _, _ = alternative_slots(POINT, NORMAL, standoffs_mm=(SCAN,), tilt_deg=0.0, rings=1, azimuths=1, seed=0)
    assert compute_reach(cell, straight[:, 0], (0.0, 90.0, 180.0, 270.0)).best_reason[0] == REASON_TOOL_COLLIDES
    alt = arm_alternatives(
        cell, scene, mesh, POINT, NORMAL, _face_of(mesh, POINT), rolls_deg=(0.0, 90.0, 180.0, 270.0),
        standoffs_mm=dov_standoffs(SCAN, 18.0, 22.0), sphere_radius_mm=SPHERE, tilt_deg=50.0, glance_max_deg=GLANCE,
        rings=3, azimuths=8, seed=0,
    )
    assert alt.reached == 1 and alt.owner.tolist() == [0] and alt.reachable.all()
    T = alt.poses[0]
    z, origin = T[:3, 2], T[:3, 3]
    to_point = POINT[0] - origin
    # aimed at its point, at its standoff, inside the glance limit, leaning away from the wall
    assert np.linalg.norm(np.cross(z, to_point)) < 1e-9 and z @ to_point > 0
    assert np.isclose(np.linalg.norm(to_point), alt.standoff_mm[0]) and 18.0 <= alt.standoff_mm[0] <= 22.0
    tilt = np.degrees(np.arccos(-z @ NORMAL[0]))
    assert 0 < tilt <= 50.0 + 1e-9 and np.isclose(tilt, alt.tilt_deg[0])
    assert origin[0] > POINT[0, 0]
    # its configurations pass the same collision, limit and singularity checks as any candidate's
    reach = compute_reach(cell, alt.poses, (0.0, 90.0, 180.0, 270.0))
    assert reach.valid_count[0] > 0
    q = reach.q[0][reach.valid[0]]
    assert np.all(state_reasons(cell, q) == 0)
    assert np.all((q >= cell.q_min_rad) & (q <= cell.q_max_rad))


def test_alternatives_are_deterministic_and_ordered(world):
    mesh, scene, cell = world
    points = np.array([[15.0, 0.0, 0.0], [60.0, 40.0, 0.0], [15.0, -50.0, 0.0]])
    normals = np.tile(NORMAL, (3, 1))
    kw = dict(rolls_deg=(0.0, 180.0), standoffs_mm=(SCAN,), sphere_radius_mm=SPHERE, tilt_deg=40.0,
              glance_max_deg=GLANCE, rings=2, azimuths=6, seed=3)
    a = arm_alternatives(cell, scene, mesh, points, normals, _face_of(mesh, points), **kw)
    b = arm_alternatives(cell, scene, mesh, points, normals, _face_of(mesh, points), **kw)
    assert np.array_equal(a.poses, b.poses) and np.array_equal(a.owner, b.owner)
    assert np.all(np.diff(a.owner) > 0)  # one pose per point, in point order
    # the open point far from the wall keeps its normal pose (first in preference)
    far = np.flatnonzero(a.owner == 1)
    assert far.size == 1 and a.tilt_deg[far[0]] == 0.0


def test_slots_and_standoffs():
    poses, tilt, standoff = alternative_slots(POINT, NORMAL, standoffs_mm=(20.0, 18.4), tilt_deg=30.0, rings=2,
                                              azimuths=4, seed=0)
    assert poses.shape == (1, 2 * (1 + 8), 4, 4)
    assert tilt[0] == 0.0 and standoff[0] == 20.0 and standoff[-1] == 18.4
    assert np.all(tilt[1:5] == 15.0) and np.all(tilt[5:9] == 30.0)  # smallest tilt first
    assert dov_standoffs(20.0, 18.0, 22.0) == (20.0, 18.4, 21.6)
    with pytest.raises(ValueError, match="depth of view"):
        dov_standoffs(20.0, 22.0, 18.0)


def test_tilt_beyond_the_glance_limit_is_refused(world):
    mesh, scene, cell = world
    with pytest.raises(ValueError, match="glance"):
        arm_alternatives(cell, scene, mesh, POINT, NORMAL, np.zeros(1, np.int64), rolls_deg=(0.0,), standoffs_mm=(SCAN,),
                         sphere_radius_mm=SPHERE, tilt_deg=70.0, glance_max_deg=GLANCE, rings=1, azimuths=4, seed=0)
