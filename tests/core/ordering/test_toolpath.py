"""Tool path export: quaternions, JSON schema, CSV rows."""

import json

import numpy as np
import pytest

from viewplan.ordering.toolpath import TOOLPATH_SCHEMA, build_toolpath, matrix_to_quaternion, quaternion_to_matrix, toolpath_rows


def _random_rotations(n, seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return quaternion_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))


def _validate(instance, schema):
    """jsonschema when installed, else a small validator of this schema's keywords."""
    try:
        import jsonschema
    except ImportError:  # pragma: no cover - jsonschema ships with the test environment
        _mini_validate(instance, schema, schema)
    else:
        jsonschema.Draft202012Validator.check_schema(schema)
        jsonschema.Draft202012Validator(schema).validate(instance)


def _mini_validate(x, s, root):
    types = {"object": dict, "array": list, "number": (int, float), "integer": int, "string": str, "boolean": bool}
    if "const" in s:
        assert x == s["const"]
    if "type" in s:
        assert isinstance(x, types[s["type"]]), (x, s["type"])
    if isinstance(x, dict):
        for k in s.get("required", []):
            assert k in x, k
        props = s.get("properties", {})
        if s.get("additionalProperties") is False:
            assert set(x) <= set(props), set(x) - set(props)
        for k, v in x.items():
            if k in props:
                _mini_validate(v, props[k], root)
    if isinstance(x, list):
        assert len(x) >= s.get("minItems", 0) and len(x) <= s.get("maxItems", 10**9)
        for v in x:
            if "items" in s:
                _mini_validate(v, s["items"], root)
    if "minimum" in s:
        assert x >= s["minimum"]


def test_quaternions_unit_and_match_matrices():
    R = _random_rotations(500, seed=1)
    # add the awkward cases: identity and half turns about each axis
    special = np.stack([np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])])
    R = np.concatenate([R, special])
    q = matrix_to_quaternion(R)
    assert q.shape == (504, 4)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert np.all(q[:, 0] >= 0)
    assert np.allclose(quaternion_to_matrix(q), R, atol=1e-12)
    assert np.allclose(matrix_to_quaternion(np.eye(3)), [1, 0, 0, 0])
    assert matrix_to_quaternion(R.reshape(4, 126, 3, 3)).shape == (4, 126, 4)
    with pytest.raises(ValueError, match="R must be"):
        matrix_to_quaternion(np.eye(4))


def _toolpath(closed):
    R = _random_rotations(5, seed=4)
    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, :3, :3] = R
    poses[:, :3, 3] = np.arange(15.0).reshape(5, 3)
    order = np.array([2, 0, 4, 1, 3])
    pos = poses[order, :3, 3]
    legs = [np.zeros((0, 3))] + [np.stack([pos[i - 1], pos[i]]) for i in range(1, 5)]
    lengths = np.array([0.0] + [np.linalg.norm(pos[i] - pos[i - 1]) for i in range(1, 5)])
    closing = np.stack([pos[-1], pos[0]])
    return build_toolpath(
        poses, order, legs, lengths, viewpoint_id=order + 100, closed=closed,
        closing_leg=closing if closed else None,
        closing_length=float(np.linalg.norm(pos[0] - pos[-1])) if closed else None,
        provenance={"seed": 0},
    ), poses, order, lengths


