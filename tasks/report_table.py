"""The summary as the console's table: what ``viewplan plan`` prints at its end.

`tasks.report` builds ``summary.json``; this module lays the same figures out for people,
one line each (the labels and the keys they show are listed in the README's console
contract).  Pure formatting: it reads the summary dict and nothing else.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["format_summary", "fmt_seconds"]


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



def format_summary(summary: dict) -> str:
    """The human table printed at the end of ``viewplan plan``."""
    lines = []
    add = lines.append
    add("")
    add("viewplan summary")
    add("-" * 60)
    add(f"{'part':34s} {Path(summary['part']).name}")
    add(f"{'faces':34s} {summary['faces']:,}")
    add(f"{'surface area':34s} {summary['area_mm2']:,.1f} mm^2")
    if summary.get("coverage_unit") == "samples":
        add(f"{'coverage unit':34s} surface samples, {summary['coverage_units']:,} "
            f"{summary['sample_spacing_mm']:.3g} mm apart ({summary['sample_curved_spacing_mm']:.3g} mm where the "
            "surface turns)")
    else:
        add(f"{'coverage unit':34s} faces by their centroids (the study's rule)")
    add(f"{'seed faces (candidate poses)':34s} {summary['seed_faces']:,}")
    add(f"{'valid viewpoints':34s} {summary['valid_viewpoints']:,}")
    for reason, n in summary.get("dropped", {}).items():
        add(f"{'  dropped: ' + reason:34s} {n:,}")
    add(f"{'measurable area':34s} {100 * summary['measurable_area_fraction']:.2f} %")
    if summary.get("topup_tilted"):
        add(f"{'  tilted top-up views':34s} {summary['topup_tilted']:,} (aimed off the normal, within the glance limit)")
    add(f"{'greedy selection':34s} {summary['greedy_count']:,} viewpoints "
        f"({100 * summary['greedy_reduction']:.2f} % reduction)")
    for item in summary.get("uncovered", []):
        add(f"{'  not covered':34s} {item['sentence']}")
    for h in summary.get("what_would_help", [])[:3]:
        add(f"{'  would help':34s} {h['sentence']}")
    if summary.get("reduced_elements"):
        add(f"{'coverage problem (reduced)':34s} {summary['reduced_elements']:,} elements, "
            f"{summary['reduced_nnz']:,} nonzeros (of {summary['measurable_pairs']:,} face pairs)")
    for key, label in (("selection_method", "selection used"), ("selected_count", "selected viewpoints"),
                       ("lower_bound", "lower bound (proven)"),
                       ("selection_missing_area_mm2", "unseen measurable area (mm^2)"),
                       ("tour_length_mm", "tour length"), ("detour_legs", "legs with a detour"),
                       ("masks", "masks")):
        if key in summary and summary[key] is not None:
            v = summary[key]
            v = f"{v:,.1f} mm" if key == "tour_length_mm" else f"{v:,}" if isinstance(v, int) else str(v)
            add(f"{label:34s} {v}")
    if summary.get("coverage_curve"):
        from tasks.curve import curve_table_lines

        add("coverage-cost curve (share of the measurable area; plan stops: this plan's stops that reach it)")
        for line in curve_table_lines(summary["coverage_curve"]):
            add("  " + line)
    robot = summary.get("robot")
    if robot:
        _format_robot(robot, add)
    for stage, why in summary.get("stepped_aside", {}).items():
        add(f"{'stepped aside: ' + stage:34s} {why}")
    report = summary.get("load_report", {})
    for w in report.get("warnings", []):
        add(f"{'warning':34s} {w}")
    add("time per stage")
    for stage, sec in summary.get("stage_seconds", {}).items():
        add(f"  {stage:32s} {fmt_seconds(sec)}")
    if "wall_seconds" in summary:
        add(f"{'wall time (incl. orchestration)':34s} {fmt_seconds(summary['wall_seconds'])}")
    add(f"{'run folder':34s} {summary['run_dir']}")
    add(f"{'recording':34s} {summary.get('recording')}")
    if summary.get("report"):
        add(f"{'report':34s} {summary['report']}")
    return "\n".join(lines)

