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


def _numpy_marks(mesh, step_mm, lo, spacing, shape):
    """The surface marks as numpy computes them, every lattice point at once (the reference)."""
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    edges = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)
    k_face = np.maximum(np.ceil(edges.max(axis=1) / step_mm), 1).astype(np.int64)
    marks = []
    for k in np.unique(k_face):
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        keep = (i + j) <= k
        u, w = (i[keep] / k)[None, :, None], (j[keep] / k)[None, :, None]
        t = tri[k_face == k]
        pts = (t[:, None, 0] + u * (t[:, None, 1] - t[:, None, 0]) + w * (t[:, None, 2] - t[:, None, 0])).reshape(-1, 3)
        idx = np.clip(np.rint((pts - lo) / spacing).astype(np.int64), 0, shape - 1)
        marks.append(np.ravel_multi_index(idx.T, tuple(shape)))
    flat = np.unique(np.concatenate(marks))
    return np.stack(np.unravel_index(flat, tuple(shape)), axis=1)


@pytest.mark.parametrize("seed", range(4))
def test_the_compiled_surface_marks_are_numpys(seed, monkeypatch):
    import viewplan.geometry.grid as grid_module

    rng = np.random.default_rng(seed)
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=float(rng.uniform(5, 40)))
    mesh.vertices += rng.normal(scale=0.5, size=mesh.vertices.shape)
    sliver = trimesh.Trimesh([[0, 0, 0], [60, 0.3, 0], [30, 0.2, 0.05]], [[0, 1, 2]])  # long and thin, past the grid
    mesh = trimesh.util.concatenate([mesh, sliver])
    lo = mesh.bounds[0] + rng.uniform(0, 3, 3)  # some lattice points fall outside the grid: clipped
    spacing = rng.uniform(0.3, 2.0, 3)
    shape = np.array([int(x) for x in rng.integers(20, 60, 3)])
    step = 0.5 * float(spacing.min())
    if seed == 0:  # a box's lattice points on integers, exactly half-way between grid points (half to even)
        mesh = trimesh.util.concatenate([trimesh.creation.box(extents=(8.0, 6.0, 4.0)), sliver])
        lo, spacing, step = np.full(3, -6.5), np.ones(3), 0.5
    monkeypatch.setattr(grid_module, "LATTICE_BATCH_POINTS", 5_000)  # many kernel calls, faces split across them
    got = grid_module._surface_marks(mesh, step, lo, spacing, shape)
    assert np.array_equal(got, _numpy_marks(mesh, step, lo, spacing, shape))
    assert got.dtype == np.int64 and len(got) > 100
