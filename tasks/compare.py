"""Task: ``compare.json``, the four selection methods side by side, and its table (study Table 5.1 extended).

``compare.json`` (written atomically into the run folder)::

    {"part", "run_dir", "faces", "candidates", "measurable_area_fraction",
     "lower_bound", "lower_bound_seconds", "chosen",
     "methods": {<method>: {"count", "valid", "lower_bound", "gap", "seconds", "time_limited",
                            "reduction_vs_candidates", "vs_greedy", "missing_area_mm2",
                            "covered_area_mm2", "artifact", "info"}},
     "study": {...}}

``lower_bound`` is the best proven bound: the LP bound of the ``lower_bound``
stage, raised to the exact cover's MIP dual bound when that is higher.  ``gap``
is ``(count - lower_bound) / count``; the annealing's relaxed validity (it may miss as
much area as the greedy selection's last viewpoint added) allows a count below the bound, so
its gap can be negative.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

from prefect import task
from prefect.cache_policies import NO_CACHE

from tasks import store
from tasks.report import atomic_write_text
from tasks.selection import method_of, pick_method, read_lower_bound, selection_summary
from viewplan.study import study

__all__ = ["STUDY", "COMPARE_FILE", "build_compare", "write_compare_task", "format_compare_table"]

COMPARE_FILE = "compare.json"

#: the study's bunny results (Tables 5.1, 5.2), from its one table `viewplan.study`
STUDY: dict[str, Any] = {
    "candidates": study("viewpoints"),
    "methods": {
        "greedy": {"count": study("greedy_count"), "time": study("greedy_time"), "seconds": 600.0},
        "weighted": {"count": study("weighted_count"), "time": study("weighted_time"), "seconds": 3.5 * 86400.0},
        "annealing": {"count": study("annealing_count"), "time": study("annealing_time"), "seconds": 8.5 * 3600.0},
        "exact": {"count": study("exact_count"), "time": "-", "seconds": None},
    },
}
_LABELS = {"greedy": "greedy (Method 1)", "weighted": "weighted (Method 2)", "annealing": "annealing (Method 3)",
           "exact": "Exact set cover (HiGHS)"}
#: rows of the table, in the study's order
_TABLE_ORDER = ("greedy", "weighted", "annealing", "exact")


def build_compare(run_dir: str, measurable: Mapping[str, Any], selections: Sequence[Mapping[str, Any]],
                  bound: Mapping[str, Any] | None, choice: Mapping[str, Any] | None = None, *,
                  part_path: str | None = None) -> dict:
    """The comparison as a dict (see the module docstring), from the artifacts' attributes.

    Parameters
    ----------
    run_dir : the run folder (artifact paths are written relative to it)
    measurable : the ``visibility`` artifact
    selections : ``select_<method>`` artifacts
    bound : the ``lower_bound`` artifact, or None
    choice : the ``selection`` artifact (`tasks.selection.choose_selection_task`), or None: then
        ``chosen`` is the best of ``selections``
    part_path : the part file, for the record
    """
    vis = store.read_attrs(measurable)["attrs"]
    attrs = selection_summary(selections)
    chosen = store.read_attrs(choice)["attrs"] if choice is not None else None
    lb = read_lower_bound(bound) if bound is not None else None
    best_bound = lb["lower_bound"] if lb is not None else None
    for a in attrs.values():
        if a.get("lower_bound") is not None:
            best_bound = max(best_bound or 0, int(a["lower_bound"]))
    p = int(vis["viewpoints"])
    count1 = int(attrs["greedy"]["count"]) if "greedy" in attrs else None
    methods: dict[str, dict] = {}
    for ref in selections:
        name = method_of(ref)
        a = attrs[name]
        count = int(a["count"])
        methods[name] = {
            "count": count,
            "valid": bool(a["valid"]),
            "lower_bound": best_bound,
            "gap": None if best_bound is None else ((count - best_bound) / count if count else 0.0),
            "seconds": float(a["seconds"]),
            "time_limited": bool(a.get("time_limited", False)),
            "reduction_vs_candidates": 1.0 - count / p if p else 0.0,
            "vs_greedy": None if not count1 else count / count1 - 1.0,
            "missing_area_mm2": float(a.get("missing_area_mm2", 0.0)),
            "covered_area_mm2": float(a.get("covered_area_mm2", 0.0)),
            "own_lower_bound": a.get("lower_bound"),
            "artifact": _relative(run_dir, ref["path"]),
            "info": a.get("info", {}),
        }
    return {
        "part": part_path,
        "run_dir": str(run_dir),
        "faces": int(vis["faces"]),
        "candidates": p,
        "measurable_area_fraction": float(vis["measurable_area_mm2"] / vis["area_mm2"]) if vis.get("area_mm2") else None,
        "lower_bound": best_bound,
        "lp_lower_bound": None if lb is None else lb["lower_bound"],
        "lower_bound_seconds": None if lb is None else float(lb["seconds"]),
        "chosen": chosen["method"] if chosen else pick_method(attrs, "best"),
        "requested": chosen["requested"] if chosen else "best",
        "methods": methods,
        "study": STUDY,
    }


@task(name="write_compare", cache_policy=NO_CACHE, persist_result=False)
def write_compare_task(run_dir: str, measurable: dict, selections: list[dict], bound: dict | None,
                       choice: dict | None = None, part_path: str | None = None) -> dict:
    """Write ``<run_dir>/compare.json`` atomically and return its content (`build_compare`)."""
    compare = build_compare(run_dir, measurable, selections, bound, choice, part_path=part_path)
    atomic_write_text(Path(run_dir) / COMPARE_FILE, json.dumps(compare, indent=2) + "\n")
    return compare


def _seconds(x: float | None) -> str:
    if x is None:
        return "-"
    if x >= 86400:
        return f"{x / 86400:.1f} d"
    if x >= 3600:
        return f"{x / 3600:.1f} h"
    if x >= 60:
        return f"{x / 60:.1f} min"
    return f"{x:.1f} s"


def _pct(x: float | None, signed: bool = False) -> str:
    if x is None:
        return "-"
    return f"{100 * x:+.2f}" if signed else f"{100 * x:.2f}"


def format_compare_table(compare: Mapping[str, Any]) -> str:
    """The study's Table 5.1 extended: ours (count, reductions, bound, gap, time) beside the study's.

    Pure string formatting of a `build_compare` dict.
    """
    study = compare.get("study", STUDY)
    sc = study["candidates"]
    s1 = study["methods"]["greedy"]["count"]
    head = (f"{'method':26s} {'count':>6s} {'red. %':>7s} {'vs M1 %':>8s} {'bound':>6s} {'gap %':>7s} "
            f"{'time':>8s} {'valid':>5s} | {'study':>6s} {'red. %':>7s} {'vs M1 %':>8s} {'time':>8s}")
    lines = [f"viewpoint selection: {compare['candidates']:,} candidates (study: {sc:,}), "
             f"{compare['faces']:,} faces", head, "-" * len(head)]
    methods = compare["methods"]
    for name in [m for m in _TABLE_ORDER if m in methods] + [m for m in methods if m not in _TABLE_ORDER]:
        r = methods[name]
        st = study["methods"].get(name, {})
        stc = st.get("count")
        bound = "-" if r["lower_bound"] is None else str(r["lower_bound"])
        time_s = _seconds(r["seconds"]) + ("*" if r.get("time_limited") else "")
        lines.append(
            f"{_LABELS.get(name, name):26s} {r['count']:6d} {_pct(r['reduction_vs_candidates']):>7s} "
            f"{_pct(r['vs_greedy'], True):>8s} {bound:>6s} {_pct(r['gap']):>7s} {time_s:>8s} {str(r['valid']):>5s} | "
            f"{'-' if stc is None else stc:>6} {'-' if stc is None else f'{100 * (1 - stc / sc):.2f}':>7s} "
            f"{'-' if stc is None else f'{100 * (stc / s1 - 1):+.2f}':>8s} {st.get('time', '-'):>8s}"
        )
    notes = []
    if compare.get("lower_bound") is not None:
        lp = compare.get("lp_lower_bound")
        notes.append(f"lower bound {compare['lower_bound']} (LP bound {lp if lp is not None else '-'}"
                     f" in {_seconds(compare.get('lower_bound_seconds'))}); gap = (count - bound) / count")
    if any(r.get("time_limited") for r in methods.values()):
        notes.append("* stopped at its time limit: the gap is what it proved by then")
    if "annealing" in methods:
        notes.append("the annealing is valid when it misses at most the area the greedy selection's last viewpoint added, "
                     "so it may go below the bound of a full cover")
    notes.append(f"used for the tour: {compare.get('chosen')} (selection.method = {compare.get('requested')})")
    return "\n".join(lines + notes)


def _relative(run_dir: Path, path: str) -> str:
    try:
        return store.run_relative(run_dir, path)
    except ValueError:
        return path
