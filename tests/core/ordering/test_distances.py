"""Collision-free distances: invariants, exact straight legs, detours around a wall and a sphere."""

import numpy as np
import pytest
import trimesh

from viewplan._open3d import o3d
from viewplan.ordering.distances import (
    MIN_DISTANCE_MM,
    assemble_distance_matrix,
    compute_distance_matrix,
    compute_distance_rows,
    leg_waypoints,
    polyline_length,
    segments_clear,
    tour_legs,
)
from viewplan.geometry.grid import build_occupancy_grid, mesh_scene

RADIUS, CLEARANCE = 8.0, 1.5


@pytest.fixture(scope="module")
def sphere_case():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=RADIUS)
    grid = build_occupancy_grid(mesh, points_per_axis=40, margin_mm=10.0, clearance_mm=CLEARANCE)
    rng = np.random.default_rng(3)
    u = rng.normal(size=(14, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    positions = 15.0 * u
    matrix = compute_distance_matrix(grid, positions, mesh=mesh, clearance_mm=CLEARANCE, chunk_sources=5)
    return mesh, grid, positions, matrix


@pytest.fixture(scope="module")
def wall_case():
    # a thin wall in the plane x = 0, 30 mm tall in y, long in z
    mesh = trimesh.creation.box(extents=(2.0, 30.0, 80.0))
    grid = build_occupancy_grid(mesh, points_per_axis=48, margin_mm=12.0, clearance_mm=1.0)
    return mesh, grid


def _leg_clear_of_mesh(mesh, points, min_distance):
    """Dense samples of a polyline are outside the mesh and at least min_distance from it."""
    scene = mesh_scene(mesh)
    samples = []
    for a, b in zip(points[:-1], points[1:]):
        t = np.linspace(0.0, 1.0, max(2, int(np.ceil(np.linalg.norm(b - a) / 0.05)) + 1))[:, None]
        samples.append(a + t * (b - a))
    s = np.concatenate(samples).astype(np.float32)
    sd = scene.compute_signed_distance(o3d.core.Tensor(s), nsamples=5).numpy()
    rays = np.concatenate([points[:-1], points[1:] - points[:-1]], axis=1).astype(np.float32)
    crossing = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy() <= 1.0
    return bool(sd.min() >= min_distance and not crossing.any()), float(sd.min())


def test_matrix_invariants(sphere_case):
    mesh, grid, positions, d = sphere_case
    n = len(positions)
    assert d.shape == (n, n)
    assert np.array_equal(d, d.T)
    assert np.all(np.diag(d) == 0)
    straight = np.linalg.norm(positions[:, None] - positions[None], axis=2)
    off = ~np.eye(n, dtype=bool)
    assert np.all(d[off] >= straight[off] - 1e-9)
    i, j = np.triu_indices(n, 1)
    clear = segments_clear(grid, positions[i], positions[j], mesh_scene_or_mesh=mesh)
    assert clear.any() and (~clear).any()
    assert np.allclose(d[i[clear], j[clear]], straight[i[clear], j[clear]], rtol=0, atol=1e-9)
    assert np.all(d[i[~clear], j[~clear]] > straight[i[~clear], j[~clear]])


def test_sphere_detours_near_analytic(sphere_case):
    _mesh, _grid, positions, d = sphere_case
    rho, r = RADIUS + CLEARANCE, 15.0
    u = positions / r
    theta = np.arccos(np.clip(u @ u.T, -1, 1))
    a = np.arccos(rho / r)
    wrap = theta > 2 * a + 0.05
    analytic = 2 * np.sqrt(r * r - rho * rho) + rho * (theta - 2 * a)
    ratio = d[wrap] / analytic[wrap]
    assert wrap.sum() >= 10
    assert ratio.min() > 0.99 and ratio.max() < 1.08 and ratio.mean() < 1.03


def test_wall_detour(wall_case):
    mesh, grid = wall_case
    a, b = np.array([-10.0, 0.0, 0.0]), np.array([10.0, 0.0, 0.0])
    rows = compute_distance_rows(grid, np.stack([a, b]), np.array([0, 1]), mesh_scene_or_mesh=mesh, clearance_mm=1.0)
    d = assemble_distance_matrix([rows], [np.array([0, 1])])[0, 1]
    # over the top edge of the wall, inflated by the clearance
    c, half_t, half_h = 1.0, 1.0, 15.0
    analytic = 2 * np.hypot(10.0 - half_t - c, half_h + c) + 2 * (half_t + c)
    assert d > 20.0
    assert analytic * 0.97 < d < analytic * 1.03
    legs = leg_waypoints(grid, a, b, mesh_scene_or_mesh=mesh, clearance_mm=1.0)
    assert np.allclose(legs[0], a) and np.allclose(legs[-1], b) and len(legs) > 2
    assert polyline_length(legs) == pytest.approx(d, rel=1e-9)
    ok, closest = _leg_clear_of_mesh(mesh, legs, 1.0 - 0.5 * np.linalg.norm(grid.spacing_mm))
    assert ok, closest


def test_every_leg_in_free_space_and_matches_matrix(sphere_case):
    mesh, grid, positions, d = sphere_case
    tol = 0.5 * float(np.linalg.norm(grid.spacing_mm))
    for i, j in [(0, 1), (2, 7), (3, 9), (5, 11), (4, 13), (6, 10)]:
        legs = leg_waypoints(grid, positions[i], positions[j], mesh_scene_or_mesh=mesh, clearance_mm=CLEARANCE)
        assert np.allclose(legs[0], positions[i]) and np.allclose(legs[-1], positions[j])
        assert polyline_length(legs) == pytest.approx(d[i, j], rel=1e-9)
        ok, closest = _leg_clear_of_mesh(mesh, legs, CLEARANCE - tol)
        assert ok, (i, j, closest)


def test_chunks_are_independent(sphere_case):
    mesh, grid, positions, d = sphere_case
    scene = mesh_scene(mesh)
    a = compute_distance_rows(grid, positions, np.arange(0, 6), mesh_scene_or_mesh=scene)
    b = compute_distance_rows(grid, positions, np.arange(6, 14), mesh_scene_or_mesh=scene)
    assert np.array_equal(assemble_distance_matrix([b, a], [np.arange(6, 14), np.arange(0, 6)]), d)


def test_chunks_of_one_process_share_one_context_and_threads_get_the_same_rows(sphere_case):
    from concurrent.futures import ThreadPoolExecutor

    from viewplan.ordering import distances

    mesh, grid, positions, d = sphere_case
    scene = mesh_scene(mesh)
    made = []
    real = distances._Context

    class Counting(real):
        def __init__(self, *args, **kwargs):
            made.append(1)
            super().__init__(*args, **kwargs)

    distances._CONTEXTS.pop(grid, None)
    try:
        distances._Context = Counting
        spans = [np.arange(s, min(s + 3, 14)) for s in range(0, 14, 3)]
        with ThreadPoolExecutor(2) as pool:
            rows = list(pool.map(lambda src: compute_distance_rows(grid, positions, src, mesh_scene_or_mesh=scene), spans))
    finally:
        distances._Context = real
    assert len(made) == 1  # five chunks, two at a time: one context
    assert np.array_equal(assemble_distance_matrix(rows, spans), d)
    # other viewpoints on the same grid get their own
    other = compute_distance_rows(grid, positions[:5] * 1.1, np.arange(5), mesh_scene_or_mesh=scene)
    assert other.shape == (5, 5) and len(distances._CONTEXTS[grid]) == 2


def test_shared_grid_point_and_occupied_viewpoint(sphere_case):
    mesh, grid, _positions, _d = sphere_case
    p = np.array([[13.0, 0.0, 0.0], [13.0 + 0.01, 0.0, 0.0], [13.0, 0.0, 0.0], [-13.0, 0.0, 0.0]])
    # inside the clearance band: enters the grid at its nearest free point
    q = np.array([[0.0, RADIUS + 0.5, 0.0]])
    pos = np.concatenate([p, q])
    rows = compute_distance_rows(grid, pos, np.arange(len(pos)), mesh_scene_or_mesh=mesh)
    d = assemble_distance_matrix([rows], [np.arange(len(pos))])
    off = ~np.eye(len(pos), dtype=bool)
    assert np.all(d[off] >= MIN_DISTANCE_MM)
    assert d[0, 1] == pytest.approx(0.01, abs=1e-12)  # one grid point, straight: exact
    assert d[0, 2] == MIN_DISTANCE_MM  # identical positions: the floor
    legs = leg_waypoints(grid, q[0], p[3], mesh_scene_or_mesh=mesh)
    assert np.allclose(legs[0], q[0])
    assert grid.is_free(legs[1:2])[0] and not grid.is_free(legs[0:1])[0]
    assert polyline_length(legs) == pytest.approx(d[4, 3], rel=1e-9)


def test_errors(sphere_case):
    mesh, grid, positions, _d = sphere_case
    with pytest.raises(ValueError, match="positions"):
        compute_distance_rows(grid, positions[:, :2], np.arange(2), mesh_scene_or_mesh=mesh)
    with pytest.raises(ValueError, match="source_index"):
        compute_distance_rows(grid, positions, np.array([99]), mesh_scene_or_mesh=mesh)
    with pytest.raises(ValueError, match="clearance_mm"):
        compute_distance_rows(grid, positions, np.arange(2), mesh_scene_or_mesh=mesh, clearance_mm=3.0)
    with pytest.raises(TypeError, match="mesh_scene_or_mesh"):
        compute_distance_rows(grid, positions, np.arange(2), mesh_scene_or_mesh="mesh")
    rows = compute_distance_rows(grid, positions, np.arange(3), mesh_scene_or_mesh=mesh)
    with pytest.raises(ValueError, match="cover every row"):
        assemble_distance_matrix([rows], [np.arange(3)])


def test_tour_legs_match_leg_waypoints(sphere_case):
    mesh, grid, positions, d = sphere_case
    order = np.array([0, 5, 2, 7, 3, 9])
    legs = tour_legs(grid, positions, order, mesh_scene_or_mesh=mesh, closed=True)
    assert len(legs) == len(order)
    for leg, a, b in zip(legs, order, np.roll(order, -1)):
        assert np.allclose(leg[0], positions[a]) and np.allclose(leg[-1], positions[b])
        assert polyline_length(leg) == pytest.approx(d[a, b], rel=1e-9)
        assert np.array_equal(leg, leg_waypoints(grid, positions[a], positions[b], mesh_scene_or_mesh=mesh))
    assert len(tour_legs(grid, positions, order, mesh_scene_or_mesh=mesh, closed=False)) == len(order) - 1


def test_tour_legs_checked_a_few_at_a_time_are_the_same_legs(sphere_case, monkeypatch):
    import viewplan.ordering.distances as distances_module

    mesh, grid, positions, _d = sphere_case
    order = np.array([0, 5, 2, 7, 3, 9])
    whole = tour_legs(grid, positions, order, mesh_scene_or_mesh=mesh, closed=True)
    monkeypatch.setattr(distances_module, "STRAIGHT_CHECK_LEGS", 1)  # one straight segment a call
    seen = []
    legs = tour_legs(grid, positions, order, mesh_scene_or_mesh=mesh, closed=True, on_leg=seen.append)
    assert len(legs) == len(whole) and all(np.array_equal(a, b) for a, b in zip(legs, whole))
    assert seen == sorted(seen) and len(seen) == 1 + 2 * len(order) and seen[-1] == pytest.approx(len(order))


def test_distance_rows_count_their_set_up_then_each_row(sphere_case):
    from viewplan.ordering.distances import ROW_SETUP_SHARE, compute_distance_rows

    mesh, grid, positions, _d = sphere_case
    source = np.arange(4)
    quiet = compute_distance_rows(grid, positions, source, mesh_scene_or_mesh=mesh)
    seen = []
    told = compute_distance_rows(grid, positions, source, mesh_scene_or_mesh=mesh, on_progress=seen.append)
    assert np.array_equal(quiet, told)  # reported, never acted on
    assert seen[0] == pytest.approx(ROW_SETUP_SHARE * 4) and seen == sorted(seen) and seen[-1] == pytest.approx(4.0)
    assert len(seen) == 1 + 4
