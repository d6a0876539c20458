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


@pytest.fixture(scope="module")
def planned_robot(tmp_path_factory, prefect_harness, demo_part):
    """The small plan of the demo part in the default UR5e cell: its bottom on the table needs further setups."""
    from flows.plan import plan_part_for
    from viewplan.config import PlanConfig

    out = tmp_path_factory.mktemp("report_robot") / "runs"
    config = PlanConfig().updated(**SMALL_PLAN, robot={"model": "ur5e"})
    summary = plan_part_for(config)(part=str(demo_part), config=config, out_dir=str(out))
    assert len(summary["robot"]["setups"]["per_setup"]) >= 2, "the demo part should need a further setup"
    return summary


def _setup_folders(summary: dict) -> list[tuple[int, Path, int]]:
    """(setup, the folder holding its masks/ and views/, its stops) of every setup of a plan with an arm."""
    run_dir = Path(summary["run_dir"])
    return [(int(r["setup"]), run_dir if int(r["setup"]) == 1 else run_dir / f"setup_{r['setup']}", int(r["viewpoints"]))
            for r in summary["robot"]["setups"]["per_setup"]]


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


def _assert_views_tint_their_masks(folder: Path, stops: int) -> None:
    """``folder/views`` holds one PNG per PNG of ``folder/masks``, under its name, tinted exactly where it is 1."""
    from PIL import Image

    masks = sorted((folder / "masks").glob("stop*_vp*.png"))
    views = sorted((folder / "views").glob("stop*_vp*.png"))
    assert len(views) == len(masks) == stops, folder
    for mask_path, view_path in zip(masks, views):
        assert view_path.name == mask_path.name
        mask = np.asarray(Image.open(mask_path)) > 0
        rgb = np.asarray(Image.open(view_path).convert("RGB"))
        coloured = ~((rgb[..., 0] == rgb[..., 1]) & (rgb[..., 1] == rgb[..., 2]))
        np.testing.assert_array_equal(coloured, mask, err_msg=str(view_path))  # the small plan's views: the masks' resolution


@pytest.mark.slow
def test_every_stop_has_a_view_beside_its_mask_that_tints_exactly_the_mask(planned):
    full, _ = planned
    _assert_views_tint_their_masks(Path(full["masks_dir"]).parent, full["selected_count"])


@pytest.mark.slow
def test_every_stop_of_every_setup_has_a_view_that_tints_exactly_its_mask(planned_robot):
    folders = _setup_folders(planned_robot)
    assert [k for k, _, _ in folders] == list(range(1, len(folders) + 1))
    for _, folder, stops in folders:
        _assert_views_tint_their_masks(folder, stops)
    # in the recording as the first setup's: a camera per further setup, its pinhole and its views on its own timeline
    from rerun.chunk import RrdReader

    entities: dict[str, set] = {}
    for chunk in RrdReader(str(Path(planned_robot["run_dir"]) / "recording.rrd")).stream():
        entities.setdefault(str(chunk.entity_path), set()).update(chunk.timeline_names)
    for k, _, _ in folders[1:]:
        assert entities[f"/world/setups/setup_{k}/camera"] == {f"tour_step_setup_{k}"}
        assert entities[f"/world/setups/setup_{k}/camera/view/image"] == {f"tour_step_setup_{k}"}
        assert f"/world/setups/setup_{k}/camera/view" in entities


@pytest.mark.slow
def test_the_report_lists_every_setups_stops_and_opens_in_a_browser(planned_robot, chromium):
    from bench.curve import browse_report

    run_dir = Path(planned_robot["run_dir"])
    text = (run_dir / "report.html").read_text()
    folders = _setup_folders(planned_robot)
    for k, folder, stops in folders:
        prefix = "" if k == 1 else f"setup_{k}/"
        names = sorted(p.name for p in (folder / "masks").glob("stop*_vp*.png"))
        assert len(names) == stops and all(f"<code>{prefix}masks/{n}</code>" in text for n in names), k
        assert f'alt="setup sheet {k}"' in text
    assert not list(run_dir.glob("setup_*/operator_sheet.png"))  # one sheet per setup: setup_sheet.png
    seen = browse_report(run_dir / "report.html", chromium)
    assert seen["errors"] == [] and all(seen["decoded"])
    # the coverage map, the curve, every setup's sheet and every stop's view and mask
    assert len(seen["decoded"]) >= 6 + 1 + len(folders) + 2 * sum(stops for _, _, stops in folders)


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


@pytest.mark.slow
def test_a_setups_views_refuse_masks_of_other_stops(planned_robot):
    from tasks.report_html import refs_from_lineage
    from tasks.views import render_setup_views_task

    refs = refs_from_lineage(planned_robot["run_dir"])
    with pytest.raises(ValueError, match="not setup 2's"):  # the first setup's masks for the second setup's program
        render_setup_views_task.fn(planned_robot["run_dir"], refs["part"], refs["setups"], refs["setup_tour"][0],
                                   refs["masks"])
