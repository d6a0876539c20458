"""A real CAD input with no options: a STEP file planned end to end through the Prefect flow."""

from __future__ import annotations

import json

import pytest

from tests.core.geometry.test_step import l_prism_step
from tests.flows.conftest import run_cli


@pytest.mark.slow
def test_step_file_plans_with_the_default_settings(tmp_path, prefect_server):
    text, _, _ = l_prism_step()
    part = tmp_path / "l_prism.step"
    part.write_text(text)
    out = tmp_path / "runs"
    run = run_cli(["plan", str(part), "--out", str(out), "--quiet"], tmp_path / "prefect", api_url=prefect_server)
    assert run.returncode == 0, run.stderr[-3000:]
    (run_dir,) = [p for p in out.iterdir() if not p.name.startswith(".")]
    summary = json.loads((run_dir / "summary.json").read_text())
    # defaults: the tessellation as read (no refinement), coverage samples, candidates by surface density,
    # reduced problem, a full cover fed to the tour
    assert summary["candidate_rule"] == "surface" and summary["coverage_unit"] == "samples"
    assert summary["load_report"]["refinement"] is None and summary["coverage_units"] > summary["faces"]
    assert 0 < summary["reduced_elements"] < summary["coverage_units"]
    assert summary["reduced_nnz"] <= summary["measurable_pairs"]
    assert summary["selection_valid"] and summary["selection_missing_area_mm2"] == 0.0
    assert summary["lower_bound"] <= summary["selected_count"]
    assert (run_dir / "toolpath.json").is_file() and summary["masks"] == summary["selected_count"]
