"""End to end: a plan in a new process, a cached rerun (from the plan's record, then through the flow), a
damaged artifact, a partial rerun, lineage, bad input."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from flows.cli import CACHED_LINE
from tests.flows.conftest import SMALL_PLAN, plan_toml, run_cli
from tests.flows.prefect_server import comparable_summary

#: the selection methods with small budgets, so that a flow test takes seconds, not minutes
FAST_SELECTION = "[selection.annealing]\niterations = 20000\nmax_trials = 3\n[selection.exact]\ntime_limit_s = 20.0\n"

#: the small plan's sampling, grid, colony and masks (the flow's stages and caches, not the density)
SMALL_TOML = plan_toml(SMALL_PLAN)

STAGES = [
    "part", "samples", "seeds", "poses", "validity", "coverage_samples", "visibility_chunk", "topup", "visibility",
    "select_greedy",
    "grid", "distance_rows", "distances", "tour", "toolpath", "mask_chunk", "masks",
]


def _states(log: str) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for name, state in re.findall(r"Task run '([a-z_]+)-[0-9a-z]+' - Finished in state (\w+)\(", log):
        out.setdefault(name, set()).add(state)
    return out


def _table_and_audit_agree_with_the_summary(table: str, run_dir: Path, summary: dict, state: Path, api_url: str) -> None:
    """Every figure the summary table printed is its summary.json value; a fully cached rerun says so
    of every stage; ``viewplan audit`` shows the summary's bound and gap."""
    from tests.tasks.test_report_table import assert_table_matches

    assert assert_table_matches(table, summary) >= 12
    assert set(STAGES) <= set(summary["cached_stages"])
    assert f"{'stages read from the cache':34s} {len(summary['stage_seconds'])} of" in table
    audit = run_cli(["audit", str(run_dir)], state, api_url=api_url)
    assert audit.returncode == 0, audit.stdout[-3000:] + audit.stderr[-3000:]
    assert summary["lower_bound"] is not None and summary["gap"] is not None
    assert re.search(rf"^  lower_bound\s+{summary['lower_bound']:,}$", audit.stdout, re.M), audit.stdout
    assert re.search(rf"^  gap\s+{summary['gap']:.4f}$", audit.stdout, re.M), audit.stdout


