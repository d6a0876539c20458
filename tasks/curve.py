"""Task: the coverage-cost curve of a plan (viewpoints, bound, tour and cycle time per target share).

Every point reuses the plan's measurability (the reduced matrix of its ``visibility``
artifact) and its computed selections: per target share of the measurable area, the smallest
partial cover over the methods' full covers and Method 1 on every viewpoint
(`viewplan.selection.partial.coverage_curve`), its proven Lagrangian bound, and the smallest
subset of the plan's own stops that reaches the target, with that subset's tour length (exact,
on the plan's distance matrix) and the arm's cycle time (estimated,
`viewplan.ordering.subset`).  The point at 100 % is the plan itself.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_reduced
from tasks._prefect import current_key, stage_task
from tasks.progress import Progress
from tasks.report_table import curve_table_lines
from viewplan.ordering.stops import camera_stops
from viewplan.ordering.subset import subset_cycle_time_s, subset_tour_length_mm
from viewplan.selection.partial import CURVE_TARGETS, CurvePoint, coverage_curve, curve_progress_total

__all__ = ["coverage_curve_task", "select_target_share_task", "read_curve", "curve_table_lines"]


def _method(ref: Mapping[str, Any]) -> str:
    return str(ref["stage"]).removeprefix("select_")


def _tour_lengths(tour: dict, distances: dict, selected: np.ndarray, subsets: list[np.ndarray]) -> list[float]:
    """Per subset of the plan's viewpoints, the planned tour's length over them (home kept)."""
    order = store.read_artifact(tour, ["order"])["order"].astype(np.int64)
    d = store.read_artifact(distances, ["matrix"])["matrix"]
    length = float(store.read_attrs(tour)["attrs"]["length_mm"])
    n, k = d.shape[0], selected.size
    # closed or open: whichever reproduces the planned tour's own length
    closed = abs(subset_tour_length_mm(d, order, np.ones(n, bool), closed=True) - length) <= 1e-6 * max(length, 1.0)
    out = []
    for sub in subsets:
        keep = np.ones(n, dtype=bool)
        keep[:k] = np.isin(selected, sub)
        out.append(subset_tour_length_mm(d, order, keep, closed=closed))
    return out


def _limits(model: str) -> tuple[np.ndarray, np.ndarray] | None:
    try:
        from viewplan.robot.models import get_model

        m = get_model(model)
    except (ImportError, ValueError):
        return None
    return np.asarray(m.qd_max_rad_s, float), np.asarray(m.qdd_max_rad_s2, float)


def _cycle_times(robot_tour: dict, selected: np.ndarray, subsets: list[np.ndarray]) -> list[float | None]:
    """Per subset of the plan's viewpoints, the arm's estimated cycle time over them (None: unknown arm)."""
    attrs = store.read_attrs(robot_tour)["attrs"]
    a = store.read_artifact(robot_tour, ["order", "stop_q"])
    q, k = a["stop_q"], selected.size
    limits = _limits(str(attrs.get("model", "")))
    if limits is None or q.shape[1] != limits[0].size or q.shape[0] != k:
        return [None] * len(subsets)
    visit = camera_stops(a["order"], k)  # selection positions in visiting order
    stops = max(int(attrs["stops"]), 1)
    closed = int(attrs["legs"]) >= stops
    out: list[float | None] = []
    for sub in subsets:
        keep = np.isin(selected[visit], sub)
        out.append(subset_cycle_time_s(q, keep, *limits, motion_time_s=float(attrs["motion_time_s"]),
                                       dwell_per_stop_s=float(attrs["dwell_s"]) / stops, closed=closed))
    return out


def _rows(points: list[CurvePoint], plan: dict, lengths: list[float], cycles: list[float | None]) -> list[dict]:
    rows = []
    for p, length, cycle in zip(points, lengths, cycles):
        full = p.target_area_fraction >= 1.0 and plan["target"] >= 1.0
        beyond = p.target_area_fraction > plan["target"]  # a partial plan's stops cannot reach it
        count = plan["count"] if full else int(p.selected_index.size)
        bound = max(p.lower_bound, plan["lower_bound"] or 0) if full else p.lower_bound
        bound = min(bound, count)
        rows.append({
            "target_area_fraction": p.target_area_fraction,
            "viewpoints": count,
            "method": plan["method"] if full else p.method,
            "lower_bound": int(bound),
            "gap": (count - bound) / count if count else 0.0,
            "measured_area_fraction": (float(plan["covered"]) if full else p.covered_area_mm2) / p.measurable_area_mm2
            if p.measurable_area_mm2 else 0.0,
            "plan_stops": None if beyond else plan["count"] if full else int(p.plan_subset_index.size),
            "tour_length_mm": None if beyond else length,
            "cycle_time_s": None if beyond else cycle,
        })
    return rows


@stage_task("coverage_curve")
def coverage_curve_task(
    run_dir: str, measurable: dict, selection: dict, selections: list[dict], tour: dict, distances: dict,
    robot_tour: dict | None = None, bound: dict | None = None, bound_iterations: int = 80,
) -> dict:
    """The coverage-cost curve at `CURVE_TARGETS`: attrs ``rows`` (one dict per target), arrays
    ``selected_index`` / ``selected_indptr`` (the partial cover of each target, in row order)."""
    red = load_reduced(measurable)
    with Stopwatch() as sw:
        selected = store.read_artifact(selection, ["selected_index"])["selected_index"].astype(np.int64)
        pools = {_method(r): store.read_artifact(r, ["selected_index"])["selected_index"].astype(np.int64)
                 for r in selections}
        total = curve_progress_total(red.matrix.shape[1], pools, selected, CURVE_TARGETS, bound_iterations)
        with Progress("coverage curve", total, unit="bound iterations",
                      stage="coverage_curve", run_dir=run_dir) as bar:
            points = coverage_curve(red.matrix, red.element_area, pools, selected, bound_iterations=bound_iterations,
                                    on_progress=bar.update)
        s = store.read_attrs(selection)["attrs"]
        lb = store.read_artifact(bound, ["lower_bound"])["lower_bound"][0] if bound is not None else s.get("lower_bound")
        measured = np.zeros(red.matrix.shape[0], bool)
        measured[np.unique(red.matrix[:, selected].indices)] = True
        plan = {"count": int(selected.size), "method": s.get("method"), "lower_bound": None if lb is None or lb < 0 else int(lb),
                "covered": float(red.element_area[measured].sum()), "target": float(s.get("target_area_fraction", 1.0))}
        subsets = [p.plan_subset_index if p.target_area_fraction < plan["target"] else selected for p in points]
        lengths = _tour_lengths(tour, distances, selected, subsets)
        cycles = _cycle_times(robot_tour, selected, subsets) if robot_tour is not None else [None] * len(points)
        rows = _rows(points, plan, lengths, cycles)
    covers = [selected if p.target_area_fraction >= 1.0 and plan["target"] >= 1.0 else p.selected_index for p in points]
    arrays = {"selected_index": np.concatenate(covers).astype(np.int64) if covers else np.zeros(0, np.int64),
              "selected_indptr": np.r_[0, np.cumsum([c.size for c in covers])].astype(np.int64)}
    ref = store.write_artifact(run_dir, "coverage_curve", current_key(), arrays,
                               attrs={"rows": rows, "targets": list(CURVE_TARGETS),
                                      "bound": "Lagrangian relaxation of the partial cover "
                                               f"({bound_iterations} subgradient iterations at the largest share, 30 % of that "
                                               "per smaller share, warm-started); at 100 % also the plan's own",
                                      "cycle_time": "estimated: the plan's arm tour over the kept stops" if robot_tour else None,
                                      **sw.attrs()})
    ref["meta"] = {"points": len(rows)}
    return ref


def read_curve(curve: Mapping[str, Any]) -> list[dict]:
    """The curve's rows (see `coverage_curve_task`)."""
    return list(store.read_attrs(curve)["attrs"]["rows"])


