"""Tasks at the edges of a run: resolve the run folder, write summary and lineage."""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from prefect import task

from tasks import store
from tasks._files import atomic_write_bytes, atomic_write_text
from viewplan.errors import check_part_file
from viewplan.config import PlanConfig, dump_toml

__all__ = ["atomic_write_bytes", "prepare_run", "config_digest", "part_store", "build_summary", "robot_summary",
           "write_run_files", "with_deprecated_keys", "DEPRECATED_SUMMARY_KEYS", "atomic_write_text", "stage_seconds"]



def _safe_stem(name: str) -> str:
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", Path(name).stem).strip("._") or "part"
    return stem[:60]


#: sections of the configuration that change how a plan runs, not what it makes (left out of its folder's name)
RUN_ONLY_SECTIONS = ("execution",)


def config_digest(config: Any) -> str:
    """8 hex digits naming a configuration's plan: the sha256 of its settings as JSON, sorted,
    without `RUN_ONLY_SECTIONS` (workers, memory budget, a Dask address make the same plan)."""
    data = {k: v for k, v in config.model_dump(mode="json").items() if k not in RUN_ONLY_SECTIONS}
    return store.hash_bytes(json.dumps(data, sort_keys=True).encode())[:8]


def part_store(out_dir: str | Path, folder_name: str) -> Path:
    """The artifacts of one part, shared by the run folders of all its configurations."""
    return Path(out_dir).expanduser().resolve() / ".viewplan" / "artifacts" / folder_name


@task(name="prepare_run", cache_policy=None, persist_result=False)
def prepare_run(part: str, out_dir: str, config_hash: str = "") -> dict:
    """Identify the part by content and make its run folder for this configuration.

    The run folder is ``<out>/<stem>-<sha256[:12]>-<config_hash>``: one per part and
    configuration, so that a second configuration never replaces the first plan's files.
    Its ``artifacts`` is a link to the part's store (`part_store`), which every
    configuration of the part shares: a stage whose inputs two configurations share is
    computed once and read by both.  Nothing else is written yet.

    Raises
    ------
    viewplan.errors.PartError
        Missing, unreadable, empty or unsupported file (`viewplan.errors.check_part_file`).
    """
    path = check_part_file(part).expanduser().resolve()
    file_hash = store.hash_file(path)
    part_name = f"{_safe_stem(path.name)}-{file_hash[:12]}"
    run_dir = Path(out_dir).expanduser().resolve() / (f"{part_name}-{config_hash}" if config_hash else part_name)
    shared = part_store(out_dir, part_name)
    new = [str(p) for p in (run_dir, shared) if not p.exists()]
    _link_store(run_dir, shared)
    return {"part_path": str(path), "file_hash": file_hash, "run_dir": str(run_dir), "started": time.time(),
            "created": new}


@contextmanager
def discarded_if_refused(run: dict) -> Iterator[None]:
    """Around a plan of a prepared run: an input the plan refuses (`viewplan.errors.InputError`)
    leaves no run folder behind (`discard_refused_run`), whoever started the flow."""
    from viewplan.errors import InputError

    try:
        yield
    except InputError:
        discard_refused_run(run)
        raise


def discard_refused_run(run: dict) -> None:
    """Remove what `prepare_run` made for a plan its input refused: the run folder it created, and
    the part's store it created when nothing was stored in it (a store holding artifacts is kept:
    nothing computed is lost).  Folders that existed before the plan are never touched."""
    for folder in map(Path, run.get("created", [])):
        if folder.name == Path(run["run_dir"]).name or not any(folder.glob("*.zarr")):
            shutil.rmtree(folder, ignore_errors=True)