@pytest.mark.parametrize("closed", [True, False])
def test_toolpath_validates_and_is_consistent(closed):
    tp, poses, order, lengths = _toolpath(closed)
    tp = json.loads(json.dumps(tp))  # what is written is what is validated
    _validate(tp, TOOLPATH_SCHEMA)
    assert [s["viewpoint_id"] for s in tp["stops"]] == (order + 100).tolist()
    for s, k in zip(tp["stops"], order):
        m = np.array(s["matrix"])
        assert np.allclose(m, poses[k])
        q = np.array(s["quaternion_wxyz"])
        assert np.linalg.norm(q) == pytest.approx(1.0) and q[0] >= 0
        assert np.allclose(quaternion_to_matrix(q), m[:3, :3], atol=1e-12)
        assert np.allclose(s["position_mm"], m[:3, 3])
    expected = lengths.sum() + (np.linalg.norm(poses[order[0], :3, 3] - poses[order[-1], :3, 3]) if closed else 0.0)
    assert tp["total_length_mm"] == pytest.approx(expected)
    assert ("closing_leg" in tp) == closed
    rows = toolpath_rows(tp)
    assert len(rows) == 5 and rows[1]["n_waypoints"] == 2 and rows[0]["qw"] >= 0
    assert set(rows[0]) >= {"stop", "viewpoint_id", "x_mm", "qw", "leg_length_mm", "m23"}


def test_schema_rejects_a_broken_toolpath():
    jsonschema = pytest.importorskip("jsonschema")
    tp, *_ = _toolpath(True)
    del tp["stops"][0]["quaternion_wxyz"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(tp, TOOLPATH_SCHEMA)


def test_build_errors():
    with pytest.raises(ValueError, match="poses"):
        build_toolpath(np.eye(4), np.array([0]), [np.zeros((0, 3))], np.zeros(1), np.zeros(1), closed=False)
    with pytest.raises(ValueError, match="legs"):
        build_toolpath(np.tile(np.eye(4), (2, 1, 1)), np.array([0, 1]), [np.zeros((0, 3))], np.zeros(2), np.zeros(2), closed=False)
    with pytest.raises(ValueError, match="closing_leg"):
        build_toolpath(np.tile(np.eye(4), (2, 1, 1)), np.array([0, 1]), [np.zeros((0, 3))] * 2, np.zeros(2), np.zeros(2), closed=True)


def test_home_stop_rule_and_assembly():
    from viewplan.ordering.stops import HOME_VIEWPOINT_ID, camera_stops, is_home, stop_poses, stop_positions, stop_viewpoint_ids
    from viewplan.ordering.toolpath import assemble_toolpath

    R = _random_rotations(3, 7)
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, :3] = R
    poses[:, :3, 3] = [[10.0, 0, 0], [0, 10.0, 0], [0, 0, 10.0]]
    home = [50.0, 0.0, 0.0]
    pos = stop_positions(poses, home)
    assert pos.shape == (4, 3) and np.array_equal(pos[3], home)
    order = np.array([3, 1, 0, 2])  # the tour starts at home
    assert is_home(order, 3).tolist() == [True, False, False, False]
    assert camera_stops(order, 3).tolist() == [1, 0, 2]
    assert stop_viewpoint_ids(np.array([7, 8, 9]), order).tolist() == [HOME_VIEWPOINT_ID, 8, 7, 9]
    assert np.array_equal(stop_poses(poses, home)[3], np.r_[np.c_[np.eye(3), home], [[0, 0, 0, 1]]])
    with pytest.raises(ValueError, match="home_mm"):
        stop_positions(poses, [1.0, np.nan, 0.0])

    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    legs = [pos[[a, b]] for a, b in zip(order, np.roll(order, -1))]
    path = assemble_toolpath(poses, order, legs, d, np.array([7, 8, 9]), home_mm=home, closed=True)
    doc = path.document
    _validate(doc, TOOLPATH_SCHEMA)
    assert [s["viewpoint_id"] for s in doc["stops"]] == [-1, 8, 7, 9]
    assert doc["stops"][0]["position_mm"] == home
    assert path.waypoint_indptr.tolist() == [0, 2, 4, 6, 8] and not path.detour.any()
    assert doc["total_length_mm"] == pytest.approx(sum(d[a, b] for a, b in zip(order, np.roll(order, -1))))
    assert json.loads(path.json_text()) == doc and path.csv_text().count("\n") == 5
    with pytest.raises(ValueError, match="legs"):
        assemble_toolpath(poses, order, legs[:2], d, np.array([7, 8, 9]), home_mm=home, closed=True)
