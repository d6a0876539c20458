"""Benchmark section: the coverage-cost curve of real parts with the defaults, and the report's size and time.

    python -m bench.curve [--out DIR] [--parts bunny,ctc03_step,gears]

Each part is planned with the default settings a user gets (`viewplan plan PART`, no options,
in a child process: `bench.pipeline`); the curve is read back from its ``summary.json``, the
report's size from ``report.html``, and the time to write the report is measured by writing
it again from the run folder (`tasks.report_html.rewrite_report`: the first call in this
process pays its imports, the second is the report alone).  Wall-clock times depend on the
machine and its load: the machine is printed with them.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
from pathlib import Path

from tasks.curve import curve_table_lines

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "parts"
PARTS = {
    "bunny": SHARED / "bunny_45k.ply",
    "ctc03_step": SHARED / "step" / "nist_ctc_03_asme1_rc.stp",
    "gears": SHARED / "gears_7body.stl",
}


def _machine() -> str:
    try:
        model = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                     if line.startswith("model name"))
    except (OSError, StopIteration):
        model = platform.processor() or "unknown CPU"
    try:
        load = Path("/proc/loadavg").read_text().split()[:3]
    except OSError:
        load = ["?"] * 3
    return f"{model}; load average {' '.join(load)} (a shared machine: other plans ran beside these)"


def measure_part(name: str, part: Path, out: Path) -> dict:
    """One default plan of ``part``: its curve rows, plan figures, and the report's size and write times."""
    from bench.pipeline import run_pipeline
    from tasks.report_html import rewrite_report
    from viewplan.config import PlanConfig

    res = run_pipeline("plan", part, PlanConfig(), out)
    row: dict = {"part": name, "exit": res.exit_code, "wall_s": res.wall_s, "error": res.error}
    if res.exit_code != 0 or res.run_dir is None:
        return row
    s = res.summary
    report = res.run_dir / "report.html"
    _, first = rewrite_report(res.run_dir)
    _, second = rewrite_report(res.run_dir)
    row.update({"selected": s.get("selected_count"), "lower_bound": s.get("lower_bound"),
                "unmeasured_pct": 100.0 * float(s.get("uncovered_area_fraction", 0.0)),
                "curve": s.get("coverage_curve", []), "curve_s": s.get("stage_seconds", {}).get("coverage_curve"),
                "views_s": s.get("stage_seconds", {}).get("stop_views"),
                "report_mb": report.stat().st_size / 1e6, "report_first_s": first, "report_s": second,
                "masks": s.get("masks")})
    return row


def format_rows(rows: list[dict]) -> str:
    lines = []
    for r in rows:
        if r.get("exit") != 0:
            lines.append(f"{r['part']}: failed ({r.get('error')})")
            continue
        lines.append(f"{r['part']}: plan {r['wall_s']:.0f} s wall, {r['selected']} viewpoints (bound {r['lower_bound']}), "
                     f"{r['unmeasured_pct']:.2f} % of the surface measured by no candidate; curve stage "
                     f"{r['curve_s']:.2f} s, stop views {r['views_s']:.2f} s")
        lines += ["  " + line for line in curve_table_lines(r["curve"])]
        lines.append(f"  report.html {r['report_mb']:.2f} MB for {r['masks']} stops; written in {r['report_s']:.2f} s "
                     f"({r['report_first_s']:.2f} s with the imports of a fresh process)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.curve", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=None)
    ap.add_argument("--parts", default=",".join(PARTS))
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="viewplan-bench-curve-"))
    print(f"== Coverage-cost curve and report, default settings ==\n{_machine()}", flush=True)
    rows = []
    for name in args.parts.split(","):
        part = PARTS[name]
        if not part.is_file():
            print(f"{name}: {part} not found (needs ../shared/parts): skipped", flush=True)
            continue
        rows.append(measure_part(name, part, out))
        print(format_rows(rows[-1:]), flush=True)
    print(_machine())
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
