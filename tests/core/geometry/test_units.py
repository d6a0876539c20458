"""The inch hint: a part read in millimetres that looks like a file in inches."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from viewplan.errors import PartError
from viewplan.geometry.mesh import load_part
from viewplan.geometry.units import inch_hint

FOOTPRINT_MM = 69.28  # the default camera's: 20 mm away, 120 deg fields, 60 deg glance limit


@pytest.mark.parametrize("extents, strong", [((5.0, 2.5, 1.375), True), ((12.1, 11.5, 5.9), False)])
def test_a_small_part_that_is_plausible_in_inches_gets_the_line(extents, strong):
    hint = inch_hint(np.array(extents), footprint_mm=FOOTPRINT_MM, scan_distance_mm=20.0)
    assert hint is not None and hint.strong is strong
    assert "--units in" in hint and "--units mm" in hint and "\n" not in hint


@pytest.mark.parametrize("extents", [
    (60.0, 12.0, 14.0),     # the demo part: round millimetres
    (20.0, 14.0, 8.0),      # a small block in round millimetres
    (10.0, 7.5, 2.5),       # half millimetres
    (155.7, 120.5, 153.8),  # larger than one view's footprint
    (0.05, 0.05, 0.05),     # 25.4 times it is still implausible (the size check's case)
])
def test_no_line_for_round_millimetres_a_large_part_or_an_implausible_inch_size(extents):
    assert inch_hint(np.array(extents), footprint_mm=FOOTPRINT_MM, scan_distance_mm=20.0) is None


def _box(tmp_path, extents) -> str:
    path = tmp_path / "box.stl"
    trimesh.creation.box(extents).export(path)
    return str(path)


def test_round_inches_are_refused_naming_units_in_unless_units_are_stated(tmp_path):
    part = _box(tmp_path, (5.0, 2.5, 1.375))
    with pytest.raises(PartError, match="use --units in"):
        load_part(part, implausible_size="refuse", footprint_mm=FOOTPRINT_MM, units_given=False)
    loaded = load_part(part, implausible_size="warn", footprint_mm=FOOTPRINT_MM, units_given=False)
    assert any("--units in" in w for w in loaded.report["warnings"])
    stated = load_part(part, implausible_size="refuse", footprint_mm=FOOTPRINT_MM, units_given=True)
    assert not any("--units" in w for w in stated.report["warnings"])
    inches = load_part(part, units="in", implausible_size="refuse", footprint_mm=FOOTPRINT_MM, units_given=True)
    assert inches.mesh.extents.max() == pytest.approx(127.0)


def test_a_small_millimetre_part_is_planned_in_millimetres(tmp_path):
    """Not round in inches: at most a warning, never a refusal or a rescale."""
    part = _box(tmp_path, (12.3, 7.1, 4.9))
    loaded = load_part(part, implausible_size="refuse", footprint_mm=FOOTPRINT_MM, units_given=False)
    assert loaded.mesh.extents.max() == pytest.approx(12.3)
    assert loaded.report["units"] == "mm"
