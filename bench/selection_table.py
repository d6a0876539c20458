"""The selection section's rows and table: the four methods of a ``viewplan compare`` run beside the study.

Rows come from the run's ``compare.json`` (`tasks.compare`) and, for the solver's own
account of the exact cover, from the ``select_exact`` artifact's attributes: HiGHS's
``info.status``, ``time_limited`` and, when the stage records one, the ``limit`` that
stopped it.
"""

from __future__ import annotations

from pathlib import Path

from viewplan.study import study

__all__ = ["LABELS", "selection_rows", "format_table"]

LABELS = {"greedy": "greedy (Method 1)", "weighted": "weighted (Method 2)", "annealing": "annealing (Method 3)",
          "exact": "Exact set cover"}


def selection_rows(compare: dict, run_dir: str | Path) -> list[dict]:
    """One row per method (study order), then the lower bound.

    Each row: ``method``, ``count``, ``reduction_pct`` (vs candidates), ``vs_greedy_pct``,
    ``lower_bound``, ``gap``, ``seconds``, ``valid``, ``missing_area`` mm^2, ``info``; the
    exact cover's also ``status``, ``time_limited``, ``limit``.
    """
    from tasks import store

    rows: list[dict] = []
    for name in ("greedy", "weighted", "annealing", "exact"):
        m = compare["methods"].get(name)
        if m is None:
            continue
        row = {
            "method": name, "count": int(m["count"]), "reduction_pct": 100.0 * m["reduction_vs_candidates"],
            "vs_greedy_pct": 100.0 * m["vs_greedy"], "lower_bound": m["lower_bound"], "gap": m["gap"],
            "seconds": float(m["seconds"]), "valid": bool(m["valid"]), "missing_area": float(m.get("missing_area_mm2", 0.0)),
            "info": m.get("info", {}),
        }
        if name == "exact":
            path = Path(m["artifact"])
            attrs = store.read_attrs({"path": str(path if path.is_absolute() else Path(run_dir) / path)})["attrs"]
            info = attrs.get("info", {})
            row.update(status=info.get("status", "-"), time_limited=bool(attrs.get("time_limited", False)),
                       limit=attrs.get("limit", info.get("limit")))
        rows.append(row)
    rows.append({"method": "lower_bound", "count": compare.get("lower_bound"), "seconds": compare.get("lower_bound_seconds")})
    return rows


def _study_count(method: str):
    return study(f"{method}_count")


def format_table(rows: list[dict]) -> str:
    """The rows as a text table next to the study's Table 5.1 / 5.2 numbers; the exact cover's solver status below."""
    head = (f"{'method':26s} {'count':>6s} {'red. %':>7s} {'vs M1 %':>8s} {'bound':>6s} {'gap %':>6s} {'seconds':>8s} "
            f"{'valid':>5s} {'missing mm2':>11s} | {'study':>6s} {'study time':>10s}")
    lines = [head, "-" * len(head)]
    bound_row = next((r for r in rows if r["method"] == "lower_bound"), None)
    for r in rows:
        if r["method"] == "lower_bound":
            continue
        sc = _study_count(r["method"])
        st = study(f"{r['method']}_time") if r["method"] != "exact" else "-"
        bound = "-" if r["lower_bound"] is None else f"{r['lower_bound']:d}"
        gap = "-" if r["gap"] is None else f"{100 * r['gap']:.2f}"
        lines.append(
            f"{LABELS.get(r['method'], r['method']):26s} {r['count']:6d} {r['reduction_pct']:7.2f} {r['vs_greedy_pct']:+8.1f} "
            f"{bound:>6s} {gap:>6s} {r['seconds']:8.1f} {str(r['valid']):>5s} {r['missing_area']:11.3g} | "
            f"{'-' if sc is None else sc:>6} {st:>10s}"
        )
    exact = next((r for r in rows if r["method"] == "exact"), None)
    if exact is not None:
        limit = exact.get("limit") or "none"
        timed = "yes" if exact["time_limited"] else "no"
        lines.append(f"(exact cover: solver status {exact['status']}; stopped by a limit: {limit}; by wall-clock time: {timed})")
    if bound_row is not None and bound_row.get("count") is not None:
        secs = bound_row.get("seconds")
        lines.append(f"(lower bound {bound_row['count']}" + (f", LP in {secs:.1f} s" if secs is not None else "")
                     + f"; study's candidates: {study('viewpoints'):,})")
    return "\n".join(lines)
