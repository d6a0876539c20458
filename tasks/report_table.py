"""The summary as the console's table: what ``viewplan plan`` prints at its end.

`tasks.report` builds ``summary.json``; this module lays the same figures out for people,
one line each (the labels and the keys they show are listed in the README's console
contract).  Pure formatting: it reads the summary dict and nothing else.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["format_summary", "fmt_seconds", "curve_table_lines", "TABLE_KEYS", "ROBOT_TABLE_KEYS"]


def fmt_seconds(x: float) -> str:
    return f"{x:8.2f} s"



def _format_robot(robot: dict, add) -> None:
    """The summary's robot lines: reach, the cell's limits, placement, alternatives, cycle time, setups."""
    add(f"{'robot: ' + robot['model']:34s} {robot['reachable_viewpoints']:,} of {robot['candidates_checked']:,} "
        f"valid viewpoints reachable (reach {robot['reach_seconds']:.2f} s)")
    if "tool_limited_area_fraction" in robot:
        add(f"{'  area measured: cell / no arm':34s} {100 * robot['measurable_area_fraction']:.1f} % / "
            f"{100 * robot['no_arm_measurable_area_fraction']:.1f} % (tool-limited bound "
            f"{100 * robot['tool_limited_area_fraction']:.1f} % on this table, "
            f"{100 * robot.get('tool_limited_any_setup_area_fraction', 0.0):.1f} % in any setup)")
    place = robot.get("placement")
    if place:
        for name in ("best", "default"):
            t = place[name]
            add(f"{'  placement, ' + ('searched' if name == 'best' else 'default'):34s} "
                f"({', '.join(f'{x:.0f}' for x in t['position_mm'])}) mm, yaw {t['yaw_deg']:g} deg: "
                f"{100 * t['area_mm2'] / place['area_mm2']:.1f} % measurable, ~{t['cycle_time_s']:.0f} s"
                + (f" ({place['trials']} placements tried)" if name == "best" else ""))
    alt = robot.get("alternatives")
    if alt:
        add(f"{'  arm alternatives':34s} {alt['reached']} of {alt['points']} lost points served by a pose the arm "
            f"takes, {alt['tool_free']} by a free camera body only")
    for reason, n in robot.get("rejected", {}).items():
        if n:
            add(f"{'  not reachable: ' + reason:34s} {n:,}")
    if "cycle_time_s" in robot:
        add(f"{'robot cycle time':34s} {robot['cycle_time_s']:.2f} s (motion {robot['motion_time_s']:.2f} s, "
            f"dwell {robot['dwell_s']:.2f} s)")
        add(f"{'  legs replanned / unplannable':34s} {robot['replanned_legs']} / {robot['unplannable_legs']}")
        add(f"{'  robot program':34s} {robot['robot_program']}")
        halt = robot.get("halted_before_leg")
        if halt:
            add(f"{'  PROGRAM HALTS':34s} before leg {halt['leg']} (no collision-free motion to stop {halt['to_stop']}): "
                f"a blocking popup, then halt; {halt['stops_reached']} stops measured before it")
    setups = robot.get("setups")
    if setups:
        for row in setups["per_setup"]:
            add(f"{'  setup ' + str(row['setup']) + ': ' + row['label']:34s} {row['viewpoints']} viewpoints, "
                f"{row['cycle_time_s']:.1f} s, +{100 * row['area_added_fraction']:.1f} % of the area "
                f"(rpy {', '.join(f'{v:g}' for v in row['part_rpy_deg'])} deg)")
        add(f"{'  all setups':34s} {100 * setups['measured_area_fraction']:.1f} % of the area measured, "
            f"{setups['total_time_s']:.1f} s with {setups['setup_cost_s']:g} s per re-clamp")



#: label of a summary-table line -> the ``summary.json`` key whose value it shows (dotted: nested);
#: a plan with an arm shows its candidates' valid and reachable counts from ``robot``
TABLE_KEYS: dict[str, str] = {
    "part": "part",
    "faces": "faces",
    "surface area": "area_mm2",
    "coverage unit": "coverage_units",
    "seed faces (candidate poses)": "seed_faces",
    "valid viewpoints": "valid_viewpoints",
    "measurable area": "measurable_area_fraction",
    "greedy selection": "greedy_count",
    "selection used": "selection_method",
    "selected viewpoints": "selected_count",
    "lower bound (proven)": "lower_bound",
    "gap to the lower bound": "gap",
    "unseen measurable area": "selection_missing_area_mm2",
    "tour length": "tour_length_mm",
    "legs with a detour": "detour_legs",
    "masks": "masks",
    "stages read from the cache": "cached_stages",
    "run folder": "run_dir",
    "recording": "recording",
}

#: the same in a plan with an arm, where the visibility and everything after it see the reachable viewpoints
ROBOT_TABLE_KEYS: dict[str, str] = {
    **TABLE_KEYS,
    "valid viewpoints": "robot.candidates_checked",
    "  reachable by the arm": "robot.reachable_viewpoints",
}


def _row(add, label: str, text: str) -> None:
    add(f"{label:34s} {text}")


def _format_candidates(summary: dict, add) -> None:
    """The part, its coverage unit, the candidates and what measures the surface."""
    _row(add, "part", Path(summary["part"]).name)
    _row(add, "faces", f"{summary['faces']:,}")
    _row(add, "surface area", f"{summary['area_mm2']:,.1f} mm^2")
    if summary.get("coverage_unit") == "samples":
        _row(add, "coverage unit", f"{summary['coverage_units']:,} surface samples, {summary['sample_spacing_mm']:.3g} "
             f"mm apart ({summary['sample_curved_spacing_mm']:.3g} mm where the surface turns)")
    else:
        _row(add, "coverage unit", f"{summary['coverage_units']:,} faces by their centroids (the study's rule)")
    _row(add, "seed faces (candidate poses)", f"{summary['seed_faces']:,}")
    robot = summary.get("robot")
    if robot:
        _row(add, "valid viewpoints", f"{robot['candidates_checked']:,}")
        _row(add, "  reachable by the arm", f"{robot['reachable_viewpoints']:,}")
    else:
        _row(add, "valid viewpoints", f"{summary['valid_viewpoints']:,}")
    for reason, n in summary.get("dropped", {}).items():
        _row(add, "  dropped: " + reason, f"{n:,}")
    _row(add, "measurable area", f"{100 * summary['measurable_area_fraction']:.2f} %")
    if summary.get("topup_tilted"):
        _row(add, "  tilted top-up views", f"{summary['topup_tilted']:,} (aimed off the normal, within the glance limit)")


def _format_selection(summary: dict, add) -> None:
    """The greedy selection, what stays uncovered, the selection used and its bound."""
    _row(add, "greedy selection", f"{summary['greedy_count']:,} viewpoints "
         f"({100 * summary['greedy_reduction']:.2f} % reduction)")
    for item in summary.get("uncovered", []):
        _row(add, "  not covered", item["sentence"])
    for h in summary.get("what_would_help", [])[:3]:
        _row(add, "  would help", h["sentence"])
    if summary.get("reduced_elements"):
        _row(add, "coverage problem (reduced)", f"{summary['reduced_elements']:,} elements, "
             f"{summary['reduced_nnz']:,} nonzeros (of {summary['measurable_pairs']:,} face pairs)")
    shown = {"selection_method": str, "selected_count": "{:,}".format, "lower_bound": "{:,}".format,
             "gap": lambda g: f"{100 * g:.1f} % (selected - bound) / selected",
             "selection_missing_area_mm2": lambda a: f"{a:,.1f} mm^2", "tour_length_mm": lambda t: f"{t:,.1f} mm",
             "detour_legs": "{:,}".format, "masks": "{:,}".format}
    labels = {key: label for label, key in TABLE_KEYS.items()}
    for key, fmt in shown.items():
        if summary.get(key) is not None:
            _row(add, labels[key], fmt(summary[key]))


def _format_times(summary: dict, add) -> None:
    """Per stage its compute time; a stage read from the cache says so (its time is the earlier run's)."""
    cached = set(summary.get("cached_stages", []))
    stages = summary.get("stage_seconds", {})
    add("time per stage (computed in this run, or read from the cache: the time it took when computed)")
    for stage, sec in stages.items():
        add(f"  {stage:32s} {fmt_seconds(sec)}" + ("  read from the cache" if stage in cached else ""))
    if stages:
        _row(add, "stages read from the cache", f"{len(cached & set(stages)):,} of {len(stages):,}")
    if "wall_seconds" in summary:
        _row(add, "wall time (incl. orchestration)", fmt_seconds(summary["wall_seconds"]))


def curve_table_lines(rows: list[dict]) -> list[str]:
    """The curve as a fixed-width table (console, benchmark): one line per target share."""
    def num(v, fmt):
        return format(v, fmt) if v is not None else "-".rjust(int("".join(c for c in fmt.split(".")[0] if c.isdigit()) or 1))

    out = [f"{'target':>7s} {'viewpoints':>10s} {'bound':>6s} {'gap':>6s} {'measured':>9s} {'plan stops':>10s} "
           f"{'tour mm':>9s} {'cycle s':>8s}  from"]
    for r in rows:
        out.append(f"{100 * r['target_area_fraction']:6.1f}% {r['viewpoints']:10d} {r['lower_bound']:6d} "
                   f"{100 * r['gap']:5.1f}% {100 * r['measured_area_fraction']:8.2f}% {num(r['plan_stops'], '10d')} "
                   f"{num(r['tour_length_mm'], '9.1f')} {num(r['cycle_time_s'], '8.1f')}  {r['method']}")
    return out


def format_summary(summary: dict) -> str:
    """The human table printed at the end of ``viewplan plan``: one line per figure, each labelled
    as `TABLE_KEYS` (or `ROBOT_TABLE_KEYS`) says, showing that key's ``summary.json`` value."""
    lines: list[str] = []
    add = lines.append
    add("")
    add("viewplan summary")
    add("-" * 60)
    _format_candidates(summary, add)
    _format_selection(summary, add)
    if summary.get("coverage_curve"):
        add("coverage-cost curve (share of the measurable area; plan stops: this plan's stops that reach it)")
        for line in curve_table_lines(summary["coverage_curve"]):
            add("  " + line)
    robot = summary.get("robot")
    if robot:
        _format_robot(robot, add)
    for stage, why in summary.get("stepped_aside", {}).items():
        _row(add, "stepped aside: " + stage, why)
    for w in summary.get("load_report", {}).get("warnings", []):
        _row(add, "warning", w)
    _format_times(summary, add)
    _row(add, "run folder", summary["run_dir"])
    _row(add, "recording", str(summary.get("recording")))
    if summary.get("report"):
        _row(add, "report", summary["report"])
    return "\n".join(lines)