def _link_store(run_dir: Path, shared: Path) -> None:
    """``run_dir/artifacts`` -> ``shared`` (a relative link, so the ``--out`` folder can move as a whole).
    A run folder of before, with artifacts of its own, keeps them."""
    link = run_dir / "artifacts"
    if link.is_symlink() or link.is_dir():
        return
    shared.mkdir(parents=True, exist_ok=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    link.symlink_to(os.path.relpath(shared, run_dir), target_is_directory=True)


def unique_refs(refs: dict[str, dict | list[dict]]) -> dict[str, dict | list[dict]]:
    """The refs with every artifact under its first name only (the top-up's ``candidates``
    artifact stands for ``seeds``, ``poses`` and ``validity`` downstream)."""
    seen: set[str] = set()
    out: dict[str, dict | list[dict]] = {}
    for name, ref in refs.items():
        items = ref if isinstance(ref, list) else [ref]
        paths = {r["path"] for r in items}
        if paths & seen:
            continue
        seen |= paths
        out[name] = ref
    return out


def stage_seconds(refs: dict[str, dict | list[dict]]) -> dict[str, float]:
    """Stage name -> compute seconds, from the artifacts (mapped stages: wall span of their chunks).

    Keyed by each artifact's own stage (the first-round ``seeds``, ``poses`` and
    ``validity`` under their names, the top-up's combined candidates as ``topup``).
    """
    out: dict[str, float] = {}
    for _, ref in unique_refs(refs).items():
        items = ref if isinstance(ref, list) else [ref]
        if not items:
            continue
        name = str(items[0]["stage"])
        if name in out:
            continue
        attrs = [store.read_attrs(r)["attrs"] for r in items]
        if len(attrs) == 1:
            out[name] = float(attrs[0].get("seconds", 0.0))
        else:
            out[name] = float(max(a["finished"] for a in attrs) - min(a["started"] for a in attrs))
    return out


def cached_stages(refs: dict[str, dict | list[dict]], started: float) -> list[str]:
    """The stages whose artifacts were all made before ``started`` (this run's start, s since
    the epoch): read from the cache, not computed by this run.  Their ``stage_seconds`` are
    the time they took when they were computed."""
    out: list[str] = []
    for _, ref in unique_refs(refs).items():
        items = ref if isinstance(ref, list) else [ref]
        if not items:
            continue
        name = str(items[0]["stage"])
        finished = [store.read_attrs(r)["attrs"].get("finished") for r in items]
        if name not in out and all(f is not None and f < started for f in finished):
            out.append(name)
    return out


def _base_summary(run: dict, refs: dict, recording: str | None) -> dict:
    """The figures every run has: the part, its candidates, measurability and the greedy selection."""
    part = store.read_attrs(refs["part"])["attrs"]
    seeds = store.read_attrs(refs["seeds"])["attrs"]
    validity = store.read_attrs(refs["validity"])["attrs"]
    vis = store.read_attrs(refs["visibility"])["attrs"]
    greedy = store.read_attrs(refs["select_greedy"])["attrs"]
    p = int(vis["viewpoints"])
    return {
        "part": run["part_path"],
        "part_sha256": run["file_hash"],
        "run_dir": run["run_dir"],
        "faces": int(part["faces"]),
        "area_mm2": float(vis["area_mm2"]),
        "load_report": part["report"],
        "seed_faces": int(seeds["count"]),
        "candidates": int(sum(validity["counts"].values())),
        "valid_viewpoints": p,
        "dropped": {k: v for k, v in validity["counts"].items() if k != "valid"},
        "measurable_area_fraction": float(vis["measurable_area_mm2"] / vis["area_mm2"]) if vis["area_mm2"] else 0.0,
        "rays_cast": int(vis["rays_cast"]),
        "measurable_pairs": int(vis["nnz"]),
        "reduced_elements": int(vis.get("elements", 0)),
        "reduced_nnz": int(vis.get("element_nnz", 0)),
        "candidate_rule": store.read_attrs(refs["samples"])["attrs"].get("rule", "faces"),
        "coverage_unit": vis.get("unit", "faces"),
        "coverage_units": int(vis.get("units", part["faces"])),
        **_spacing(refs),
        "greedy_count": int(greedy["count"]),
        "greedy_reduction": float(1.0 - greedy["count"] / p) if p else 0.0,
        "stage_seconds": stage_seconds({k: v for k, v in refs.items() if k not in ("selection", "tour_selection")}),
        "cached_stages": cached_stages({k: v for k, v in refs.items() if k not in ("selection", "tour_selection")},
                                       float(run.get("started", float("inf")))),
        "recording": recording,
        "code_version": store.code_version(),
    }


def _spacing(refs: dict) -> dict:
    """``sample_spacing_mm`` and ``sample_curved_spacing_mm`` of the coverage samples (None: the faces rule)."""
    if refs.get("coverage_samples") is None:
        return {"sample_spacing_mm": None, "sample_curved_spacing_mm": None}
    a = store.read_attrs(refs["coverage_samples"])["attrs"]
    return {"sample_spacing_mm": float(a["spacing_mm"]), "sample_curved_spacing_mm": float(a["curved_spacing_mm"])}


def _add_selection(summary: dict, refs: dict) -> None:
    """Add the selection's figures, the top-up's, the stages that stepped aside and the exact cover's."""
    if refs.get("selection") is not None:
        sel = store.read_attrs(refs["selection"])["attrs"]
        summary["selection_method"] = sel.get("method", refs["selection"]["stage"].removeprefix("select_"))
        summary["selected_count"] = int(sel["count"])
        summary["selection_valid"] = bool(sel.get("valid", False))
        summary["selection_missing_area_mm2"] = float(sel.get("missing_area_mm2", 0.0))
        summary["selection_completed_with"] = int(sel.get("completed_with", 0))
        summary["selection_counts"] = sel.get("counts", {})
        summary["lower_bound"] = sel.get("lower_bound")
        if refs.get("lower_bound") is not None:  # the plan flow computes the bound beside the ordering
            lb = int(store.read_artifact(refs["lower_bound"], ["lower_bound"])["lower_bound"][0])
            summary["lower_bound"] = lb if lb >= 0 else None
        if sel.get("target_area_fraction", 1.0) < 1.0:  # a partial cover: its own bound, not the full cover's
            summary["target_area_fraction"] = float(sel["target_area_fraction"])
            summary["selection_measured_area_fraction"] = float(sel["measured_area_fraction"])
            summary["lower_bound"] = sel.get("lower_bound")
        lb = summary["lower_bound"]
        count = summary["selected_count"]
        summary["gap"] = None if lb is None else ((count - lb) / count if count else 0.0)  # (count - bound) / count
    if refs.get("coverage_curve") is not None:
        summary["coverage_curve"] = store.read_attrs(refs["coverage_curve"])["attrs"]["rows"]
    if refs.get("topup") is not None:
        t = store.read_attrs(refs["topup"])["attrs"]
        summary["topup_candidates"] = int(t["topup_valid"])
        summary["topup_tilted"] = int(t.get("topup_tilted_valid", 0))
    for stage in ("lower_bound", "select_exact"):
        if refs.get(stage) is not None:
            a = store.read_attrs(refs[stage])["attrs"]
            if a.get("skipped"):
                summary.setdefault("stepped_aside", {})[stage] = a["skipped"]
    if refs.get("select_exact") is not None:
        a = store.read_attrs(refs["select_exact"])["attrs"]
        summary["exact_status"] = a.get("info", {}).get("status")
        summary["exact_limit"] = a.get("limit")


def _add_ordering(summary: dict, refs: dict) -> None:
    """Add the tour's, the tool path's and the masks' figures."""
    if refs.get("tour") is not None:
        tour = store.read_attrs(refs["tour"])["attrs"]
        summary["tour_length_mm"] = float(tour["length_mm"])
        summary["tour_aco_length_mm"] = tour.get("info", {}).get("aco_length")
    if refs.get("toolpath") is not None:
        tp = store.read_attrs(refs["toolpath"])["attrs"]
        summary["detour_legs"] = int(tp["detour_legs"])
        summary["toolpath_length_mm"] = float(tp["total_length_mm"])
        # the clearance every leg keeps against the mesh (viewplan.ordering.distances.enforce_leg_clearance)
        for key in ("rerouted_legs", "legs_below_clearance", "min_clearance_mm", "required_clearance_mm"):
            if key in tp:
                summary[key] = tp[key]
    if refs.get("masks") is not None:
        summary["masks"] = int(store.read_attrs(refs["masks"])["attrs"]["count"])


def _add_diagnosis(summary: dict, diagnosis: dict) -> None:
    """Add what stays uncovered and what would help, from the ``diagnosis`` artifact."""
    diag = store.read_attrs(diagnosis)["attrs"]
    summary["uncovered_area_fraction"] = diag["uncovered_area_pct"] / 100.0
    summary["uncovered"] = [
        {k: r[k] for k in ("slug", "name", "faces", "area_mm2", "area_pct", "near_mm", "near_share", "region",
                           "label", "label_share", "sentence") if k in r}
        for r in diag["summary"]
    ]
    summary["what_would_help"] = [
        {k: h[k] for k in ("change", "value", "faces", "area_pct", "bound", "sentence")}
        for h in diag["what_would_help"] if h["area_pct"] > 0
    ]


def build_summary(run: dict, refs: dict, recording: str | None) -> dict:
    """The run's figures for people (CLI table) and scripts (``summary.json``).

    Keys in a fixed order: the part and its measurability, the selection, the ordering,
    the robot, the diagnosis (each only when its stage ran).
    """
    summary = _base_summary(run, refs, recording)
    _add_selection(summary, refs)
    _add_ordering(summary, refs)
    if refs.get("reach") is not None:
        summary["robot"] = robot_summary(run["run_dir"], refs["reach"], refs.get("robot_tour"), refs.get("visibility"),
                                         refs.get("reach_topup"))
        if refs.get("reach_first") is not None:
            summary["robot"]["reach_first_seconds"] = float(store.read_attrs(refs["reach_first"])["attrs"]["reach_seconds"])
        if refs.get("placement") is not None:
            a = store.read_attrs(refs["placement"])["attrs"]
            summary["robot"]["placement"] = {"best": a["best"], "default": a["default"], "trials": a["trials"],
                                             "area_mm2": a["area_mm2"]}
        if refs.get("setups") is not None:
            summary["robot"]["setups"] = setups_summary(run["run_dir"], refs["setups"],
                                                        [refs["robot_tour"], *refs.get("setup_tour", [])])
            bound = store.read_attrs(refs["setups"])["attrs"].get("tool_limited_any_setup_area_fraction")
            if bound is not None:  # the setups' arm alternatives are poses the candidates' bound has not seen
                summary["robot"]["tool_limited_any_setup_area_fraction"] = float(bound)
    if refs.get("diagnosis") is not None:
        _add_diagnosis(summary, refs["diagnosis"])
    return summary


def _cell_limits(visibility: dict | None, reach_topup: dict | None) -> dict:
    """The area the cell measures beside the plan without the arm and the tool-limited bound (fractions)."""
    out: dict = {}
    if visibility is not None:
        v = store.read_attrs(visibility)["attrs"]
        if "tool_limited_area_mm2" in v:
            total = float(v["area_mm2"])
            out.update({
                "measurable_area_fraction": float(v["measurable_area_mm2"]) / total,
                "no_arm_measurable_area_fraction": float(v["no_arm_measurable_area_mm2"]) / total,
                "tool_limited_area_fraction": float(v["tool_limited_area_mm2"]) / total,
                "tool_limited_any_setup_area_fraction": float(v.get("tool_limited_any_setup_area_mm2", 0.0)) / total,
            })
    if reach_topup is not None:
        a = store.read_attrs(reach_topup)["attrs"]
        out["alternatives"] = {k: a[k] for k in ("lost_units", "lost_area_mm2", "points", "tried", "reached", "tool_free",
                                                 "seconds") if k in a}
    return out


def setups_summary(run_dir: str, setups: dict, tours: list[dict]) -> dict:
    """summary.json's ``robot.setups``: per setup the part's pose on the table, viewpoints, cycle time,
    area added and program folder; the totals with the setup cost."""
    full = store.read_attrs(setups)
    a, lineage = full["attrs"], full.get("lineage", {}).get("params", {})
    setup_cost = float((lineage.get("robot") or {}).get("setup_cost_s", 0.0))
    rows = []
    for i, (opened, tour) in enumerate(zip(a["opened"], tours)):
        t = store.read_attrs(tour)["attrs"]
        rows.append({"setup": i + 1, "label": opened["label"], "part_rpy_deg": opened["part_rpy_deg"],
                     "T_base_part": t.get("T_base_part"), "viewpoints": int(t["stops"]),
                     "cycle_time_s": float(t["cycle_time_s"]), "area_added_fraction": opened["area_added_fraction"],
                     "unplannable_legs": int(t["unplannable_legs"]), "program_dir": str(Path(run_dir) / f"setup_{i + 1}")})
    cycle = sum(r["cycle_time_s"] for r in rows)
    return {
        "per_setup": rows,
        "offered": a["offered"],
        "measured_area_fraction": float(a["measured_area_fraction"]),
        "setup_cost_s": setup_cost,
        "total_time_s": cycle + setup_cost * max(0, len(rows) - 1),
        "setups_seconds": float(a["setups_seconds"]),
    }


def robot_summary(run_dir: str, reach: dict, robot_tour: dict | None, visibility: dict | None = None,
                  reach_topup: dict | None = None) -> dict:
    """summary.json's ``robot`` object: the cell's reach and limits, cycle time and the exported programs.

    ``measurable_area_fraction`` is what the cell's reachable viewpoints measure,
    ``no_arm_measurable_area_fraction`` what every valid candidate measures (the plan without
    the arm), ``tool_limited_area_fraction`` what the candidates whose camera body is free
    measure on this table (the tool-limited bound over the directions tried: the arm's own
    limits aside), ``tool_limited_any_setup_area_fraction`` what those whose camera body clears
    the part itself measure (no placement or setup can do better with these poses; with setups,
    `summary` widens it by the poses the setups' arm alternatives add).
    """
    r = store.read_attrs(reach)["attrs"]
    out = {
        "model": r["model"],
        "candidates_checked": int(r["candidates"]),
        "reachable_viewpoints": int(r["reachable"]),
        "reachable_fraction": float(r["reachable_fraction"]),
        "rejected": {k: int(v) for k, v in r["by_reason"].items() if k != "valid"},
        "reach_seconds": float(r["reach_seconds"]),
        **_cell_limits(visibility, reach_topup),
    }
    if robot_tour is not None:
        t = store.read_attrs(robot_tour)["attrs"]
        run = Path(run_dir)
        out.update({
            "cycle_time_s": float(t["cycle_time_s"]),
            "motion_time_s": float(t["motion_time_s"]),
            "dwell_s": float(t["dwell_s"]),
            "replanned_legs": int(t["replanned_legs"]),
            "unplannable_legs": int(t["unplannable_legs"]),
            "halted_before_leg": t.get("halted_before_leg"),
            "legs": int(t["legs"]),
            "cartesian_nearest_cycle_time_s": float(t["cartesian_nearest_cycle_time_s"]),
            "cartesian_dp_cycle_time_s": float(t["cartesian_dp_cycle_time_s"]),
            "ordering_seconds": float(t["ordering_seconds"]),
            "robot_program": str(run / "robot_program.json"),
            "robot_program_csv": str(run / "robot_program.csv"),
            "robot_script": str(run / "program.script") if r["model"].startswith("ur") else None,
        })
    return out


#: summary.json keys that were renamed, old name -> new name: the old name is still written beside
#: the new one, with the same value, for one release (scripts reading it have that long to move)
DEPRECATED_SUMMARY_KEYS: dict[str, str] = {"method1_count": "greedy_count", "method1_reduction": "greedy_reduction"}
DEPRECATED_ROBOT_KEYS: dict[str, str] = {"cartesian_greedy_cycle_time_s": "cartesian_nearest_cycle_time_s"}


def with_deprecated_keys(summary: dict) -> dict:
    """``summary`` with the deprecated aliases of renamed keys added (`DEPRECATED_SUMMARY_KEYS`)."""
    out = dict(summary)
    out.update({old: out[new] for old, new in DEPRECATED_SUMMARY_KEYS.items() if new in out})
    if isinstance(out.get("robot"), dict):
        robot = dict(out["robot"])
        robot.update({old: robot[new] for old, new in DEPRECATED_ROBOT_KEYS.items() if new in robot})
        out["robot"] = robot
    return out


@task(name="write_run_files", cache_policy=None, persist_result=False)
def write_run_files(run: dict, config: PlanConfig, refs: dict, recording: str | None, extra: dict | None = None) -> dict:
    """Write ``config.toml``, ``part.json``, ``lineage.json`` and ``summary.json`` into the run folder.

    Returns the summary.
    """
    run_dir = Path(run["run_dir"])
    summary = build_summary(run, refs, recording)
    summary.update(extra or {})
    atomic_write_text(run_dir / "config.toml", dump_toml(config))
    atomic_write_text(
        run_dir / "part.json",
        json.dumps({"source": run["part_path"], "sha256": run["file_hash"]}, indent=2) + "\n",
    )
    lineage = []
    for name, ref in unique_refs(refs).items():
        for r in ref if isinstance(ref, list) else [ref]:
            attrs = store.read_attrs(r)
            lin = attrs["lineage"]
            lineage.append(
                {
                    "artifact": name,
                    "path": store.run_relative(run_dir, r["path"]),
                    "task": lin["stage"],
                    "key": lin["key"],
                    "content_hash": lin["content_hash"],
                    "params": lin["params"],
                    "inputs": lin["inputs"],
                    "code_version": lin["code_version"],
                    "created": lin["created"],
                    "started": attrs["attrs"].get("started"),
                    "finished": attrs["attrs"].get("finished"),
                }
            )
    atomic_write_text(
        run_dir / "lineage.json",
        json.dumps({"part_sha256": run["file_hash"], "code_version": store.code_version(), "artifacts": lineage}, indent=2) + "\n",
    )
    atomic_write_text(run_dir / "summary.json", json.dumps(with_deprecated_keys(summary), indent=2) + "\n")
    return summary