@stage_task("selection_target")
def select_target_share_task(run_dir: str, measurable: dict, selection: dict, selections: list[dict],
                             target_area_fraction: float, bound_iterations: int = 150) -> dict:
    """The selection that feeds the tour when ``selection.target_area_fraction`` < 1: the smallest partial
    cover of the target over the methods' full covers and Method 1 on every viewpoint, with its proven
    bound; attributes as the full ``selection`` artifact's (``lower_bound`` is the partial cover's)."""
    from viewplan.selection.greedy import coverage_counts
    from viewplan.selection.partial import bound_partial_cover

    red = load_reduced(measurable)
    with Stopwatch() as sw:
        full = store.read_artifact(selection, ["selected_index"])["selected_index"].astype(np.int64)
        pools = {_method(r): store.read_artifact(r, ["selected_index"])["selected_index"].astype(np.int64)
                 for r in selections}
        point = coverage_curve(red.matrix, red.element_area, pools, full, targets=(target_area_fraction,),
                               bound_iterations=bound_iterations)[0]
        chosen = point.selected_index
        s_method = store.read_attrs(selection)["attrs"].get("method")
        method = s_method if point.method == "plan" else point.method
        bound, _, _ = bound_partial_cover(red.matrix, red.element_area, target_area_fraction,
                                          upper=int(chosen.size), iterations=bound_iterations)
        counts = coverage_counts(red.matrix, chosen)
    s = store.read_attrs(selection)["attrs"]
    count, bound = int(chosen.size), min(int(bound), int(chosen.size))
    ref = store.write_artifact(
        run_dir, "selection_target", current_key(), {"selected_index": chosen},
        attrs={**{k: s[k] for k in ("requested", "counts", "method_counts") if k in s},
               "method": method, "count": count, "valid": False, "pool": point.method, "target_area_fraction": float(target_area_fraction),
               "measured_area_fraction": point.covered_area_mm2 / point.measurable_area_mm2 if point.measurable_area_mm2 else 0.0,
               "missing_area_mm2": float(red.element_area[counts == 0].sum()), "method_missing_area_mm2": 0.0,
               "completed_with": 0, "lower_bound": bound, "gap": (count - bound) / count if count else 0.0,
               "full_cover_count": int(full.size), **sw.attrs()},
    )
    ref["meta"] = {"method": method, "count": count}
    return ref
