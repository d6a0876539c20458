"""Masks: 1-pixels back-project onto measurable faces, occlusion respected, Otsu edge cases."""

import numpy as np
import pytest
import scipy.ndimage as ndi
import trimesh

from viewplan.geometry.grid import mesh_scene
from viewplan.masks import camera_intrinsics, otsu_threshold, pixel_rays, render_mask, render_masks

FOV_H, FOV_V, W, H = 60.0, 45.0, 64, 48


def _scene(with_occluder):
    target = trimesh.creation.box(extents=(10.0, 10.0, 2.0))
    target.apply_translation((0.0, 0.0, 30.0))
    parts = [target]
    if with_occluder:  # a plate covering the left half (x < 0) of the view of the target
        occ = trimesh.creation.box(extents=(10.0, 30.0, 1.0))
        occ.apply_translation((-5.0, 0.0, 15.0))
        parts.append(occ)
    mesh = trimesh.util.concatenate(parts)
    front = np.flatnonzero(np.isclose(mesh.face_normals[:, 2], -1.0) & np.isclose(mesh.triangles_center[:, 2], 29.0))
    assert len(front) == 2
    return mesh, front


def _back_project(mask, depth):
    """Part-frame points on the plane z = depth seen by the mask's 1-pixels (identity pose)."""
    intr = camera_intrinsics(FOV_H, FOV_V, W, H)
    r, c = np.nonzero(mask)
    return pixel_rays(intr, r, c) * depth


def test_intrinsics():
    intr = camera_intrinsics(90.0, 90.0, 512, 256)
    assert intr["fx"] == pytest.approx(256.0) and intr["fy"] == pytest.approx(128.0)
    assert (intr["cx"], intr["cy"]) == (256.0, 128.0)
    assert np.allclose(intr["K"], [[256, 0, 256], [0, 128, 128], [0, 0, 1]])
    with pytest.raises(ValueError, match="fov_h_deg"):
        camera_intrinsics(180.0, 90.0, 10, 10)


def test_mask_back_projects_onto_measurable_faces():
    mesh, front = _scene(with_occluder=False)
    mask, raw = render_masks(mesh, np.eye(4)[None], [front], fov_h_deg=FOV_H, fov_v_deg=FOV_V, width_px=W, height_px=H, return_raw=True)
    mask, raw = mask[0], raw[0]
    assert raw.sum() > 50
    p = _back_project(raw, 29.0)
    assert np.all(np.abs(p[:, :2]) <= 5.0 + 1e-6)
    # the expected footprint: pixel centres whose rays meet the 10 x 10 square at z = 29
    intr = camera_intrinsics(FOV_H, FOV_V, W, H)
    rr, cc = np.mgrid[0:H, 0:W]
    q = pixel_rays(intr, rr.ravel(), cc.ravel()) * 29.0
    expected = (np.abs(q[:, :2]) < 5.0).all(axis=1).reshape(H, W)
    assert (raw != expected).sum() <= 0.1 * expected.sum()
    # smoothing + Otsu only moves the boundary
    assert not (mask & ~ndi.binary_dilation(raw, iterations=1)).any()
    assert not (raw & ~ndi.binary_dilation(mask, iterations=1)).any()


def test_occluded_face_gives_no_pixels():
    mesh, front = _scene(with_occluder=True)
    raw = render_mask(mesh, np.eye(4), front, fov_h_deg=FOV_H, fov_v_deg=FOV_V, width_px=W, height_px=H, sigma_px=0.0)
    p = _back_project(raw, 29.0)
    assert raw.sum() > 20
    # the occluder (x in [-10, 0] at z = 15) hides x < 0 at z = 29
    assert np.all(p[:, 0] > 0.0)
    # a face hidden completely: the plate moved in front of the whole target
    hidden = trimesh.util.concatenate([mesh.copy(), trimesh.creation.box(extents=(30, 30, 1)).apply_translation((0, 0, 10))])
    none = render_mask(hidden, np.eye(4), front, fov_h_deg=FOV_H, fov_v_deg=FOV_V, width_px=W, height_px=H)
    assert not none.any()


