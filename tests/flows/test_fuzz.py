"""The fuzz campaign through the command line: a seeded slice, and the defects it found.

The slice is `bench.fuzz` with one case per (format, mutation) and per configuration
kind: 69 cases, run in a process of its own (it forks one child per case, which a
pytest worker holding Prefect's threads must not do).  Every case must end planned
or refused in one line; the defects the full campaign found are replayed one by one
in a new interpreter each (`bench.fuzz.run_case(..., spawn=True)`).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.fuzz import Case, build_cases, run_case
from tests.flows.conftest import SMALL_PLAN, plan_toml

ROOT = Path(__file__).resolve().parents[2]


def test_a_seeded_slice_of_the_campaign_has_no_defect(tmp_path):
    out = tmp_path / "fuzz.json"
    proc = subprocess.run([sys.executable, "-m", "bench.fuzz", "--variants", "1", "--seed", "20", "--settings", "skip",
                           "--json", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    results = json.loads(out.read_text())["results"]
    defects = [(r["name"], r["detail"], r["why"], r["stderr"][-300:]) for r in results if r["outcome"] == "defect"]
    assert defects == [], defects
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert len(results) == 8 * 8 + 5
    outcomes = {r["outcome"] for r in results}
    assert outcomes == {"planned", "refused"}
    assert "== Fuzz campaign: 69 cases, seed 20" in proc.stdout


def test_the_campaign_is_the_same_for_the_same_seed():
    a, b = build_cases(seed=3, variants=2, formats=("obj", "toml")), build_cases(seed=3, variants=2, formats=("obj", "toml"))
    assert [(c.name, c.data, c.config) for c in a] == [(c.name, c.data, c.config) for c in b]
    assert [c.data for c in build_cases(seed=4, variants=2, formats=("obj",))] != [c.data for c in a if c.fmt == "obj"]


def _campaign_case(name: str) -> Case:
    fmt = name.split("-")[0]
    (case,) = [c for c in build_cases(seed=0, variants=8, formats=(fmt,)) if c.name == name]
    return case


#: cases of the full campaign (seed 0) that were defects: what they were, and their outcome now
FOUND = {
    "obj-bad_number-0": ("a 1e308 coordinate: internal error (the weld's distances overflowed)", "refused"),
    "stl_ascii-duplicate_block-5": ("trimesh logged a traceback on the console (normals unparseable)", "planned"),
    "step-bit_flip-3": ("OpenCASCADE crashed (SIGSEGV): the command line died", "refused"),
    "step-bad_number-3": ("a NaN coordinate: OpenCASCADE never returned", "refused"),
    "step-truncate-1": ("cascadio's own message on stderr: two lines", "refused"),
    "step-bit_flip-0": ("OpenCASCADE's messages on stdout", "refused"),
}


@pytest.mark.parametrize("name", sorted(FOUND))
def test_each_defect_found_now_plans_or_is_refused_in_one_line(tmp_path, name):
    was, now = FOUND[name]
    result = run_case(_campaign_case(name), tmp_path / "case", timeout_s=120.0, spawn=True)
    assert result.outcome == now, (was, result.why, result.stderr[-1500:])
    assert "Traceback" not in result.stderr


def test_nan_in_the_normal_lines_plans_without_a_traceback(tmp_path):
    """NaN normals in an ASCII STL: the normals are recomputed, trimesh's traceback is gone."""
    import trimesh

    text = trimesh.creation.icosphere(subdivisions=2, radius=30.0).export(file_type="stl_ascii")
    for word in ("nan nan nan", "1.#QNAN 1.#QNAN 1.#QNAN"):
        lines = [f"facet normal {word}" if x.strip().startswith("facet normal") else x for x in text.splitlines()]
        case = Case("nan-normals", "stl_ascii", "bad_number", word, ("\n".join(lines) + "\n").encode(), ".stl")
        result = run_case(case, tmp_path / word.split()[0], timeout_s=120.0, spawn=True)
        assert result.outcome == "planned", (result.why, result.stderr)
        assert "Traceback" not in result.stderr and result.stderr.strip() == ""


#: the void's diagnosis, not the defaults' density: the small plan, the selection's budgets small
SEALED_VOID_CONFIG = plan_toml(SMALL_PLAN, {"selection.annealing": {"iterations": 20000, "max_trials": 3},
                                            "selection.exact": {"time_limit_s": 20.0}})


