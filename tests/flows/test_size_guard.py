"""The size guard through the real command line.

A part whose estimated plan exceeds ``execution.memory_gb`` is refused in seconds, in one line
with the estimate and the remedy, exit 2, before Prefect is imported and with no run folder; a
part just under the budget plans and says its estimate in one console line.
"""

from __future__ import annotations

import pytest
import trimesh

from tests.flows.conftest import SMALL_PLAN, plan_toml
from tests.flows.test_cli_errors import assert_refused, run_viewplan
from viewplan.config import PlanConfig
from viewplan.estimate import estimate_plan_for_mesh
from viewplan.geometry.mesh import load_part


#: the small plan of the operations tests; the guard's estimate against its budget, not the candidates'
#: density: no small-part floor
SETTINGS = {**SMALL_PLAN, "sampling": {**SMALL_PLAN["sampling"], "min_candidates": 0}}


def _budget_toml(tmp_path, memory_gb: float):
    path = tmp_path / "budget.toml"
    path.write_text(plan_toml(SETTINGS, {"execution": {"memory_gb": round(memory_gb, 3)}}))
    return path


def _small_sphere(tmp_path):
    path = tmp_path / "ball.stl"
    trimesh.creation.icosphere(subdivisions=2, radius=30.0).export(path)
    return path, estimate_plan_for_mesh(load_part(path).mesh, PlanConfig().updated(**SETTINGS)).peak_gib


def test_an_18_m_sphere_is_refused_in_seconds_with_its_estimate(tmp_path):
    part = tmp_path / "sphere_18m.stl"
    trimesh.creation.icosphere(subdivisions=3, radius=9000.0).export(part)  # 1,280 faces, 18 m across
    out = tmp_path / "runs"
    # a hang guard, not a timing: the estimate answers in a second or two, refining the part took minutes
    proc, marker, _ = run_viewplan(["plan", str(part), "--out", str(out)], tmp_path, timeout_s=300)
    line = assert_refused(proc, "plan too large")
    for phrase in ("1,280 faces", "M coverage samples", "rays", "GiB", "execution.memory_gb = 6",
                   "coverage.sample_spacing_mm"):
        assert phrase in line, (phrase, line)
    assert not out.exists() and marker == {"prefect": False}


def test_a_part_just_over_its_budget_is_refused(tmp_path):
    part, peak_gib = _small_sphere(tmp_path)
    out = tmp_path / "runs"
    config = _budget_toml(tmp_path, peak_gib - 0.01)
    proc, _, _ = run_viewplan(["plan", str(part), "--config", str(config), "--out", str(out)], tmp_path)
    assert_refused(proc, "execution.memory_gb")
    assert not out.exists()


@pytest.mark.slow
def test_a_part_just_under_its_budget_plans_and_says_its_estimate(tmp_path, prefect_server):
    part, peak_gib = _small_sphere(tmp_path)
    out = tmp_path / "runs"
    config = _budget_toml(tmp_path, peak_gib + 0.01)
    proc, _, _ = run_viewplan(["plan", str(part), "--config", str(config), "--out", str(out)], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (line,) = [x for x in proc.stderr.splitlines() if x.startswith("estimate: ")]
    assert "GiB" in line and "within execution.memory_gb" in line
    assert "viewplan summary" in proc.stdout
    # the first plan started its own Prefect server, as a user's does; the quiet rerun (cached) uses the session's
    quiet, _, _ = run_viewplan(["plan", str(part), "--config", str(config), "--out", str(out), "--quiet"], tmp_path,
                               api_url=prefect_server)
    assert quiet.returncode == 0 and "estimate: " not in quiet.stderr, quiet.stderr[-3000:]
