"""Benchmark section: how true the progress lines' ETAs are, on the bunny and CTC-01 from STEP.

    python -m bench.progress [--out DIR] [--parts bunny,ctc01_step]

Each part is planned with the default settings a user gets (`viewplan plan PART`, no options,
in a child process: `bench.pipeline`, into a fresh output folder so that nothing is read from
a cache).  Every progress line keeps its records in the run folder (`tasks.progress.RECORD_NAME`:
time, done, total and ETA as shown); for each line this reads the first record at or after a
tenth of the line's run and sets the ETA it showed against the time the line actually ran on
from there: the ratio, and whether it is within 2x (0.5 .. 2).  A stage whose own time is
`LONG_S` or more with no progress line is listed as such.  Wall-clock times depend on the
machine and its load: the machine and its load average are printed with them.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from bench.curve import _machine

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "parts"
PARTS = {
    "bunny": SHARED / "bunny_45k.ply",
    "ctc01_step": SHARED / "step" / "nist_ctc_01_asme1_rd.stp",
}

#: a stage taking this many seconds or more (its own time) is a long one: it should have a progress line
LONG_S = 3.0

#: the pipeline stage each progress line (by its ``stage``) reports on, where the names differ
LINE_STAGE = {
    "visibility_chunks": "visibility_chunk", "top_up_visibility_chunks": "visibility_chunk",
    "arm_alternatives_visibility_chunks": "visibility_chunk", "masks": "mask_chunk", "annealing": "select_annealing",
}

__all__ = ["LONG_S", "eta_at_tenth", "lines_of", "measure_part", "format_rows", "main"]


def eta_at_tenth(records: list[dict]) -> dict:
    """One progress line's ETA at a tenth of its run against what the line actually took from there.

    Parameters
    ----------
    records : the line's records in the order written (`tasks.progress.read_records`), the last one final

    Returns
    -------
    dict
        ``line_s`` (s, the line's whole run), ``at_s`` (s, the first record at or after a tenth of
        it), ``eta_s`` (s, the ETA shown then, None: "ETA ?"), ``left_s`` (s, the time the line
        actually ran on after it), ``ratio`` (``eta_s / left_s``, None if either is missing),
        ``within_2x`` (True, False, or None where the line ended before a second record).
    """
    total_s = float(records[-1]["t_s"])
    at = next(r for r in records if float(r["t_s"]) >= 0.1 * total_s)
    left = total_s - float(at["t_s"])
    eta = at.get("eta_s")
    if at is records[-1] or left <= 0:
        ratio, within = None, None
    elif eta is None or eta <= 0:
        ratio, within = None, False
    else:
        ratio = float(eta) / left
        within = 0.5 <= ratio <= 2.0
    return {"what": records[-1]["what"], "unit": records[-1].get("unit", ""), "stage": records[-1]["stage"],
            "line_s": total_s, "at_s": float(at["t_s"]), "eta_s": eta, "left_s": left, "ratio": ratio,
            "within_2x": within, "done_at": int(at["done"]), "total_at": int(at["total"]),
            "total": int(records[-1]["total"])}


def lines_of(records: list[dict]) -> list[list[dict]]:
    """The records grouped by progress line (``id``), in the order the lines began; lines never closed are left out."""
    by_id: dict[str, list[dict]] = {}
    for r in records:
        by_id.setdefault(r["id"], []).append(r)
    return [recs for recs in by_id.values() if recs[-1].get("final")]


def measure_part(name: str, part: Path, out: Path) -> dict:
    """One default plan of ``part`` into ``out``; its progress lines' ETAs at a tenth and its long stages."""
    from bench.pipeline import run_pipeline
    from tasks.progress import read_records
    from viewplan.config import PlanConfig

    res = run_pipeline("plan", part, PlanConfig(), out)
    row: dict = {"part": name, "exit": res.exit_code, "wall_s": res.wall_s, "error": res.error}
    if res.run_dir is None:
        return row
    seconds = dict(res.summary.get("stage_seconds") or {})
    lines = [eta_at_tenth(recs) for recs in lines_of(read_records(res.run_dir))]
    for line in lines:
        line["stage_s"] = seconds.get(LINE_STAGE.get(line["stage"], line["stage"]))
    shown = {LINE_STAGE.get(line["stage"], line["stage"]) for line in lines}
    row.update({"lines": lines, "stage_seconds": seconds,
                "without_line": {k: v for k, v in seconds.items() if v >= LONG_S and k not in shown}})
    return row


def _fmt(v: float | None, spec: str = ".1f") -> str:
    return "?" if v is None else format(v, spec)


def format_rows(rows: list[dict]) -> str:
    """The section's table: per part, one row per progress line, then the long stages without one."""
    out = [f"{'part':<11s} {'progress line':<26s} {'unit':<11s} {'stage s':>8s} {'line s':>7s} {'at s':>6s} "
           f"{'ETA s':>7s} {'left s':>7s} {'ratio':>6s}  within 2x"]
    for r in rows:
        if r.get("exit") != 0:
            out.append(f"{r['part']:<11s} plan failed ({r.get('error')})")
        for line in r.get("lines", []):
            verdict = {True: "yes", False: "NO", None: "n/a (ended before a second record)"}[line["within_2x"]]
            out.append(f"{r['part']:<11s} {line['what'][:26]:<26s} {line['unit'][:11]:<11s} {_fmt(line['stage_s']):>8s} "
                       f"{line['line_s']:7.1f} {line['at_s']:6.1f} {_fmt(line['eta_s']):>7s} {line['left_s']:7.1f} "
                       f"{_fmt(line['ratio'], '.2f'):>6s}  {verdict}")
        for stage, s in sorted(r.get("without_line", {}).items(), key=lambda kv: -kv[1]):
            out.append(f"{r['part']:<11s} {stage:<26s} {'-':<11s} {s:8.1f} {'no progress line':>40s}")
        if r.get("exit") == 0:
            long_lines = [x for x in r["lines"] if x["line_s"] >= LONG_S]
            ok = sum(1 for x in long_lines if x["within_2x"])
            out.append(f"{r['part']:<11s} plan {r['wall_s']:.0f} s wall; {ok} of {len(long_lines)} lines of "
                       f"{LONG_S:g} s or more within 2x at a tenth; {len(r['without_line'])} long stages without a line")
    return "\n".join(out)


def run_section(out: Path, parts: list[str] | None = None) -> list[dict]:
    """Plan each part, print the table with the machine and its load; the rows."""
    rows = []
    for name in parts or list(PARTS):
        path = PARTS[name]
        if not path.is_file():
            rows.append({"part": name, "exit": 2, "error": f"{path} not found (the benchmark needs ../shared/parts)"})
            continue
        rows.append(measure_part(name, path, out / name))
    print("== Progress: each line's ETA at a tenth of its run against its actual time (default settings) ==")
    print(f"machine: {_machine()}")
    print(format_rows(rows), flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.progress", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=None, help="output folder (default: a temporary folder)")
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated: {', '.join(PARTS)}")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    names = [p for p in args.parts.split(",") if p]
    unknown = set(names) - set(PARTS)
    if unknown:
        ap.error(f"unknown parts {sorted(unknown)}; choose from {', '.join(PARTS)}")
    rows = run_section(Path(args.out or tempfile.mkdtemp(prefix="viewplan-bench-progress-")), names)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=str))
    return 0 if all(r.get("exit") == 0 for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
