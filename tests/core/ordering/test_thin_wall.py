"""A wall thinner than a grid cell between two stops: the tour grid cannot see it, the tool path must.

Every claim is checked against the mesh itself by `viewplan.ordering.legcheck` (trimesh's exact
signed distance, samples 0.25 mm apart), which shares no code with the planner.
"""

import numpy as np
import pytest
import trimesh

from viewplan.geometry.grid import build_occupancy_grid, mesh_scene
from viewplan.ordering.distances import enforce_leg_clearance, tour_legs
from viewplan.ordering.legcheck import CHECK_STEP_MM, leg_min_distances, sample_polyline, toolpath_document_legs
from viewplan.ordering.replan import LOCAL_ATTEMPTS, replan_leg
from viewplan.ordering.toolpath import TOOLPATH_SCHEMA, plan_toolpath

CLEARANCE = 1.0
WALL_MM = 0.5  # thinner than any grid cell (1.2 mm and more)
POINTS, MARGIN = 24, 12.0


@pytest.fixture(scope="module")
def thin_wall():
    """An 80 x 50 x 4 mm plate with a 0.5 mm wall, 30 mm tall, across it, between two grid planes."""
    base = trimesh.creation.box((80.0, 50.0, 4.0))
    base.apply_translation((0.0, 0.0, -2.0))
    g0 = build_occupancy_grid(base, points_per_axis=POINTS, margin_mm=MARGIN, clearance_mm=CLEARANCE)
    i = int(np.floor(-g0.origin_mm[0] / g0.spacing_mm[0]))
    x_wall = float(g0.origin_mm[0] + (i + 0.5) * g0.spacing_mm[0])  # midway between two x planes
    wall = trimesh.creation.box((WALL_MM, 50.0, 30.0))
    wall.apply_translation((x_wall, 0.0, 14.0))
    mesh = base.union(wall)
    assert mesh.is_watertight
    grid = build_occupancy_grid(mesh, points_per_axis=POINTS, margin_mm=MARGIN, clearance_mm=CLEARANCE)
    stops = np.array([[x_wall - 10.0, 5.0, 12.0], [x_wall + 10.0, -5.0, 12.0]])
    return mesh, grid, mesh_scene(mesh), x_wall, stops


def test_the_grid_cannot_see_the_wall(thin_wall):
    mesh, grid, scene, x_wall, stops = thin_wall
    assert WALL_MM < grid.spacing_mm.min()
    in_wall = np.array([[x_wall, y, z] for y in range(-20, 21, 2) for z in range(2, 28, 2)], dtype=float)
    assert grid.is_free(in_wall).all()  # the wall falls between grid planes
    raw = tour_legs(grid, stops, np.array([0, 1]), mesh_scene_or_mesh=scene, closed=False)
    assert leg_min_distances(mesh, raw, backend="trimesh")[0] <= 0.0  # the path search goes through it


def test_a_leg_across_a_thin_wall_keeps_the_clearance(thin_wall):
    mesh, grid, scene, x_wall, stops = thin_wall
    raw = tour_legs(grid, stops, np.array([0, 1]), mesh_scene_or_mesh=scene, closed=False)
    legs, report = enforce_leg_clearance(grid, raw, mesh_scene_or_mesh=scene)
    assert report.ok.all() and report.rerouted.tolist() == [True] and report.replanned.tolist() == [True]
    new = legs[0]
    assert np.array_equal(new[0], stops[0]) and np.array_equal(new[-1], stops[1])  # the stops stay
    exact = leg_min_distances(mesh, legs, backend="trimesh")[0]
    assert exact >= CLEARANCE  # the full clearance, not only the half-cell promise
    assert leg_min_distances(mesh, legs, backend="open3d")[0] == pytest.approx(exact, abs=1e-3)
    assert report.min_distance_mm[0] <= exact + 1e-3  # the planner's figure is a lower bound
    assert new[:, 2].max() > 30.0  # over the wall's top, not through it
    again, _ = enforce_leg_clearance(grid, raw, mesh_scene_or_mesh=scene)
    assert np.array_equal(again[0], new)  # deterministic


def _across_the_wall(thin_wall):
    """The thin wall's stops and two more either side of it: (poses (n, 4, 4), order, distances (n, n) mm, pos)."""
    _, _, _, x_wall, stops = thin_wall
    pos = np.vstack([stops, [[x_wall - 25.0, -15.0, 8.0], [x_wall + 25.0, 15.0, 8.0]]])
    poses = np.tile(np.eye(4), (len(pos), 1, 1))
    poses[:, :3, 3] = pos
    return poses, np.array([0, 1, 3, 2]), np.linalg.norm(pos[:, None] - pos[None], axis=2), pos


