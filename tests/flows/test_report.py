"""The plan's pictures and its report: the coverage-cost curve, the stops' views, report.html in a real browser."""

from __future__ import annotations

import fcntl
import json
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest

from tests.flows.conftest import SMALL_PLAN
from tests.report.browser import ensure_chromium


@pytest.fixture(scope="module")
def planned(tmp_path_factory, prefect_harness, demo_part):
    """One small plan of the demo part, then the same plan at a 95 % target (its stages read from the cache)."""
    from flows.plan import plan_part_for
    from viewplan.config import PlanConfig

    out = tmp_path_factory.mktemp("report") / "runs"
    config = PlanConfig().updated(**SMALL_PLAN)
    full = plan_part_for(config)(part=str(demo_part), config=config, out_dir=str(out))
    partial_config = config.updated(selection={"target_area_fraction": 0.95})
    partial = plan_part_for(partial_config)(part=str(demo_part), config=partial_config, out_dir=str(out / "partial"))
    return full, partial


@pytest.fixture(scope="session")
def chromium() -> Path:
    """Debian's chromium, installed by the suite where it is missing and it runs as root (one worker at a time)."""
    pytest.importorskip("playwright.sync_api", reason="playwright (the test extra) is not installed")
    with open(Path(tempfile.gettempdir()) / "viewplan-chromium.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        path, why = ensure_chromium()
    if path is None:
        pytest.skip(why)
    return path


def _lookup(summary: dict, key: str):
    value = summary
    for part in key.split("."):
        value = value[int(part)] if isinstance(value, list) else value[part]
    return value


@pytest.mark.slow  # end to end through Prefect (the session's server)
def test_the_curve_is_in_the_summary_monotone_and_ends_at_the_plan(planned):
    full, partial = planned
    rows = full["coverage_curve"]
    assert [r["target_area_fraction"] for r in rows] == [0.9, 0.95, 0.98, 0.99, 0.995, 1.0]
    counts = [r["viewpoints"] for r in rows]
    assert counts == sorted(counts) and counts[-1] == full["selected_count"]
    assert rows[-1]["lower_bound"] == full["lower_bound"]
    for r in rows:
        assert r["lower_bound"] <= r["viewpoints"] and r["plan_stops"] >= r["viewpoints"]
        assert r["measured_area_fraction"] >= r["target_area_fraction"] - 1e-12
    # today's plan at 1.0; at 0.95 the partial cover feeds the tour, masks and views
    assert "target_area_fraction" not in full
    assert partial["target_area_fraction"] == 0.95 and partial["selected_count"] == rows[1]["viewpoints"]
    assert partial["selection_measured_area_fraction"] >= 0.95 and partial["masks"] == partial["selected_count"]
    assert partial["lower_bound"] <= partial["selected_count"] < full["selected_count"]


@pytest.mark.slow
def test_every_stop_has_a_view_beside_its_mask_that_tints_exactly_the_mask(planned):
    from PIL import Image

    full, _ = planned
    masks = sorted(Path(full["masks_dir"]).glob("stop*_vp*.png"))
    views = sorted((Path(full["masks_dir"]).parent / "views").glob("stop*_vp*.png"))
    assert len(views) == len(masks) == full["selected_count"]
    for mask_path, view_path in zip(masks, views):
        assert view_path.name == mask_path.name
        mask = np.asarray(Image.open(mask_path)) > 0
        rgb = np.asarray(Image.open(view_path).convert("RGB"))
        coloured = ~((rgb[..., 0] == rgb[..., 1]) & (rgb[..., 1] == rgb[..., 2]))
        np.testing.assert_array_equal(coloured, mask)  # the small plan's views have the masks' resolution


@pytest.mark.slow
def test_the_report_holds_no_path_of_this_machine(planned):
    for summary in planned:
        text = (Path(summary["run_dir"]) / "report.html").read_text()
        run_dir = Path(summary["run_dir"])
        for root in (run_dir, run_dir.parent, Path(summary["part"]).parent, Path.home(), Path.cwd()):
            assert str(root) not in text
        assert not re.search(r"(?<![\w.:/])/(tmp|home|root|work|usr|var|opt|Users|private)/", text)
        assert not re.search(r"[A-Za-z]:\\\\", text)


@pytest.mark.slow
def test_the_report_opens_in_a_browser_with_every_image_and_the_summarys_figures(planned, chromium):
    from bench.curve import browse_report
    from tasks.report_html import figure_text

    full, _ = planned
    summary = json.loads((Path(full["run_dir"]) / "summary.json").read_text())
    seen = browse_report(Path(full["run_dir"]) / "report.html", chromium)
    errors, decoded, figures = seen["errors"], seen["decoded"], seen["figures"]
    assert errors == []
    assert len(decoded) >= 6 + 1 + 2 * summary["selected_count"] and all(decoded)
    keys = {k for k, _, _ in figures}
    assert {"selected_count", "lower_bound", "part_sha256", "coverage_curve.5.viewpoints"} <= keys
    for key, value, text in figures:
        assert json.loads(value) == _lookup(summary, key), key
        assert text == figure_text(json.loads(value)), key
