"""Task: the run's figures as Prefect artifacts, so a run can be judged from the Prefect UI.

At the end of a plan: a markdown artifact with the summary table (counts, unseen
area, tour length, time per stage) and a table artifact comparing the selection
methods that ran (count, validity, lower bound, proven gap, seconds).  Keys are
per part (``summary-<run folder>``, ``selection-<run folder>``), so the UI's
artifact page keeps one history per part.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Mapping

from prefect import task

from tasks import store

__all__ = ["summary_markdown", "selection_table", "artifact_keys", "publish_run_artifacts_task"]

_METHOD_NAMES = {"greedy": "greedy (area added)", "weighted": "weighted (PSO feature weights)",
                 "annealing": "annealing (simulated)", "exact": "exact set cover (HiGHS)"}


def artifact_keys(run_dir: str | Path) -> dict[str, str]:
    """The artifact keys of one run folder: ``summary`` and ``selection`` (lowercase, digits, dashes)."""
    slug = re.sub(r"[^a-z0-9-]+", "-", Path(run_dir).name.lower()).strip("-")[:80]
    return {"summary": f"summary-{slug}", "selection": f"selection-{slug}"}


def _fmt(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        return f"{value:,.4g}" if abs(value) < 1e4 else f"{value:,.1f}"
    return str(value)


def summary_markdown(summary: Mapping[str, Any]) -> str:
    """The summary table (and time per stage) of ``summary.json`` as markdown."""
    rows = [
        ("part", Path(str(summary.get("part", ""))).name),
        ("faces", summary.get("faces")),
        ("seed faces (candidate poses)", summary.get("seed_faces")),
        ("valid viewpoints", summary.get("valid_viewpoints")),
    ]
    rows += [(f"dropped: {k}", v) for k, v in summary.get("dropped", {}).items()]
    if "measurable_area_fraction" in summary:
        rows.append(("measurable area", f"{100 * summary['measurable_area_fraction']:.2f} %"))
    rows.append(("greedy selection", summary.get("greedy_count")))
    for key, label in (("selection_method", "selection used"), ("selected_count", "selected viewpoints")):
        if key in summary:
            rows.append((label, summary[key]))
    if summary.get("uncovered_area_fraction") is not None:
        rows.append(("unseen area", f"{100 * summary['uncovered_area_fraction']:.2f} %"))
    for item in summary.get("uncovered", [])[:5]:
        rows.append(("  not covered", item.get("sentence", "")))
    if summary.get("tour_length_mm") is not None:
        rows.append(("tour length", f"{summary['tour_length_mm']:,.1f} mm"))
    for key, label in (("detour_legs", "legs with a detour"), ("masks", "masks")):
        if summary.get(key) is not None:
            rows.append((label, summary[key]))
    lines = [f"# viewplan: {Path(str(summary.get('part', ''))).name}", "", "| figure | value |", "|---|---|"]
    lines += [f"| {k} | {_fmt(v)} |" for k, v in rows]
    stages = summary.get("stage_seconds", {})
    if stages:
        lines += ["", "| stage | seconds |", "|---|---:|"]
        lines += [f"| {stage} | {sec:.2f} |" for stage, sec in stages.items()]
    if "wall_seconds" in summary:
        lines += ["", f"wall time {summary['wall_seconds']:.1f} s"]
    lines += ["", f"run folder `{summary.get('run_dir', '')}`"]
    return "\n".join(lines) + "\n"


def selection_table(refs: Mapping[str, Any], chosen: str | None = None) -> list[dict]:
    """One row per selection method that ran: method, count, valid, lower bound, gap, seconds, chosen."""
    rows = []
    for method, name in _METHOD_NAMES.items():
        ref = refs.get(f"select_{method}")
        if ref is None:
            continue
        a = store.read_attrs(ref).get("attrs", {})
        rows.append({
            "method": name, "count": a.get("count"), "valid": a.get("valid"),
            "lower_bound": a.get("lower_bound"), "gap": a.get("gap"),
            "seconds": round(float(a.get("seconds", 0.0)), 3), "time_limited": a.get("time_limited", False),
            "chosen": method == chosen,
        })
    return rows


@task(name="publish_run_artifacts", cache_policy=None, persist_result=False)
def publish_run_artifacts_task(summary: dict, refs: dict) -> dict:
    """Create the run's summary (markdown) and selection-methods (table) artifacts; their ids."""
    from prefect.artifacts import create_markdown_artifact, create_table_artifact

    keys = artifact_keys(summary["run_dir"])
    out = {"summary": str(create_markdown_artifact(markdown=summary_markdown(summary), key=keys["summary"],
                                                   description="viewplan run summary"))}
    table = selection_table(refs, summary.get("selection_method"))
    if table:
        out["selection"] = str(create_table_artifact(table=table, key=keys["selection"],
                                                     description="selection methods compared"))
    return out