def test_batch_box_and_full_cast_agree_and_rerun_identical(monkeypatch):
    mesh, front = _scene(with_occluder=True)
    rng = np.random.default_rng(0)
    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[:, :3, 3] = rng.normal(scale=2.0, size=(4, 3))
    faces = [front, front[:1], np.arange(len(mesh.faces)), np.zeros(0, dtype=int)]
    a = render_masks(mesh, poses, faces, fov_h_deg=FOV_H, fov_v_deg=FOV_V, width_px=W, height_px=H)
    scene = mesh_scene(mesh)  # without vertices/faces: every pixel is cast
    b = render_masks(scene, poses, faces, fov_h_deg=FOV_H, fov_v_deg=FOV_V, width_px=W, height_px=H)
    c = render_masks(mesh, poses, faces, fov_h_deg=FOV_H, fov_v_deg=FOV_V, width_px=W, height_px=H)
    assert a.shape == (4, H, W) and a.dtype == bool
    assert np.array_equal(a, b) and np.array_equal(a, c)
    assert not a[3].any()
    single = render_mask(mesh, poses[1], faces[1], fov_h_deg=FOV_H, fov_v_deg=FOV_V, width_px=W, height_px=H)
    assert np.array_equal(single, a[1])
    # the progress counts each pose's pixels, then each call's rays once cast and each of its poses once smoothed
    # (one pose a call here): the same masks
    import viewplan.masks as masks_module

    seen = []
    monkeypatch.setattr(masks_module, "RAYS_PER_CALL", 1)  # one pose per call
    d = render_masks(mesh, poses, faces, fov_h_deg=FOV_H, fov_v_deg=FOV_V, width_px=W, height_px=H,
                     on_progress=seen.append)
    assert np.array_equal(a, d)
    assert seen == sorted(seen) and seen[-1] == pytest.approx(4.0) and len(seen) >= 3 + 3 * 2  # (pose 3 has no faces)


def test_otsu_edge_cases():
    assert otsu_threshold(np.zeros(10)) is None
    t = otsu_threshold(np.r_[np.zeros(50), np.ones(50) * 0.9, [0.05, 0.85]])
    assert 0.05 < t < 0.85
    mesh, front = _scene(with_occluder=False)
    # all-0 and all-1 images stay as they are
    none = render_mask(mesh, np.eye(4), np.zeros(0, dtype=int), fov_h_deg=FOV_H, fov_v_deg=FOV_V, width_px=W, height_px=H)
    assert not none.any()
    close = np.eye(4)
    close[2, 3] = 28.5  # 0.5 mm in front of the face: it fills the image
    full = render_mask(mesh, close, front, fov_h_deg=FOV_H, fov_v_deg=FOV_V, width_px=W, height_px=H)
    assert full.all()


def test_errors():
    mesh, front = _scene(with_occluder=False)
    with pytest.raises(ValueError, match="pose"):
        render_mask(mesh, np.eye(3), front, fov_h_deg=FOV_H, fov_v_deg=FOV_V)
    with pytest.raises(ValueError, match="one entry per pose"):
        render_masks(mesh, np.eye(4)[None], [], fov_h_deg=FOV_H, fov_v_deg=FOV_V)
    with pytest.raises(ValueError, match="outside"):
        render_mask(mesh, np.eye(4), np.array([999]), fov_h_deg=FOV_H, fov_v_deg=FOV_V, width_px=8, height_px=8)


def test_the_compiled_rays_are_numpys_product_rounded_to_float32():
    """The rays of a call: each pixel's `pixel_rays` turned by its pose as numpy's ``@`` turns it, in float32."""
    from viewplan.masks import _batch_rays, _pixel_table

    rng = np.random.default_rng(5)
    intr = camera_intrinsics(62.0, 47.0, 160, 120)
    table = _pixel_table(intr)
    rows, cols = np.divmod(np.arange(160 * 120), 160)
    assert np.array_equal(table, pixel_rays(intr, rows, cols))
    poses = np.tile(np.eye(4), (6, 1, 1))
    for i in range(6):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        poses[i, :3, :3], poses[i, :3, 3] = q, rng.normal(scale=80.0, size=3)
    batch = [(i, np.sort(rng.choice(table.shape[0], int(rng.integers(1, 6000)), replace=False)), np.zeros(1, np.int64))
             for i in (4, 0, 5, 2)]
    rays = _batch_rays(batch, table, poses)
    at = 0
    for i, pix, _ in batch:
        d = table[pix] @ poses[i, :3, :3].T
        assert np.array_equal(rays[at:at + len(pix), 3:], d.astype(np.float32)), i
        assert np.array_equal(rays[at:at + len(pix), :3], np.broadcast_to(poses[i, :3, 3].astype(np.float32), (len(pix), 3)))
        at += len(pix)
    assert at == rays.shape[0]
