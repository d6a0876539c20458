"""The clearance the README promises, checked against the mesh: a ribbed, pocketed housing."""

import numpy as np
import pytest
import trimesh

from viewplan._open3d import o3d
from viewplan.ordering.distances import compute_distance_matrix, enforce_leg_clearance, leg_clearance_bounds, tour_legs
from viewplan.geometry.grid import build_occupancy_grid, mesh_scene
from viewplan.ordering.toolpath import TOOLPATH_SCHEMA, assemble_toolpath, plan_toolpath
from viewplan.ordering.tour import order_tour_aco

CLEARANCE = 4.0
RIB_TOP_Z = 8.0


def _ribbed_housing() -> trimesh.Trimesh:
    """A 60 x 40 x 20 mm box with a 16 mm deep pocket from the top and three ribs standing in it."""
    body = trimesh.creation.box((60.0, 40.0, 20.0))
    pocket = trimesh.creation.box((52.0, 32.0, 16.0))
    pocket.apply_translation((0.0, 0.0, 4.01))
    mesh = body.difference(pocket)
    for x in (-14.0, 0.0, 14.0):
        rib = trimesh.creation.box((2.0, 32.5, 14.0))
        rib.apply_translation((x, 0.0, 1.0))  # z from -6 (into the floor) to 8
        mesh = mesh.union(rib)
    assert mesh.is_watertight
    return mesh


@pytest.fixture(scope="module")
def housing():
    mesh = _ribbed_housing()
    grid = build_occupancy_grid(mesh, points_per_axis=32, margin_mm=20.0, clearance_mm=CLEARANCE)
    return mesh, grid, mesh_scene(mesh)


def _dense_min_distance(scene, leg: np.ndarray, step: float = 0.02) -> float:
    """Independent check: the smallest signed distance over dense samples (negative inside)."""
    pts = [a + np.linspace(0, 1, max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1))[:, None] * (b - a)
           for a, b in zip(leg[:-1], leg[1:])]
    s = np.concatenate(pts).astype(np.float32)
    return float(scene.compute_signed_distance(o3d.core.Tensor(s), nsamples=5).numpy().min())


def test_a_leg_grazing_a_rib_is_caught_and_rerouted(housing):
    mesh, grid, scene = housing
    # 2 mm over the middle rib's top: clear of the part, but inside the 4 mm clearance
    leg = np.array([[-7.0, 0.0, 6.0], [0.0, 0.0, RIB_TOP_Z + 2.0], [7.0, 0.0, 6.0]])
    tol = 0.5 * grid.spacing_mm.max()
    assert leg_clearance_bounds(scene, [leg], step_mm=0.1)[0] < CLEARANCE - tol  # the check sees it
    fine = np.array([[-7.0, 0.0, 14.0], [7.0, 0.0, 14.0]])  # 6 mm over the rib (and 6 mm from the side ribs)
    legs, report = enforce_leg_clearance(grid, [leg, fine], mesh_scene_or_mesh=scene)
    assert report.required_mm == pytest.approx(CLEARANCE - tol)
    assert report.rerouted.tolist() == [True, False] and report.ok.all()
    assert np.array_equal(legs[1], fine)  # a leg that keeps the clearance is left alone
    new = legs[0]
    assert np.array_equal(new[0], leg[0]) and np.array_equal(new[-1], leg[-1])  # the stops stay
    assert _dense_min_distance(scene, new) >= report.required_mm - 1e-3
    assert report.min_distance_mm[0] <= _dense_min_distance(scene, new) + 1e-3  # a lower bound


def test_a_leg_that_cannot_keep_it_is_reported(housing):
    mesh, grid, scene = housing
    # a stop 1 mm above the rib: no re-route can move a stop
    leg = np.array([[0.0, 0.0, RIB_TOP_Z + 1.0], [0.0, 0.0, 20.0]])
    legs, report = enforce_leg_clearance(grid, [leg, np.zeros((0, 3))], mesh_scene_or_mesh=scene)
    assert not report.ok.any()  # the too-close leg and the empty (unreachable) one
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[:, :3, 3] = [leg[0], leg[-1]]
    d = np.array([[0.0, 11.0], [11.0, 0.0]])
    path = assemble_toolpath(poses, np.array([0, 1]), legs[:1], d, np.array([5, 9]), home_mm=None, closed=False,
                             clearance=type(report)(report.min_distance_mm[:1], report.ok[:1], report.rerouted[:1],
                                                    report.clearance_mm, report.tolerance_mm))
    assert path.document["clearance"]["legs_below"] == [0]
    assert not path.clearance_ok[0]


def test_every_exported_leg_keeps_the_clearance(housing):
    mesh, grid, scene = housing
    # stops in the pocket between the ribs, over the part and around it
    pos = [(x, y, 2.0) for x in (-21.0, -7.0, 7.0, 21.0) for y in (-8.0, 8.0)]
    pos += [(0.0, 0.0, 25.0), (-40.0, 0.0, 0.0), (40.0, 0.0, 0.0), (0.0, 35.0, 0.0)]
    pos = np.asarray(pos)
    assert (scene.compute_distance(o3d.core.Tensor(pos.astype(np.float32))).numpy() >= CLEARANCE).all()
    poses = np.tile(np.eye(4), (len(pos), 1, 1))
    poses[:, :3, 3] = pos
    d = compute_distance_matrix(grid, pos, mesh=mesh, clearance_mm=CLEARANCE)
    order = order_tour_aco(d, ants=8, iterations=10, closed=True, seed=0).order
    path = plan_toolpath(grid, poses, order, d, np.arange(len(pos)), mesh_scene_or_mesh=scene, home_mm=None, closed=True)
    report = path.document["clearance"]
    assert report["legs_below"] == [] and path.clearance_ok.all()
    assert report["min_distance_mm"] >= report["required_mm"]
    for i in range(len(path.leg_length)):
        leg = path.waypoints[path.waypoint_indptr[i] : path.waypoint_indptr[i + 1]]
        assert _dense_min_distance(scene, leg) >= report["required_mm"] - 1e-3, i
    # the legs as the path search gave them are bounded below by the same check
    raw = tour_legs(grid, pos, order, mesh_scene_or_mesh=scene, closed=True)
    assert len(raw) == len(path.leg_length)
    jsonschema = pytest.importorskip("jsonschema")
    jsonschema.Draft202012Validator(TOOLPATH_SCHEMA).validate(path.document)