def test_the_tool_path_across_the_wall(thin_wall):
    mesh, grid, scene, x_wall, stops = thin_wall
    poses, order, d, pos = _across_the_wall(thin_wall)
    runs = [plan_toolpath(grid, poses, order, d, np.arange(len(pos)), mesh_scene_or_mesh=scene, home_mm=None, closed=True)
            for _ in range(2)]
    assert runs[0].json_text() == runs[1].json_text()  # same inputs, same bytes
    doc = runs[0].document
    report = doc["clearance"]
    assert report["legs_below"] == [] and report["replanned_legs"]
    exact = leg_min_distances(mesh, toolpath_document_legs(doc), backend="trimesh")
    assert (exact >= report["required_mm"]).all() and (exact > 0).all()
    assert (exact[report["replanned_legs"]] >= CLEARANCE).all()
    jsonschema = pytest.importorskip("jsonschema")
    jsonschema.Draft202012Validator(TOOLPATH_SCHEMA).validate(doc)


def test_a_stop_too_close_is_not_replanned(thin_wall):
    mesh, grid, scene, x_wall, stops = thin_wall
    leg = np.array([[x_wall - 0.5, 0.0, 12.0], stops[1]])  # 0.25 mm from the wall
    assert replan_leg(scene, leg, required_mm=CLEARANCE, clearance_mm=CLEARANCE, spacing_mm=1.0,
                      check_step_mm=0.1, window_mm=5.0) is None


def test_the_checker_samples_every_quarter_millimetre_and_signs_the_inside():
    box = trimesh.creation.box((10.0, 10.0, 10.0))  # z from -5 to 5
    leg = np.array([[-3.0, 0.0, 10.0], [3.0, 0.0, 10.0], [3.0, 0.0, 0.0]])
    s = sample_polyline(leg)
    assert np.linalg.norm(np.diff(s, axis=0), axis=1).max() <= CHECK_STEP_MM + 1e-12
    assert all((s == v).all(axis=1).any() for v in leg)  # every vertex is a sample
    over = np.array([[-3.0, 0.0, 10.0], [3.0, 0.0, 10.0]])
    for backend in ("trimesh", "open3d"):
        got = leg_min_distances(box, [over, leg, np.zeros((0, 3))], backend=backend)
        assert got[0] == pytest.approx(5.0, abs=1e-4)
        assert got[1] == pytest.approx(-2.0, abs=1e-3)  # (3, 0, 0) is 2 mm inside
        assert np.isnan(got[2])


def test_the_tool_path_reports_its_legs_and_its_replanning_without_changing_it(thin_wall):
    mesh, grid, scene, x_wall, stops = thin_wall
    poses, order, d, pos = _across_the_wall(thin_wall)
    legs, grids = [], []
    quiet = plan_toolpath(grid, poses, order, d, np.arange(len(pos)), mesh_scene_or_mesh=scene, home_mm=None, closed=True)
    told = plan_toolpath(grid, poses, order, d, np.arange(len(pos)), mesh_scene_or_mesh=scene, home_mm=None, closed=True,
                         on_legs=lambda done, total: legs.append((done, total)),
                         on_replan=lambda done, total: grids.append((done, total)))
    assert told.json_text() == quiet.json_text()  # reported, never acted on
    assert legs[0] == (pytest.approx(0.6), 12) and legs[-1] == (12, 12)  # three steps for each of the 4 legs
    assert legs[1] == (pytest.approx(1.2), 12)  # the set-up and the straight checks count before the first leg is made
    assert [dn for dn, _ in legs] == sorted(dn for dn, _ in legs)
    replanned = len(told.document["clearance"]["replanned_legs"])
    assert grids[0] == (0, replanned * LOCAL_ATTEMPTS)  # known before the first grid: at most the attempts of each
    assert all(dn <= total for dn, total in grids) and grids[-1][0] == grids[-1][1] >= replanned


def test_the_re_planning_projects_its_grids_from_the_legs_it_has_finished():
    from viewplan.ordering.distances import _projected_replan_grids

    assert _projected_replan_grids(0, [], 0, 4) == 4  # between legs, none finished: one grid a leg
    assert _projected_replan_grids(3, [], 3, 3) == 3 + 1 + 3 * 4  # the current leg's three and one more, for each
    assert _projected_replan_grids(7, [4, 3], 0, 2) == 7 + 7  # the finished legs' mean, 3.5 a leg
    assert _projected_replan_grids(9, [4], 5, 0) == 9  # a leg at its last attempt has none left
    most = 2 + (LOCAL_ATTEMPTS - 2) + LOCAL_ATTEMPTS * 3
    assert _projected_replan_grids(2, [LOCAL_ATTEMPTS] * 4, 2, 3) == most  # never above the most there can be