@pytest.mark.slow
def test_a_sealed_void_plans_and_the_diagnosis_names_it(tmp_path, prefect_server):
    """A sealed void: it once died in the tour with exit 1, "distance must be finite"."""
    import trimesh

    from tests.core.geometry.test_broken_geometry import sealed_void
    from tests.flows.conftest import run_cli

    part = tmp_path / "void.stl"
    sealed_void(60.0, 35.0).export(part)
    (tmp_path / "fast.toml").write_text(SEALED_VOID_CONFIG)
    out = tmp_path / "runs"
    proc = run_cli(["plan", str(part), "--out", str(out), "--config", str(tmp_path / "fast.toml"), "--quiet"],
                   tmp_path / "state", api_url=prefect_server)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (summary_path,) = out.glob("*/summary.json")
    summary = json.loads(summary_path.read_text())
    assert summary["dropped"]["origin in a sealed void"] > 0
    assert any("sealed void" in item["sentence"] for item in summary["uncovered"]), summary["uncovered"]
    del trimesh


def test_the_settings_campaign_reaches_every_setting_of_every_section():
    """Generated from the configuration's model: every field of every section (nested tables and list
    items included) gets its cases, and a [robot] case names an arm, so that the setting is used."""
    from bench.settings_cases import build_setting_cases, leaves
    from viewplan.config import PlanConfig

    cases = build_setting_cases(seed=0, combinations=10)
    named = {s for c in cases for s in c.settings}
    assert {leaf.name for leaf in leaves()} <= named | {"robot.model"} and len(named) > 100
    for section in PlanConfig.model_fields:
        assert any(s == section or s.startswith(section + ".") for s in named), section
    assert "robot.keep_out.0.max_mm" in named and "robot.turntable.step_deg" in named
    assert all(b'model = "ur5e"' in c.text for c in cases if c.kind != "unknown_key" and c.settings[0].startswith("robot.")
               and c.settings[0] != "robot.model" and len(c.settings) == 1)
    kinds = {c.kind for c in cases}
    assert kinds == {"non_finite", "negative", "zero", "huge", "wrong_type", "wrong_length", "unknown_key", "combination"}
    assert [c.text for c in build_setting_cases(seed=0, combinations=10)] == [c.text for c in cases]


def test_a_seeded_slice_of_the_settings_campaign_through_the_command_line(tmp_path):
    """Every case through ``viewplan config --check`` and the refused ones' slice through ``viewplan plan``
    (flows.cli.main in a forked child each): accepted, or exit 2 with one line naming the setting, and
    no run folder; never an internal error."""
    out = tmp_path / "settings.json"
    proc = subprocess.run([sys.executable, "-m", "bench.fuzz", "--settings", "only", "--seed", "25", "--settings-sample",
                           "90", "--combinations", "10", "--plan-slice", "8", "--json", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    data = json.loads(out.read_text())
    defects = [(r["fmt"], r["name"], r["detail"], r["why"], r["stderr"][-300:])
               for r in data["check"] + data["plan"] if r["outcome"] == "defect"]
    assert defects == [], defects
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert len(data["check"]) == 90 and len(data["plan"]) == 8
    assert all(r["outcome"] == "refused" for r in data["plan"])
    # a value of the wrong kind is refused with what the setting accepts (a rule across fields says its own rule)
    refused = [r for r in data["check"] if r["outcome"] == "refused" and r["mutation"] in ("non_finite", "wrong_type")]
    assert refused and all(r["extra"]["states_range"] for r in refused), [r["stderr"] for r in refused
                                                                          if not r["extra"]["states_range"]]
    assert "== Settings campaign: 90 cases" in proc.stdout and "viewplan plan (seeded slice" in proc.stdout


@pytest.mark.parametrize("text,setting", [
    ('[robot]\nmodel = "ur5e"\nclearance_mm = inf\n', "robot.clearance_mm"),
    ('[robot]\nmodel = "ur5e"\ntool_xyz_mm = [0.0, 0.0, nan]\n', "robot.tool_xyz_mm"),
    ('[robot]\nmodel = "ur5e"\n[robot.turntable]\nstep_deg = -inf\n', "robot.turntable.step_deg"),
])
def test_a_non_finite_robot_setting_is_refused_in_one_line_before_prefect(tmp_path, text, setting):
    """Through the console script's code in a new process: ``config --check`` and ``plan`` both refuse it
    naming the setting and what it accepts (no "internal error"), with no run folder, before Prefect."""
    from tests.flows.test_cli_errors import assert_refused, run_viewplan
    from viewplan.demo import write_demo_part

    cfg, part, out = tmp_path / "cell.toml", tmp_path / "demo_part.stl", tmp_path / "runs"
    cfg.write_text(text)
    write_demo_part(part)
    for args in (["config", "--check", str(cfg)], ["plan", str(part), "--config", str(cfg), "--out", str(out)]):
        proc, marker, _ = run_viewplan(args, tmp_path)
        line = assert_refused(proc, setting)
        assert "allowed: " in line and "finite number" in line and "internal error" not in line, line
        assert marker.get("prefect") is False, marker
    assert not out.exists()
