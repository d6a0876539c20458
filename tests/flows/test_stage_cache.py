"""Caches per stage: editing the tour's algorithm invalidates the tour and
what it feeds, never the grid or the distance rows upstream of it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest


def _task_states(flow_state) -> dict[str, set[str]]:
    """Stage name -> the final state names of its task runs in one flow run.

    Prefect 3 records task-run states from events, after the flow has returned: a run read at once
    may have no state yet (``state is None``) or a running one. The server is read again until
    every task run of the flow is final and two reads agree (at most 180 s: a bound, not a timing).
    """
    import time

    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterId

    flow_run_id = flow_state.state_details.flow_run_id
    previous: dict[str, set[str]] | None = None
    deadline = time.monotonic() + 180.0
    with get_client(sync_client=True) as client:
        while True:
            runs = client.read_task_runs(flow_run_filter=FlowRunFilter(id=FlowRunFilterId(any_=[flow_run_id])), limit=200)
            final = all(r.state is not None and r.state.is_final() for r in runs)
            out: dict[str, set[str]] = {}
            for r in runs:
                out.setdefault(r.name.rsplit("-", 1)[0], set()).add(r.state.name if r.state is not None else "None")
            if (final and out == previous) or time.monotonic() > deadline:
                return out
            previous = out if final else None
            time.sleep(0.2)


def _edit_tour_source(monkeypatch, tmp_path: Path, text: str) -> None:
    """Make the stage code versions see an edited copy of viewplan/ordering/tour.py."""
    from tasks import _prefect

    real = _prefect._module_file("viewplan.ordering.tour")
    copy = tmp_path / f"tour_{abs(hash(text))}.py"
    copy.write_text(real.read_text() + text)
    module_file = _prefect._module_file

    monkeypatch.setattr(_prefect, "_module_file", lambda name: copy if name == "viewplan.ordering.tour" else module_file(name))
    _prefect.stage_code_version.cache_clear()


@pytest.mark.slow
def test_a_tour_change_reruns_tour_toolpath_masks_only(tmp_path, prefect_harness, demo_part, monkeypatch):
    from flows.plan import plan_part_for
    from tasks import _prefect
    from viewplan.config import PlanConfig

    from tests.flows.conftest import SMALL_PLAN

    config = PlanConfig().updated(**SMALL_PLAN).updated(selection={"method": "greedy"})  # masks 64 x 48 px
    out = str(tmp_path / "runs")
    flow = plan_part_for(config)
    first = _task_states(flow(part=str(demo_part), config=config, out_dir=out, return_state=True))
    assert first["grid"] == {"Completed"} and first["tour"] == {"Completed"}, first

    # an algorithm edit in viewplan/ordering/tour.py: a new code version and a different (equally long) order
    import tasks.tour as tour_task

    real = tour_task.order_tour_aco

    def edited(d, **kwargs):
        res = real(d, **kwargs)
        order = np.r_[res.order[:1], res.order[1:][::-1]]  # the same closed tour, walked the other way
        return dataclasses.replace(res, order=order)

    monkeypatch.setattr(tour_task, "order_tour_aco", edited)
    _edit_tour_source(monkeypatch, tmp_path, "\n# edited: walk the tour the other way\n")
    try:
        second = _task_states(flow(part=str(demo_part), config=config, out_dir=out, return_state=True))
    finally:
        _prefect.stage_code_version.cache_clear()
    for stage in ("part", "visibility", "select_greedy", "grid", "distance_rows", "distances"):
        assert second[stage] == {"Cached"}, (stage, second)
    for stage in ("tour", "toolpath", "mask_chunk", "masks"):
        assert second[stage] == {"Completed"}, (stage, second)

    # an edit that leaves the tour's output unchanged reruns the tour alone: its bytes are the same,
    # so what it feeds stays cached (stages are keyed by their inputs' content hashes)
    monkeypatch.setattr(tour_task, "order_tour_aco", real)
    _edit_tour_source(monkeypatch, tmp_path, "\n# a comment only\n")
    try:
        third = _task_states(flow(part=str(demo_part), config=config, out_dir=out, return_state=True))
    finally:
        _prefect.stage_code_version.cache_clear()
    assert third["tour"] == {"Completed"}, third
    for stage in ("grid", "distance_rows", "distances", "toolpath", "mask_chunk", "masks"):
        assert third[stage] == {"Cached"}, (stage, third)


#: the stages whose names changed with the selection methods' names, new -> former
FORMER_STAGE_NAMES = {"select_annealing": "select_sa", "select_weighted": "select_pso"}


def _as_former_names(run_dir: Path) -> list[Path]:
    """Leave a run folder as the code before the renames did: the renamed stages' artifacts under their
    former names (``<stage>-<key>.zarr``, the lineage's ``stage`` too); returns the moved folders."""
    import json

    moved = []
    for new, old in FORMER_STAGE_NAMES.items():
        for path in sorted((run_dir / "artifacts").glob(f"{new}-*.zarr")):
            target = path.with_name(old + path.name.removeprefix(new))
            path.rename(target)
            meta = target / "zarr.json"
            doc = json.loads(meta.read_text())
            doc["attributes"]["lineage"]["stage"] = old
            meta.write_text(json.dumps(doc))
            moved.append(target)
    return moved


@pytest.mark.slow
def test_a_plan_cached_under_the_former_stage_names_is_recomputed_once(tmp_path, prefect_harness, demo_part):
    """The cache key and the artifact's path start with the stage's name: a run folder left by the code
    before the selection methods were renamed (``select_sa``, ``select_pso``) is never read under the
    new names; the renamed stages are computed once, then cached under their new names."""
    import json

    from flows.plan import plan_part_for
    from viewplan.config import PlanConfig

    from tests.flows.conftest import SMALL_PLAN

    config = PlanConfig().updated(**SMALL_PLAN).updated(
        selection={"method": "annealing", "annealing": {"iterations": 20000, "max_trials": 3}})
    out = str(tmp_path / "runs")
    flow = plan_part_for(config)
    first = _task_states(flow(part=str(demo_part), config=config, out_dir=out, return_state=True))
    assert first["select_annealing"] == {"Completed"}, first
    (run_dir,) = [p for p in (tmp_path / "runs").iterdir() if not p.name.startswith(".")]  # not the shared store
    moved = _as_former_names(run_dir)
    assert moved and all(p.name.startswith("select_sa-") for p in moved)
    stamps = {p: (p / "zarr.json").stat().st_mtime_ns for p in moved}

    second = _task_states(flow(part=str(demo_part), config=config, out_dir=out, return_state=True))
    assert second["select_annealing"] == {"Completed"}, second  # recomputed under its name
    for stage in ("part", "visibility", "select_greedy", "grid", "distances"):
        assert second[stage] == {"Cached"}, (stage, second)
    lineage = json.loads((run_dir / "lineage.json").read_text())["artifacts"]
    assert not any(a["task"] in FORMER_STAGE_NAMES.values() or "select_sa-" in a["path"] for a in lineage)
    assert {p: (p / "zarr.json").stat().st_mtime_ns for p in moved} == stamps  # never opened for writing
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["selection_method"] == "annealing"
    assert summary["method1_count"] == summary["greedy_count"]  # the deprecated alias, for one release

    third = _task_states(flow(part=str(demo_part), config=config, out_dir=out, return_state=True))
    assert third["select_annealing"] == {"Cached"}, third  # once only
