"""The inch hint through the real command line: featuretype_inch.stl (a part in inches) read
without ``--units`` is refused in one line naming ``--units in``; with ``--units in`` it plans."""

from __future__ import annotations

import json

import pytest

from tests.flows.conftest import SMALL_PLAN, plan_toml
from tests.flows.prefect_server import run_cli_against, session_server
from tests.flows.test_cli_errors import assert_refused, run_viewplan

pytestmark = pytest.mark.shared


def test_the_inch_part_without_units_gets_one_line_naming_units_in(shared_parts, tmp_path):
    proc, marker, _ = run_viewplan(["plan", str(shared_parts / "featuretype_inch.stl"), "--out",
                                    str(tmp_path / "runs")], tmp_path)
    line = assert_refused(proc, "use --units in")
    assert "127 mm across" in line and "--units mm" in line
    assert not (tmp_path / "runs").exists()
    assert marker == {"prefect": False}


@pytest.mark.slow
def test_the_inch_part_with_units_in_plans_in_inches(shared_parts, tmp_path, request):
    server = session_server(request.config)
    cfg = tmp_path / "plan.toml"
    cfg.write_text(plan_toml(SMALL_PLAN))
    out = tmp_path / "runs"
    code, log = run_cli_against(["plan", str(shared_parts / "featuretype_inch.stl"), "--units", "in",
                                 "--config", str(cfg), "--out", str(out)], server.api_url)
    assert code == 0, log[-3000:]
    assert "--units in" not in log
    (summary_path,) = out.glob("*/summary.json")
    summary = json.loads(summary_path.read_text())
    assert summary["area_mm2"] == pytest.approx(34_727, rel=0.01)
