"""``viewplan audit`` and ``viewplan replay``: check a run folder, open its recording.

The audit is plain Python over `flows.audit_ops`, not a Prefect flow, on purpose: it
must read a run folder without writing into it (a flow run writes Prefect state)
and without a server (the ephemeral one costs 11-60 s here).  It is read-only
and takes about a second for the demo part.

    audit_run(run_dir) -> dict       every finding; ``ok`` is False on any mismatch
    format_audit(report) -> str      the report for people
    replay(run_dir) -> int           the Rerun viewer on ``recording.rrd``, or the command to run
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

from flows.audit_ops import (
    check_recording,
    compare_summaries,
    load_lineage,
    read_recording,
    summary_from_recording,
    verify_lineage,
)

__all__ = ["audit_run", "format_audit", "run_audit", "replay_command", "replay"]


def audit_run(run_dir: str | Path) -> dict:
    """Audit one run folder.

    Parameters
    ----------
    run_dir : a run folder (``<out>/<stem>-<sha12>``)

    Returns
    -------
    dict
        ``run_dir``, ``artifacts`` (per artifact: ok, problem; see
        `flows.audit_ops.verify_lineage`), ``recording_problems``,
        ``summary_problems``, ``problems`` (all, in words), ``from_recording``
        (figures rebuilt from the recording), ``ok``.

    Raises
    ------
    FileNotFoundError, ValueError
        Not a run folder (no readable ``lineage.json``).
    """
    root = Path(run_dir).expanduser().resolve()
    lineage = load_lineage(root)
    artifacts = verify_lineage(root)
    problems = [f"artifact {a['path']} ({a['task']}): {a['problem']}" for a in artifacts if not a["ok"]]

    part = root / "part.json"
    if part.is_file():
        sha = json.loads(part.read_text(encoding="utf-8")).get("sha256")
        if lineage.get("part_sha256") and sha != lineage["part_sha256"]:
            problems.append(f"part.json says sha256 {str(sha)[:12]}, lineage.json {lineage['part_sha256'][:12]}")
    else:
        problems.append("part.json is missing")

    recording_problems: list[str] = []
    from_recording: dict = {}
    try:
        index = read_recording(root / "recording.rrd")
    except (FileNotFoundError, ValueError) as exc:
        recording_problems.append(str(exc))
    else:
        recording_problems = check_recording(lineage, index)
        from_recording = summary_from_recording(index)
    summary_problems: list[str] = []
    summary_path = root / "summary.json"
    summary = json.loads(summary_path.read_text(encoding="utf-8")) if summary_path.is_file() else {}
    if summary and from_recording:
        summary_problems = compare_summaries(from_recording, summary)
    problems += [f"recording: {p}" for p in recording_problems] + [f"summary.json vs recording: {p}" for p in summary_problems]
    from tasks.segments import check_segments  # per-stage segments; imports Rerun

    segment_problems = check_segments(root, lineage)
    problems += [f"recording segment: {p}" for p in segment_problems]
    return {
        "run_dir": str(root),
        "artifacts": artifacts,
        "recording_problems": recording_problems,
        "segment_problems": segment_problems,
        "summary_problems": summary_problems,
        "problems": problems,
        "from_recording": from_recording,
        "from_summary": {k: summary[k] for k in SUMMARY_FIGURES if k in summary},
        "ok": not problems,
    }


#: the plan's figures the audit shows from ``summary.json`` (the selection, its proven bound and gap)
SUMMARY_FIGURES = ("selection_method", "selected_count", "lower_bound", "gap")

#: a selection stage's own bound and gap (its solver's), named so as not to read as the plan's
OWN_FIGURES = {"lower_bound": "own_lower_bound", "gap": "own_gap"}


def _fact_line(stage: str, facts: dict) -> str:
    shown = {OWN_FIGURES.get(k, k) if stage.startswith("select_") else k: v for k, v in facts.items()
             if not isinstance(v, dict) or len(v) <= 6}
    return f"  {stage + ':':<32s} " + ", ".join(f"{k}={v}" for k, v in shown.items()) if shown else ""


def _summary_lines(figures: dict) -> list[str]:
    """The plan's selection, lower bound and gap as ``summary.json`` has them."""
    if not figures:
        return []
    lines = ["", "from summary.json (the plan's figures):"]
    for key in SUMMARY_FIGURES:
        if key in figures:
            v = figures[key]
            text = "none" if v is None else f"{v:.4f}" if isinstance(v, float) else f"{v:,}" if isinstance(v, int) else str(v)
            lines.append(f"  {key:<32s} {text}")
    return lines


def format_audit(report: dict) -> str:
    """The audit for people: a line per artifact, the problems, the figures from the recording."""
    lines = [f"audit of {report['run_dir']}", ""]
    for a in report["artifacts"]:
        mark = "ok  " if a["ok"] else "FAIL"
        lines.append(f"  {mark} {a['task']:<18s} {a['hash'][:12]}  {a['path']}" + ("" if a["ok"] else f"  <- {a['problem']}"))
    rec = report["from_recording"]
    if rec:
        lines += ["", "from the recording:"]
        for key in ("faces", "samples", "seed_faces", "valid_viewpoints", "tour_stops", "masks"):
            if key in rec:
                lines.append(f"  {key:<32s} {rec[key]:,}")
        for reason, n in rec.get("dropped", {}).items():
            lines.append(f"  {'dropped: ' + reason:<32s} {n:,}")
        for method, n in rec.get("selected", {}).items():
            lines.append(f"  {'selected (' + method + ')':<32s} {n:,}")
        for stage, facts in rec.get("facts", {}).items():
            line = _fact_line(stage, facts)
            if line:
                lines.append(line)
    lines += _summary_lines(report.get("from_summary", {}))
    lines.append("")
    if report["ok"]:
        lines.append(f"OK: {len(report['artifacts'])} artifacts match their lineage and have their recording segment; "
                     "the recording covers every stage")
    else:
        lines.append(f"{len(report['problems'])} problem(s):")
        lines += [f"  - {p}" for p in report["problems"]]
    return "\n".join(lines)


def run_audit(run_dir: str | Path, *, as_json: bool = False) -> int:
    """``viewplan audit RUN_DIR``: print the audit; 0 when everything matches, 1 on any mismatch, 2 if not a run folder."""
    try:
        report = audit_run(run_dir)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=2) if as_json else format_audit(report))
    return 0 if report["ok"] else 1


def replay_command(run_dir: str | Path) -> list[str]:
    """The command that opens the run's recording in the Rerun viewer."""
    exe = Path(sys.executable).with_name("rerun")
    rerun = str(exe) if exe.is_file() else (shutil.which("rerun") or "rerun")
    return [rerun, str(Path(run_dir).expanduser().resolve() / "recording.rrd")]


def replay(run_dir: str | Path, *, wait: bool = False) -> int:
    """``viewplan replay RUN_DIR``: open the viewer, or print the command where no display exists.

    Returns 2 when the run folder has no recording.
    """
    cmd = replay_command(run_dir)
    if not Path(cmd[-1]).is_file():
        print(f"error: no recording: {cmd[-1]}", file=sys.stderr)
        return 2
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) and sys.platform.startswith("linux"):
        print("no display here; on a machine with one, run:")
        print("  " + shlex.join(cmd))
        return 0
    proc = subprocess.Popen(cmd, start_new_session=not wait)
    return int(proc.wait()) if wait else 0