@pytest.mark.slow
def test_plan_then_cached_rerun_in_a_new_process(tmp_path, demo_part, prefect_server):
    out = tmp_path / "runs"
    state = tmp_path / "prefect"
    fast = tmp_path / "fast.toml"
    fast.write_text(FAST_SELECTION + SMALL_TOML)
    first = run_cli(["plan", str(demo_part), "--out", str(out), "--config", str(fast)], state, api_url=prefect_server)
    assert first.returncode == 0, first.stderr[-3000:]
    states = _states(first.stderr + first.stdout)
    assert all(states.get(s) == {"Completed"} for s in STAGES), states

    (run_dir,) = [p for p in out.iterdir() if not p.name.startswith(".")]
    summary = json.loads((run_dir / "summary.json").read_text())
    for key in ("faces", "seed_faces", "valid_viewpoints", "measurable_area_fraction", "greedy_count", "stage_seconds", "recording"):
        assert key in summary
    assert 0 < summary["greedy_count"] <= summary["valid_viewpoints"] <= summary["seed_faces"]
    assert set(STAGES) <= set(summary["stage_seconds"])
    assert Path(summary["recording"]).is_file()

    # lineage: every artifact listed, hashes re-computed from the Zarr arrays match
    from tasks import store

    lineage = json.loads((run_dir / "lineage.json").read_text())
    assert {a["task"] for a in lineage["artifacts"]} >= set(STAGES)
    for a in lineage["artifacts"]:
        ref = {"stage": a["task"], "key": a["key"], "path": str(run_dir / a["path"]), "hash": a["content_hash"]}
        assert store.verify_artifact(ref, deep=True), a["path"]
        assert a["code_version"].startswith("0.1.0+")
    vis = next(a for a in lineage["artifacts"] if a["task"] == "visibility")
    val = next(a for a in lineage["artifacts"] if a["task"] == "validity")
    top = next(a for a in lineage["artifacts"] if a["task"] == "topup")  # all candidates, first round + top-up
    assert val["content_hash"] in top["inputs"].values() and top["content_hash"] in vis["inputs"].values()

    _covers_every_measurable_sample(run_dir, lineage, summary)
    first_summary = comparable_summary(run_dir)
    plan = ["plan", str(demo_part), "--out", str(out), "--config", str(fast)]

    # a fully cached rerun without a server of the user's: answered from the plan's record, no flow run
    files = _file_times(out)
    answered, prefect_imported = _rerun_without_a_server(plan, tmp_path)
    assert answered.returncode == 0 and not prefect_imported, answered.stderr[-3000:]
    *said, last = answered.stderr.splitlines()  # what the first run said before planning, then that nothing runs
    assert last == CACHED_LINE and said[-1].startswith("estimate:") and set(said) <= set(first.stderr.splitlines())
    summary_fast = json.loads((run_dir / "summary.json").read_text())
    assert summary_fast["cached_stages"] == list(summary["stage_seconds"]) and comparable_summary(run_dir) == first_summary
    assert {p: t for p, t in _file_times(out).items() if p.name != "summary.json"} == {
        p: t for p, t in files.items() if p.name != "summary.json"}  # nothing computed, written or removed

    # the same rerun through the flow: every stage of the plan read from the cache, nothing recomputed, the same summary
    second = run_cli(plan, state, api_url=prefect_server)
    assert second.returncode == 0, second.stderr[-3000:]
    states2 = _states(second.stderr + second.stdout)
    stages = set(summary["stage_seconds"])
    assert set(STAGES) <= stages and all(states2.get(s) == {"Cached"} for s in stages), states2
    summary2 = json.loads((run_dir / "summary.json").read_text())
    assert set(summary2["cached_stages"]) == stages
    assert comparable_summary(run_dir) == first_summary
    assert summary2 == summary_fast  # the record's answer is the flow's
    assert _without_wall_time(answered.stdout) == _without_wall_time(second.stdout)
    _table_and_audit_agree_with_the_summary(second.stdout, run_dir, summary2, state, prefect_server)
    _a_damaged_artifact_goes_to_the_flow(plan, run_dir, tmp_path, first_summary)

    # a camera change that leaves the footprint and the refinement (so the candidates) alone reruns visibility onwards only
    cfg = tmp_path / "c.toml"
    cfg.write_text("[camera]\ndov_mode = \"radial\"\n" + FAST_SELECTION + SMALL_TOML)
    third = run_cli(["plan", str(demo_part), "--out", str(out), "--config", str(cfg)], state, api_url=prefect_server)
    assert third.returncode == 0, third.stderr[-3000:]
    states3 = _states(third.stderr + third.stdout)
    assert all(states3.get(s) == {"Cached"} for s in ["part", "samples", "seeds", "poses", "validity"]), states3
    assert all(states3.get(s) == {"Completed"} for s in ["visibility_chunk", "visibility", "select_greedy"]), states3


def _file_times(out: Path) -> dict[Path, int]:
    """Every file under ``out`` but Prefect's and the server's, with its modification time."""
    return {p: p.stat().st_mtime_ns for p in out.rglob("*")
            if p.is_file() and not {"prefect-home", "server", "results", "plans"} & set(p.parts)}


def _without_wall_time(table: str) -> str:
    return "\n".join(line for line in table.splitlines() if not line.startswith("wall time"))


