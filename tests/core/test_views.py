"""The camera's view of a stop: shaded part, and exactly the mask's pixels tinted."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from viewplan.geometry.raycast import PartScene
from viewplan.masks import camera_intrinsics, render_mask
from viewplan.views import BACKGROUND_RGB, render_stop_views, view_step


def _looking_down(height_mm: float = 30.0) -> np.ndarray:
    """Camera above the box looking down -z (camera +Z = part -Z, +X = part +X, +Y = part -Y)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (1.0, 2.0, height_mm)
    return T


def _coloured(rgb: np.ndarray) -> np.ndarray:
    """Pixels that are not a shade of grey: the tint and the outline."""
    return ~((rgb[..., 0] == rgb[..., 1]) & (rgb[..., 1] == rgb[..., 2]))


@pytest.mark.parametrize("size", [(64, 48), (600, 400)])
def test_the_tinted_pixels_of_a_view_are_the_masks(size):
    box = trimesh.creation.box((20.0, 20.0, 20.0)).subdivide().subdivide()
    top = np.flatnonzero(box.face_normals[:, 2] > 0.9)
    half = top[box.triangles_center[top, 0] > 0]  # the top face's +x half is measurable
    w, h = size
    pose = _looking_down()
    mask = render_mask(box, pose, half, fov_h_deg=60.0, fov_v_deg=45.0, width_px=w, height_px=h, sigma_px=1.0)
    intr = camera_intrinsics(60.0, 45.0, w, h)
    view = render_stop_views(PartScene(box), pose[None], mask[None], intr, box.face_normals)[0]
    s = view_step(w, h)
    sub = mask[s // 2::s, s // 2::s]
    assert view.shape == sub.shape + (3,)
    assert mask.any() and (~mask).any()
    np.testing.assert_array_equal(_coloured(view), sub)
    # the part is shaded where it is not measured, the background dark where the rays miss
    grey = ~sub & np.all(view != BACKGROUND_RGB, axis=-1)
    assert grey.any() and np.all(view[~sub & ~grey] == BACKGROUND_RGB)


def test_views_refuse_masks_that_do_not_match_the_intrinsics():
    box = trimesh.creation.box((20.0, 20.0, 20.0))
    with pytest.raises(ValueError, match="intrinsics"):
        render_stop_views(PartScene(box), _looking_down()[None], np.zeros((1, 10, 10), bool),
                          camera_intrinsics(60.0, 45.0, 12, 10), box.face_normals)


def test_several_stops_cast_together_give_the_views_of_one_stop_per_cast(monkeypatch):
    import viewplan.views as views

    box = trimesh.creation.box((20.0, 20.0, 20.0)).subdivide()
    top = np.flatnonzero(box.face_normals[:, 2] > 0.9)
    w, h = 64, 48
    poses = []
    for i, x in enumerate(np.linspace(-4.0, 4.0, 7)):  # seven stops, each its own view
        p = _looking_down(25.0 + i)
        p[0, 3] = x
        poses.append(p)
    poses = np.stack(poses)
    masks = np.stack([render_mask(box, p, top, fov_h_deg=60.0, fov_v_deg=45.0, width_px=w, height_px=h, sigma_px=1.0)
                      for p in poses])
    intr = camera_intrinsics(60.0, 45.0, w, h)
    done: list[int] = []
    together = render_stop_views(PartScene(box), poses, masks, intr, box.face_normals, on_progress=done.append)
    assert views.CAST_RAYS >= 7 * w * h and done == list(range(1, 8))  # one cast held them all
    monkeypatch.setattr(views, "CAST_RAYS", 3 * w * h)  # three stops a cast, then the rest
    np.testing.assert_array_equal(render_stop_views(PartScene(box), poses, masks, intr, box.face_normals), together)
    monkeypatch.setattr(views, "CAST_RAYS", 1)  # one stop a cast
    np.testing.assert_array_equal(render_stop_views(PartScene(box), poses, masks, intr, box.face_normals), together)
    assert len({together[i].tobytes() for i in range(7)}) == 7


def _colour_numpy(shade, hit, mask):
    """The views' colouring as numpy array expressions (what the compiled kernel replaced)."""
    import scipy.ndimage as ndi

    from viewplan.views import _TINT_SHARE, BACKGROUND_RGB, OUTLINE_RGB, TINT_RGB

    grey = np.where(hit, 70.0 + 170.0 * shade, 0.0)
    rgb = np.repeat(grey[..., None], 3, axis=2)
    rgb[~hit] = BACKGROUND_RGB
    rgb[mask] = (1.0 - _TINT_SHARE) * rgb[mask] + _TINT_SHARE * np.asarray(TINT_RGB, dtype=np.float64)
    edge = mask & ~ndi.binary_erosion(mask, border_value=0)
    rgb[edge] = OUTLINE_RGB
    out = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    inside = mask & ~edge
    out[inside, 1] = np.maximum(out[inside, 1], out[inside, 0].astype(np.int16) + 1).clip(0, 255).astype(np.uint8)
    return out


def test_the_compiled_colouring_gives_numpys_bytes():
    from viewplan.views import _colour

    rng = np.random.default_rng(3)
    for trial in range(40):
        h, w = (int(v) for v in rng.integers(1, 40, 2))
        shade = rng.random((h, w))
        shade[rng.random((h, w)) < 0.1] = rng.choice([0.0, 1.0, 0.5, 1 / 3])  # exact halves and ends
        hit = rng.random((h, w)) < 0.8
        mask = rng.random((h, w)) < (0.9 if trial % 2 else 0.4)  # blobs touching the image's border
        if trial % 5 == 0:
            mask[:] = True
        assert np.array_equal(_colour(shade, hit, mask), _colour_numpy(shade, hit, mask)), trial
