"""The top-up with tilted views: a sample a normal pose cannot see gets a tilted pose that measures it."""

from __future__ import annotations

import numpy as np
import trimesh

from viewplan.config import CameraConfig
from viewplan.constants import REASON_COLLISION, REASON_VALID
from viewplan.coverage.samples import sample_coverage
from viewplan.coverage.topup import topup_candidates
from viewplan.coverage.visibility import ViewCriteria, build_face_blocks, cast_visibility_chunk
from viewplan.geometry.raycast import PartScene


def _box_with_slot(width: float, depth: float) -> trimesh.Trimesh:
    """An 80 x 80 x 40 box (top z = 20) with a slot ``width`` wide in x, 60 long in y, ``depth`` deep."""
    box = trimesh.creation.box(extents=(80, 80, 40))
    cut = trimesh.creation.box(extents=(width, 60, depth + 0.02),
                               transform=trimesh.transformations.translation_matrix((0, 0, 20 - depth / 2 + 0.01)))
    return box.difference(cut, engine="manifold")


def _slot_floor_samples(part, samples):
    """Samples on the slot's floor within 3 mm of its walls (x = +-15): their normal cameras touch a wall."""
    p = samples.point
    return np.flatnonzero((np.abs(p[:, 2] + 5.0) < 1e-6) & (np.abs(p[:, 0]) > 12.0) & (np.abs(p[:, 1]) < 25.0))


def test_a_slot_floor_sample_whose_normal_pose_collides_is_rescued_and_measured():
    part = _box_with_slot(width=30.0, depth=25.0)
    assert part.is_watertight
    scene = PartScene(part)
    s = sample_coverage(part, 1.5, seed=0)
    idx = _slot_floor_samples(part, s)
    assert idx.size > 5
    kw = dict(spacing_mm=1.5, scan_distance_mm=20.0, sphere_radius_mm=4.0, seed=0)
    normal_only = topup_candidates(scene, part, s.point[idx], s.normal[idx], s.face[idx], **kw)
    assert np.all(normal_only.reason == REASON_COLLISION) and not normal_only.tilted.any()

    t = topup_candidates(scene, part, s.point[idx], s.normal[idx], s.face[idx], tilt_deg=45.0, glance_max_deg=60.0,
                         tilt_rings=3, tilt_azimuths=8, **kw)
    tilted = np.flatnonzero(t.tilted)
    assert tilted.size == normal_only.points  # every thinned point got a tilted pose, kept beside its normal one
    assert np.all(t.reason[tilted] == REASON_VALID)
    # each tilted pose measures the sample it is aimed at (frustum, depth, glance, occlusion), and stays in the glance
    cam = CameraConfig()
    blocks = build_face_blocks(t.seed_point[tilted], part.face_normals[t.seed_index[tilted]], face=t.seed_index[tilted])
    indptr, indices, _ = cast_visibility_chunk(scene, t.poses[tilted], blocks, ViewCriteria.from_camera(cam))
    for j in range(tilted.size):
        assert j in indices[indptr[j] : indptr[j + 1]]
    axis = t.poses[tilted][:, :3, 2]
    cos = -np.einsum("ij,ij->i", axis, part.face_normals[t.seed_index[tilted]])
    assert np.all(np.degrees(np.arccos(np.clip(cos, -1, 1))) <= 45.0 + 1e-6)


def test_the_topup_is_deterministic():
    part = _box_with_slot(width=30.0, depth=25.0)
    scene = PartScene(part)
    s = sample_coverage(part, 1.5, seed=0)
    idx = _slot_floor_samples(part, s)
    kw = dict(spacing_mm=1.5, scan_distance_mm=20.0, sphere_radius_mm=4.0, seed=3, tilt_deg=45.0, glance_max_deg=60.0)
    a = topup_candidates(scene, part, s.point[idx], s.normal[idx], s.face[idx], **kw)
    b = topup_candidates(scene, part, s.point[idx], s.normal[idx], s.face[idx], **kw)
    assert a.poses.tobytes() == b.poses.tobytes() and a.seed_index.tobytes() == b.seed_index.tobytes()
