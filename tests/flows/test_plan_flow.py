"""End to end: a plan in a new process, a cached rerun, a partial rerun, lineage, bad input."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from tests.flows.conftest import run_cli

STAGES = [
    "part", "samples", "seeds", "poses", "validity", "visibility_chunk", "visibility", "select_greedy",
    "grid", "distance_rows", "distances", "tour", "toolpath", "mask_chunk", "masks",
]


def _states(log: str) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for name, state in re.findall(r"Task run '([a-z_]+)-[0-9a-z]+' - Finished in state (\w+)\(", log):
        out.setdefault(name, set()).add(state)
    return out


@pytest.mark.slow
def test_plan_then_cached_rerun_in_a_new_process(tmp_path, demo_part, prefect_server):
    out = tmp_path / "runs"
    state = tmp_path / "prefect"
    first = run_cli(["plan", str(demo_part), "--out", str(out)], state, api_url=prefect_server)
    assert first.returncode == 0, first.stderr[-3000:]
    states = _states(first.stderr + first.stdout)
    assert all(states.get(s) == {"Completed"} for s in STAGES), states

    (run_dir,) = [p for p in out.iterdir() if not p.name.startswith(".")]
    summary = json.loads((run_dir / "summary.json").read_text())
    for key in ("faces", "seed_faces", "valid_viewpoints", "measurable_area_fraction", "method1_count", "stage_seconds", "recording"):
        assert key in summary
    assert 0 < summary["method1_count"] <= summary["valid_viewpoints"] <= summary["seed_faces"]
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
    assert val["content_hash"] in vis["inputs"].values()

    second = run_cli(["plan", str(demo_part), "--out", str(out)], state, api_url=prefect_server)
    assert second.returncode == 0, second.stderr[-3000:]
    states2 = _states(second.stderr + second.stdout)
    assert all(states2.get(s) == {"Cached"} for s in STAGES), states2
    assert json.loads((run_dir / "summary.json").read_text())["method1_count"] == summary["method1_count"]

    # a camera change reruns visibility and selection only
    cfg = tmp_path / "c.toml"
    cfg.write_text("[camera]\nglance_max_deg = 50.0\n")
    third = run_cli(["plan", str(demo_part), "--out", str(out), "--config", str(cfg)], state, api_url=prefect_server)
    assert third.returncode == 0, third.stderr[-3000:]
    states3 = _states(third.stderr + third.stdout)
    assert all(states3.get(s) == {"Cached"} for s in ["part", "samples", "seeds", "poses", "validity"]), states3
    assert all(states3.get(s) == {"Completed"} for s in ["visibility_chunk", "visibility", "select_greedy"]), states3


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


@pytest.mark.slow
@pytest.mark.parametrize(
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
def test_bad_input_is_named_and_leaves_no_run_folder(tmp_path, prefect_harness, kind, message, capsys):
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
