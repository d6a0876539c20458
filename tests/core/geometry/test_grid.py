"""Occupancy grid on analytic shapes: inside occupied, outside free, clearance band occupied."""

import numpy as np
import pytest
import trimesh

from viewplan.geometry.grid import OccupancyGrid, build_occupancy_grid


def _box_distance(p, half):
    """Signed distance to an axis-aligned box centred at 0 (negative inside)."""
    q = np.abs(p) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return outside + inside


def test_box_inside_occupied_outside_free():
    half = np.array([10.0, 6.0, 4.0])
    mesh = trimesh.creation.box(extents=2 * half)
    grid = build_occupancy_grid(mesh, points_per_axis=40, margin_mm=5.0, clearance_mm=0.0)
    assert grid.shape == (40, 40, 40)
    assert np.allclose(grid.origin_mm, -half - 5.0)
    sd = _box_distance(grid.points(), half).reshape(grid.shape)
    tol = 1e-6
    assert grid.occupied[sd < -tol].all()
    assert not grid.occupied[sd > tol].any()
    assert grid.clearance_mm == 0.0


def test_sphere_clearance_band_occupied():
    radius, clearance = 10.0, 2.5
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    grid = build_occupancy_grid(mesh, points_per_axis=40, margin_mm=6.0, clearance_mm=clearance)
    r = np.linalg.norm(grid.points(), axis=1).reshape(grid.shape)
    tol = 0.05  # icosphere facets lie within 0.02 mm of the sphere here
    assert grid.occupied[r < radius + clearance - tol].all()
    assert not grid.occupied[r > radius + clearance + tol].any()
    band = (r > radius + tol) & (r < radius + clearance - tol)
    assert band.sum() > 100 and grid.occupied[band].all()


def test_hollow_box_cavity_is_free():
    outer = trimesh.creation.box(extents=(20.0, 20.0, 20.0))
    inner = trimesh.creation.box(extents=(10.0, 10.0, 10.0))
    inner.invert()
    shell = trimesh.util.concatenate([outer, inner])
    grid = build_occupancy_grid(shell, points_per_axis=41, margin_mm=4.0, clearance_mm=0.0)
    p = grid.points()
    m = np.abs(p).max(axis=1).reshape(grid.shape)
    tol = 1e-6
    assert not grid.occupied[m < 5.0 - tol].any()  # cavity
    assert grid.occupied[(m > 5.0 + tol) & (m < 10.0 - tol)].all()  # wall
    assert not grid.occupied[m > 10.0 + tol].any()  # outside


def test_helpers_index_nearest_free():
    mesh = trimesh.creation.box(extents=(10.0, 10.0, 10.0))
    grid = build_occupancy_grid(mesh, points_per_axis=21, margin_mm=5.0, clearance_mm=1.0)
    assert np.allclose(grid.spacing_mm, 1.0)
    idx = grid.index_of(np.array([[0.2, -0.3, 0.4], [100.0, 0.0, 0.0]]))
    assert idx.tolist() == [[10, 10, 10], [20, 10, 10]]
    assert np.allclose(grid.xyz_of(idx[:1]), [[0.0, 0.0, 0.0]])
    # the centre is occupied; the nearest free point lies beyond the clearance band
    p, i = grid.nearest_free(np.array([4.0, 0.2, 0.1]), return_index=True)
    assert not grid.occupied[tuple(i)]
    assert p[0] >= 6.0 - 1e-9 and abs(p[1]) < 1e-9 and abs(p[2]) < 1e-9
    assert grid.is_free(np.array([[9.0, 0.0, 0.0], [0.0, 0.0, 0.0], [50.0, 0.0, 0.0]])).tolist() == [True, False, False]
    assert grid.points(grid.occupied).shape == (int(grid.occupied.sum()), 3)


def test_errors():
    mesh = trimesh.creation.box()
    with pytest.raises(ValueError, match="points_per_axis"):
        build_occupancy_grid(mesh, points_per_axis=1, margin_mm=1.0)
    with pytest.raises(ValueError, match="clearance_mm"):
        build_occupancy_grid(mesh, points_per_axis=10, margin_mm=1.0, clearance_mm=-1.0)
    with pytest.raises(ValueError, match="margin_mm"):
        build_occupancy_grid(mesh, points_per_axis=10, margin_mm=-1.0)
    with pytest.raises(ValueError, match="occupied"):
        OccupancyGrid(np.zeros((3, 3)), np.zeros(3), np.ones(3))
    with pytest.raises(ValueError, match="spacing_mm"):
        OccupancyGrid(np.zeros((3, 3, 3), bool), np.zeros(3), np.zeros(3))
    full = OccupancyGrid(np.ones((3, 3, 3), bool), np.zeros(3), np.ones(3))
    with pytest.raises(ValueError, match="no free point"):
        full.nearest_free(np.zeros(3))


def test_progress_shares_follow_the_parts_own_work(monkeypatch):
    # long thin faces make many lattice points: the surface marks then take most of the estimated
    # work, and the share moves while they are made (one report per batch), never backwards
    import viewplan.geometry.grid as grid_module

    monkeypatch.setattr(grid_module, "LATTICE_BATCH_POINTS", 20_000)
    box = trimesh.creation.box(extents=(200.0, 2.0, 2.0))
    shares = []
    plain = build_occupancy_grid(box, points_per_axis=60, margin_mm=5.0, clearance_mm=1.0)
    reported = build_occupancy_grid(box, points_per_axis=60, margin_mm=5.0, clearance_mm=1.0, on_progress=shares.append)
    assert np.array_equal(plain.occupied, reported.occupied)  # progress changes nothing
    # more than the three step ends: the marks report per batch, each share in (0, 1], never backwards
    assert len(shares) > 3 and 0.0 < shares[0] and all(a <= b <= 1.0 for a, b in zip(shares, shares[1:]))
