"""The fuzz campaign through the command line (issue 20, items 1 and 2): a seeded slice, and the defects it found.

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
    proc = subprocess.run([sys.executable, "-m", "bench.fuzz", "--variants", "1", "--seed", "20", "--json", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    results = json.loads(out.read_text())["results"]
    defects = [(r["name"], r["detail"], r["why"], r["stderr"][-300:]) for r in results if r["outcome"] == "defect"]
    assert defects == [], defects
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert len(results) == 8 * 8 + 5
    outcomes = {r["outcome"] for r in results}
    assert outcomes == {"planned", "refused"}
    assert "== Fuzz campaign (issue 20): 69 cases, seed 20" in proc.stdout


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
    """Known failure (b) of issue 20: the normals are recomputed, trimesh's traceback is gone."""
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
    """Known failure (a) of issue 20: it died in the tour with exit 1, "distance must be finite"."""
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