def _rerun_without_a_server(args: list[str], tmp_path: Path):
    """``viewplan ARGS`` as a user runs it (no ``PREFECT_API_URL``, Prefect's console level not set), in a new
    process: (its result, whether it imported Prefect)."""
    import os
    import subprocess
    import sys

    from tests.flows.conftest import ROOT
    from tests.flows.test_cli_errors import CONSOLE

    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(PREFECT_HOME=str(tmp_path / "prefect" / "home"), PREFECT_LOCAL_STORAGE_PATH=str(tmp_path / "prefect" / "results"),
               PREFECT_SERVER_ANALYTICS_ENABLED="false", PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS="180")
    marker = tmp_path / "marker.json"
    marker.unlink(missing_ok=True)
    proc = subprocess.run([sys.executable, "-c", CONSOLE.replace("{patch}", ""), str(marker), *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    return proc, json.loads(marker.read_text())["prefect"] if marker.exists() else None


def _a_damaged_artifact_goes_to_the_flow(plan: list[str], run_dir: Path, tmp_path: Path, first_summary: dict) -> None:
    """A byte of the tour's artifact changed: the record is not served; the plan's flow (a private server)
    recomputes the tour, the same, and records the plan again."""
    from tasks import store

    lineage = json.loads((run_dir / "lineage.json").read_text())["artifacts"]
    tour = next(a for a in lineage if a["task"] == "tour")
    chunk = next(p for p in sorted((run_dir / tour["path"]).rglob("*")) if p.is_file() and p.name != "zarr.json")
    chunk.write_bytes(bytes(b ^ 1 for b in chunk.read_bytes()))
    flowed, prefect_imported = _rerun_without_a_server(plan, tmp_path)
    assert flowed.returncode == 0 and prefect_imported, flowed.stderr[-3000:]
    assert CACHED_LINE not in flowed.stderr
    ref = {"stage": "tour", "key": tour["key"], "path": str(run_dir / tour["path"]), "hash": tour["content_hash"]}
    assert store.verify_artifact(ref, deep=True) and comparable_summary(run_dir) == first_summary
    again, prefect_imported = _rerun_without_a_server(plan, tmp_path)
    assert again.returncode == 0 and not prefect_imported and CACHED_LINE in again.stderr, again.stderr[-3000:]


def _covers_every_measurable_sample(run_dir: Path, lineage: dict, summary: dict) -> None:
    """With the default unit every selection covers every measurable sample, and the per-face
    figures recomputed from the samples by area agree with the summary."""
    from tasks import store
    from tasks._io import load_measurable
    from viewplan.coverage.samples import face_values

    refs = {a["task"]: {"stage": a["task"], "key": a["key"], "path": str(run_dir / a["path"]), "hash": a["content_hash"]}
            for a in lineage["artifacts"]}
    assert summary["coverage_unit"] == "samples" and summary["sample_spacing_mm"] > 0
    vis, units = refs["visibility"], refs["coverage_samples"]
    m = load_measurable(vis)  # (samples, viewpoints)
    u = store.read_artifact(units)
    assert m.shape[0] == u["area"].size == summary["coverage_units"]
    measurable = np.asarray(m.sum(axis=1)).ravel() > 0
    for name in [k for k in refs if k.startswith("select_")]:
        sel = store.read_artifact(refs[name], ["selected_index", "coverage_count"])["selected_index"]
        seen = np.asarray(m[:, sel].sum(axis=1)).ravel() > 0
        assert np.array_equal(seen, measurable), name  # every measurable sample, no more
    face_area = store.read_artifact(refs["part"], ["face_area"])["face_area"]
    per_face = face_values(u["face_indptr"], u["face_sample"], u["face_weight"], measurable)
    assert per_face.sum() / face_area.sum() == pytest.approx(summary["measurable_area_fraction"], rel=1e-9)
    assert np.allclose(per_face, store.read_artifact(vis, ["face_measured_area"])["face_measured_area"])
    assert np.all(per_face <= face_area * (1 + 1e-9))


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


@pytest.mark.parametrize(  # refused before Prefect: no server needed
    "kind, message",
    [
        ("missing", "not found"),
        ("empty", "empty"),
        ("corrupt", ""),
        ("open", "not closed"),
        ("nan", "NaN"),
        ("badconfig", "camera.fov_h_deg"),
    ],
)
def test_bad_input_is_named_and_leaves_no_run_folder(tmp_path, kind, message, capsys):
    from flows.cli import main

    out = tmp_path / "runs"
    args: list[str]
    if kind == "missing":
        args = [str(tmp_path / "nope.stl")]
    elif kind == "empty":
        args = [str(_write(tmp_path / "e.stl", b""))]
    elif kind == "corrupt":
        args = [str(_write(tmp_path / "c.stl", b"solid x\n facet normal 0 0 1\n garbage\n" * 3))]
    elif kind == "open":
        m = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
        m.update_faces(np.arange(len(m.faces)) != 0)
        m.export(tmp_path / "open.stl")
        args = [str(tmp_path / "open.stl")]
    elif kind == "nan":
        m = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
        v = m.vertices.copy()
        v[3] = np.nan
        (tmp_path / "nan.obj").write_text(
            "".join(f"v {a} {b} {c}\n" for a, b, c in v) + "".join(f"f {a+1} {b+1} {c+1}\n" for a, b, c in m.faces)
        )
        args = [str(tmp_path / "nan.obj")]
    else:
        cfg = tmp_path / "bad.toml"
        cfg.write_text("[camera]\nfov_h_deg = 181\n")
        m = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
        m.export(tmp_path / "ok.stl")
        args = [str(tmp_path / "ok.stl"), "--config", str(cfg)]
    code = main(["plan", *args, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert "error:" in err and message.lower() in err.lower(), err
    leftovers = [p for p in out.iterdir() if not p.name.startswith(".")] if out.exists() else []
    assert leftovers == []


@pytest.mark.slow  # end to end through Prefect (the session's server)
def test_toolpath_of_a_run_validates_against_its_schema(tmp_path, prefect_harness, demo_part):
    jsonschema = pytest.importorskip("jsonschema")
    from flows.plan import plan_part_for
    from viewplan.config import PlanConfig
    from viewplan.ordering.toolpath import TOOLPATH_SCHEMA, quaternion_to_matrix

    # the toolpath's form, not the defaults' density: the small plan (masks 64 x 48 px among it)
    config = PlanConfig().updated(**SMALL_PLAN).updated(tour={"home_mm": (0.0, 0.0, 80.0)})
    config = config.updated(selection={"method": "greedy"})
    summary = plan_part_for(config)(part=str(demo_part), config=config, out_dir=str(tmp_path / "runs"))
    doc = json.loads(Path(summary["toolpath"]).read_text())
    jsonschema.validate(doc, TOOLPATH_SCHEMA)
    stops = doc["stops"]
    assert stops[0]["position_mm"] == [0.0, 0.0, 80.0]  # the robot's home starts the path
    assert len(stops) == summary["selected_count"] + 1
    for s in stops:
        q = np.asarray(s["quaternion_wxyz"])
        assert abs(np.linalg.norm(q) - 1) < 1e-9
        np.testing.assert_allclose(quaternion_to_matrix(q), np.asarray(s["matrix"])[:3, :3], atol=1e-9)
    total = sum(s["leg_length_mm"] for s in stops) + doc.get("closing_leg", {}).get("leg_length_mm", 0.0)
    assert total == pytest.approx(doc["total_length_mm"])
    pngs = sorted((Path(summary["run_dir"]) / "masks").glob("stop*_vp*.png"))
    assert len(pngs) == summary["masks"] == summary["selected_count"]
    assert (Path(summary["run_dir"]) / "toolpath.csv").is_file()


@pytest.mark.parametrize("env, options, skips", [
    ({}, [], True),
    ({}, ["--quiet"], True),
    ({}, ["--verbose"], False),  # Prefect's own lines asked for: the flow runs to print them
    ({}, ["--viewer", "9876"], False),  # the flow streams every cached stage
    ({"PREFECT_API_URL": "http://127.0.0.1:4200/api"}, [], False),  # the user's server: the run goes into its UI
    ({"PREFECT_LOGGING_LEVEL": "INFO"}, [], False),  # a script reading the task states from the log
    ({"PREFECT_LOGGING_LEVEL": "INFO"}, ["--quiet"], True),
    ({"PREFECT_LOGGING_LEVEL": "WARNING"}, [], True),
    ({"PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL": "DEBUG", "PREFECT_LOGGING_LEVEL": "ERROR"}, [], False),
])
def test_a_cached_plan_is_answered_without_its_flow_only_where_nothing_asks_for_the_flow(monkeypatch, env, options, skips):
    import flows.cli as cli

    for name in ("PREFECT_API_URL", "PREFECT_LOGGING_LEVEL", "PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL"):
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    args = cli.build_parser().parse_args(["plan", "part.stl", *options])
    assert cli._may_skip_the_flow(args) is skips
