"""The summary table: every figure it prints is its ``summary.json`` value, under the label
`TABLE_KEYS` names; a stage read from the cache says so."""

from __future__ import annotations

import re
from pathlib import Path

from tasks.report_table import ROBOT_TABLE_KEYS, TABLE_KEYS, format_summary

_NUMBER = re.compile(r"-?[\d,]+(\.\d+)?")


def _value(summary: dict, key: str):
    for part in key.split("."):
        summary = summary[part]
    return summary


def assert_table_matches(table: str, summary: dict) -> int:
    """Each line whose label is a table key shows that key's value; how many lines were checked."""
    keys = ROBOT_TABLE_KEYS if summary.get("robot") else TABLE_KEYS
    checked = 0
    for line in table.splitlines():
        label, text = line[:34].rstrip(), line[35:]
        if label not in keys:
            continue
        value = _value(summary, keys[label])
        checked += 1
        if isinstance(value, str):
            assert value in text or Path(value).name in text, (line, value)
        elif isinstance(value, list):
            assert text.startswith(f"{len(value):,} of "), (line, value)
        else:
            m = _NUMBER.match(text)
            assert m, (line, value)
            number = float(m.group(0).replace(",", ""))
            decimals = len(m.group(1)) - 1 if m.group(1) else 0
            scale = 100.0 if text[m.end():].lstrip().startswith("%") else 1.0
            assert abs(number - scale * value) <= 0.5 * 10.0 ** -decimals + 1e-9, (line, value)
    return checked


def _summary(**extra) -> dict:
    return {
        "part": "/x/demo_part.stl", "run_dir": "/x/runs/demo-abc-123", "recording": "/x/runs/demo/recording.rrd",
        "faces": 336, "area_mm2": 3456.78, "coverage_unit": "samples", "coverage_units": 10606,
        "sample_spacing_mm": 0.866, "sample_curved_spacing_mm": 0.433, "seed_faces": 3000, "valid_viewpoints": 2950,
        "dropped": {"camera sphere collides": 50}, "measurable_area_fraction": 0.98765, "greedy_count": 57,
        "greedy_reduction": 0.98, "selection_method": "exact", "selected_count": 52, "lower_bound": 47,
        "gap": 5 / 52, "selection_missing_area_mm2": 0.0, "tour_length_mm": 1234.56, "detour_legs": 3, "masks": 52,
        "stage_seconds": {"part": 0.91, "visibility": 2.5, "tour": 1.25}, "cached_stages": ["part", "visibility"],
        **extra,
    }


def test_every_printed_figure_is_its_summary_value():
    summary = _summary()
    table = format_summary(summary)
    assert assert_table_matches(table, summary) >= 15
    assert "  part                             " in table and "read from the cache" in table
    assert [line for line in table.splitlines() if line.startswith("  tour ")] == ["  tour                                 1.25 s"]


def test_a_plan_with_an_arm_shows_valid_and_reachable_apart():
    robot = {"model": "ur5e", "candidates_checked": 4173, "reachable_viewpoints": 1536, "reach_seconds": 3.0}
    summary = _summary(robot=robot, valid_viewpoints=1536)
    table = format_summary(summary)
    assert assert_table_matches(table, summary) >= 15
    assert re.search(r"^valid viewpoints\s+4,173$", table, re.M)
    assert re.search(r"^  reachable by the arm\s+1,536$", table, re.M)
