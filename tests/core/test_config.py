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
    p.write_text("seed = 7\n[camera]\nscan_distance_mm = 25.0\n")
    c = load_config(p)
    assert c.seed == 7 and c.camera.scan_distance_mm == 25.0 and c.camera.fov_h_deg == 120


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
