"""Benchmark section: the coverage-cost curve of real parts with the defaults, and the report's size and time.

    python -m bench.curve [--out DIR] [--parts bunny,ctc03_step,gears] [--run-dir DIR ...]

Each part is planned with the default settings a user gets (`viewplan plan PART`, no options,
in a child process: `bench.pipeline`); the curve is read back from its ``summary.json``, the
report's size from ``report.html``, and the time to write the report is measured by writing
it again from the run folder (`tasks.report_html.rewrite_report`: the first call in this
process pays its imports, the second is the report alone).  Then the report is opened in a
real browser (Debian's headless Chromium through Playwright, as the report's test does): the
time from navigation to the page's ``load`` event (what a reader waits for before the page is
whole) and to every image decoded with the collapsed sections opened, and the number of console
errors.  ``--run-dir`` measures finished run folders instead of planning.  Wall-clock times
depend on the machine and its load: the machine is printed with them.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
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


CHROMIUM = Path("/usr/bin/chromium")


def browse_report(report: Path, chromium: Path) -> dict:
    """Open ``report`` in headless ``chromium``, its collapsed sections opened and every image decoded.

    Returns ``load_s`` (navigation to the ``load`` event), ``images_s`` (to every image decoded),
    ``decoded`` (per image: it decoded to a non-empty picture), ``errors`` (console and page
    errors) and ``figures`` (each ``[data-key]`` element's key, value and text).
    """
    from playwright.sync_api import sync_playwright

    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(chromium), args=["--no-sandbox", "--disable-gpu"])
        page = browser.new_page()
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        t0 = time.perf_counter()
        page.goto(Path(report).resolve().as_uri(), wait_until="load", timeout=300_000)
        load_s = time.perf_counter() - t0
        decoded = page.evaluate("""async () => {
            document.querySelectorAll('details').forEach(d => d.open = true);
            return Promise.all([...document.images].map(i => { i.loading = 'eager';
                return i.decode().then(() => i.naturalWidth > 0 && i.naturalHeight > 0, () => false); }));
        }""")
        images_s = time.perf_counter() - t0
        figures = page.evaluate("""() => [...document.querySelectorAll('[data-key]')]
            .map(e => [e.dataset.key, e.dataset.value, e.textContent])""")
        browser.close()
    return {"load_s": load_s, "images_s": images_s, "decoded": decoded, "errors": errors, "figures": figures}


def open_in_browser(report: Path) -> dict:
    """`browse_report` in Debian's Chromium, summed up: ``load_s``, ``images_s``, ``images``,
    ``bad_images``, ``errors`` (a count); ``{"skipped": reason}`` without Playwright or the browser."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return {"skipped": "playwright (the test extra) is not installed"}
    if not CHROMIUM.exists():
        return {"skipped": f"{CHROMIUM} is missing (apt-get install chromium)"}
    b = browse_report(report, CHROMIUM)
    return {"load_s": b["load_s"], "images_s": b["images_s"], "images": len(b["decoded"]),
            "bad_images": b["decoded"].count(False), "errors": len(b["errors"])}


def measure_run(name: str, run_dir: Path, wall_s: float | None = None) -> dict:
    """The curve rows, plan figures, the report's size, write and open times of a finished run folder."""
    from tasks.report_html import rewrite_report

    s = json.loads((run_dir / "summary.json").read_text())
    report = run_dir / "report.html"
    _, first = rewrite_report(run_dir)
    _, second = rewrite_report(run_dir)
    return {"part": name, "exit": 0, "wall_s": wall_s, "selected": s.get("selected_count"),
            "lower_bound": s.get("lower_bound"), "unmeasured_pct": 100.0 * float(s.get("uncovered_area_fraction", 0.0)),
            "curve": s.get("coverage_curve", []), "curve_s": s.get("stage_seconds", {}).get("coverage_curve"),
            "views_s": s.get("stage_seconds", {}).get("stop_views"),
            "report_mb": report.stat().st_size / 1e6, "report_first_s": first, "report_s": second,
            "masks": s.get("masks"), "browser": open_in_browser(report)}


def measure_part(name: str, part: Path, out: Path) -> dict:
    """One default plan of ``part``: its curve rows, plan figures, and the report's size and write times."""
    from bench.pipeline import run_pipeline
    from viewplan.config import PlanConfig

    res = run_pipeline("plan", part, PlanConfig(), out)
    if res.exit_code != 0 or res.run_dir is None:
        return {"part": name, "exit": res.exit_code, "wall_s": res.wall_s, "error": res.error}
    return measure_run(name, res.run_dir, res.wall_s)


def format_rows(rows: list[dict]) -> str:
    lines = []
    for r in rows:
        if r.get("exit") != 0:
            lines.append(f"{r['part']}: failed ({r.get('error')})")
            continue
        wall = f"plan {r['wall_s']:.0f} s wall" if r.get("wall_s") is not None else "a finished run folder"
        lines.append(f"{r['part']}: {wall}, {r['selected']} viewpoints (bound {r['lower_bound']}), "
                     f"{r['unmeasured_pct']:.2f} % of the surface measured by no candidate; curve stage "
                     f"{r['curve_s']:.2f} s, stop views {r['views_s']:.2f} s")
        lines += ["  " + line for line in curve_table_lines(r["curve"])]
        lines.append(f"  report.html {r['report_mb']:.2f} MB for {r['masks']} stops; written in {r['report_s']:.2f} s "
                     f"({r['report_first_s']:.2f} s with the imports of a fresh process)")
        b = r.get("browser") or {}
        if "skipped" in b:
            lines.append(f"  opened in a browser: skipped ({b['skipped']})")
        elif b:
            lines.append(f"  opened in headless Chromium: loaded in {b['load_s']:.2f} s, its {b['images']} images "
                         f"decoded in {b['images_s']:.2f} s ({b['bad_images']} undecodable), {b['errors']} console errors")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.curve", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=None)
    ap.add_argument("--parts", default=",".join(PARTS))
    ap.add_argument("--json", default=None)
    ap.add_argument("--run-dir", action="append", default=[], help="a finished run folder to measure instead of planning")
    args = ap.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="viewplan-bench-curve-"))
    print(f"== Coverage-cost curve and report, default settings ==\n{_machine()}", flush=True)
    rows = []
    for run_dir in map(Path, args.run_dir):
        rows.append(measure_run(run_dir.name, run_dir))
        print(format_rows(rows[-1:]), flush=True)
    for name in ([] if args.run_dir else args.parts.split(",")):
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
