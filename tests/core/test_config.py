"""The configuration model: defaults, TOML round trip, impossible values named."""

from __future__ import annotations

import pytest

from viewplan.config import ConfigError, PlanConfig, dump_toml, load_config


def test_study_defaults():
    c = PlanConfig()
    cam = c.camera
    assert (cam.scan_distance_mm, cam.fov_h_deg, cam.fov_v_deg) == (20, 120, 120)
    assert (cam.dov_min_mm, cam.dov_max_mm, cam.glance_max_deg, cam.sphere_radius_mm) == (18, 22, 60, 4)
    assert c.sampling.seed_fraction == 0.10
    assert (c.tour.ants, c.tour.iterations, c.tour.alpha, c.tour.beta, c.tour.rho, c.tour.q) == (40, 200, 1, 10, 0.5, 10)
    assert c.grid.points_per_axis == 200 and c.clearance_mm == 4


def test_toml_round_trip(tmp_path):
    text = dump_toml(PlanConfig())
    p = tmp_path / "c.toml"
    p.write_text(text)
    assert load_config(p) == PlanConfig()
    p.write_text("seed = 7\n[camera]\nscan_distance_mm = 21.0\n")
    c = load_config(p)
    assert c.seed == 7 and c.camera.scan_distance_mm == 21.0 and c.camera.fov_h_deg == 120


@pytest.mark.parametrize(
    "text, field",
    [
        ("[camera]\nfov_h_deg = 180\n", "camera.fov_h_deg"),
        ("[camera]\nfov_v_deg = 200\n", "camera.fov_v_deg"),
        ("[camera]\ndov_min_mm = 25\ndov_max_mm = 22\n", "dov_min_mm"),
        ("[camera]\nscan_distance_mm = -1\n", "camera.scan_distance_mm"),
        ("[camera]\nsphere_radius_mm = 20\n", "sphere_radius_mm"),
        ("[camera]\nsphere_radius_mm = -2\n", "camera.sphere_radius_mm"),
        ("[camera]\nscan_distanse_mm = 20\n", "scan_distanse_mm"),
        ("[nonsense]\na = 1\n", "nonsense"),
        ("[sampling]\nseed_fraction = 0\n", "sampling.seed_fraction"),
        ("[tour]\nrho = 0\n", "tour.rho"),
        # refused at once, not late in the plan
        ("[camera]\nscan_distance_mm = 30\n", "camera.scan_distance_mm"),
        ("[camera]\nscan_distance_mm = 10\nsphere_radius_mm = 2\n", "camera.scan_distance_mm"),
        ("[camera]\ndov_min_mm = 20\ndov_max_mm = 20\n", "camera.dov_min_mm"),
        ("[camera]\nscan_distance_mm = inf\n", "camera.scan_distance_mm"),
        ("[camera]\nfov_h_deg = nan\n", "camera.fov_h_deg"),
        ("[selection.annealing]\ntemperature0 = inf\n", "selection.annealing.temperature0"),
        ("[tour]\nhome_mm = [0.0, nan, 1.0]\n", "tour.home_mm"),
        ("[mesh]\nmax_edge_mm = inf\n", "mesh.max_edge_mm"),
        ("[grid]\nclearance_mm = inf\n", "grid.clearance_mm"),
        ("[grid]\nclearance_mm = 20.0\n", "grid.clearance_mm"),
        ("[grid]\nclearance_mm = 25.0\n", "grid.clearance_mm"),
        ('[selection]\nbest_of = ["greedy", "annealing", "greedy"]\n', "selection.best_of"),
        ("[selection.annealing]\nn0 = 0\n", "selection.annealing.n0"),
        ('[mesh]\nimplausible_size = "maybe"\n', "mesh.implausible_size"),
    ],
)
def test_impossible_values_name_the_field(tmp_path, text, field):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_config(p)


def test_unreadable_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")
    p = tmp_path / "broken.toml"
    p.write_text("[camera\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(p)


def test_one_line_with_the_remedy(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[camera]\nscan_distance_mm = 30\n[grid]\nclearance_mm = inf\n")
    with pytest.raises(ConfigError) as info:
        load_config(p)
    text = str(info.value)
    assert "\n" not in text and "camera.scan_distance_mm" in text and "grid.clearance_mm" in text
    assert "viewplan config --defaults" in text
    # a union's member tags (float, literal[...]) are not part of the field's name
    p.write_text("[mesh]\nmax_edge_mm = \"long\"\n")
    with pytest.raises(ConfigError, match=r"mesh\.max_edge_mm: ") as info:
        load_config(p)
    assert "literal" not in str(info.value) and ".float" not in str(info.value)


def test_configuration_errors_are_input_errors():
    from viewplan.errors import InputError

    assert issubclass(ConfigError, InputError)


def _fields(model_type, prefix=""):
    from pydantic import BaseModel

    for name, field in model_type.model_fields.items():
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield from _fields(ann, f"{prefix}{name}.")
        else:
            yield f"{prefix}{name}", field


def test_every_field_has_a_description_shown_by_defaults():
    lines: dict[str, str] = {}  # dotted field -> its line in the TOML
    section = ""
    for line in dump_toml(PlanConfig()).splitlines():
        if line.startswith("["):
            section = line.strip("[]") + "."
        elif " = " in line:
            lines[section + line.lstrip("# ").split(" = ")[0]] = line
    for path, field in _fields(PlanConfig):
        assert field.description, f"{path} has no description"
        assert field.description in lines[path], path


def test_descriptions_reach_the_json_schema_of_the_ui_form():
    schema = PlanConfig.model_json_schema()
    cam = schema["$defs"]["CameraConfig"]["properties"]["scan_distance_mm"]
    assert "(mm)" in cam["description"]


def test_options_the_tasks_read_can_be_set(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[selection.annealing]\nn0 = 40\nworkers = 1\ntrace_points = 50\n")
    sa = load_config(p).selection.annealing
    assert (sa.n0, sa.workers, sa.trace_points) == (40, 1, 50)


def test_every_number_has_an_upper_bound(tmp_path):
    """A huge value of any numeric setting (alone, or as the last item of a list setting) is refused in one line
    naming the setting and its range: no setting takes a number beyond what a plan of a part in a cell can mean."""
    from bench.settings_cases import HUGE_FLOAT, _numeric, _tuple_shape, _types, _current, dump_tree, leaves, _set, _copy

    checked = []
    for leaf in leaves():
        shape = _tuple_shape(leaf.info.annotation)
        if shape is not None and _numeric(shape[0]):
            current = _current(leaf)
            n = shape[1] or (len(current) if current else 1)
            value = [0.0] * (n - 1) + [HUGE_FLOAT]
        elif shape is None and any(_numeric(t) for t in _types(leaf.info.annotation)):
            value = HUGE_FLOAT
        else:
            continue
        tree = _copy(leaf.base)
        node = tree
        for k in leaf.path[:-1]:
            node = node.setdefault(k, {}) if isinstance(node, dict) else node[k]
        _set(tree, leaf.path, value)
        path = tmp_path / f"{len(checked)}.toml"
        path.write_text(dump_tree(tree))
        with pytest.raises(ConfigError) as err:
            load_config(path)
        message = str(err.value)
        assert "\n" not in message and leaf.name.rsplit(".", 1)[-1] in message, (leaf.name, message)
        checked.append(leaf.name)
    assert len(checked) > 100, checked
