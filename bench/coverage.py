"""Benchmark: coverage on surface samples, and views from more than the normal.

    python -m bench.coverage [--parts DIR] [--out DIR] [--only convergence,invariance,seeds,tilt] [--json FILE]
    python -m bench.run --only scale          (runs these tables after the part table)

Three tables, every run one ``viewplan plan`` in a child process (`bench.pipeline`) with the
default settings a user gets except the one setting a row names:

- **convergence**: the bunny at the default sample spacing, half of it and a quarter of it
  (``coverage.sample_spacing_mm``; the curved spacing follows at ``coverage.curved_ratio``):
  samples, count, bound, measured area, time.  Target: the default within 3 % of the count at
  half the spacing.
- **invariance**: the same surface at two tessellations: the bunny as read vs refined to
  ``mesh.max_edge_mm = 0.85``, the turbine blade at 40k vs 199k faces, NIST CTC-01 from STEP at
  the default chord tolerance vs 4x finer (``mesh.step_linear_tol_mm`` 0.05 -> 0.0125).
  Targets: best counts within 2 %, the finer at most 1.3x the coarser's time.
- **seeds**: the turbine blade's two tessellations at seeds 0-4 (``seed``): the count per seed
  and its mean on each, since at about 18 viewpoints one viewpoint is 5 % and a single seed's
  pair cannot show a 2 % difference either way.
- **tilt**: the bunny, the gear set, the feature-type part and CTC-03 with the default
  tilted top-up (``sampling.tilt_deg = 50``) and without (``tilt_deg = 0``): count, time,
  area left unmeasured and the tilted candidates kept.  Target: on the gears and the
  feature-type part the unmeasured area at most half of the faces rule's (46.3 %
  and 18.4 %), without raising the bunny's count.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from bench.pipeline import benchmark_server, run_pipeline

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PARTS = ROOT.parent / "shared" / "parts"
#: unmeasured area with the study's faces rule (coverage.unit = "faces"), %
FACES_RULE_UNMEASURED_PCT = {"gears_7body.stl": 46.3, "featuretype_inch.stl": 18.4}
TILT_PARTS = (("bunny_45k.ply", ()), ("gears_7body.stl", ()), ("featuretype_inch.stl", ("--units", "in")),
              ("step/nist_ctc_03_asme1_rc.stp", ()))

HEADER = (f"{'run':34s} {'samples':>9s} {'cand.':>7s} {'valid':>7s} {'sel.':>5s} {'bound':>5s} {'gap %':>6s} "
          f"{'meas. %':>8s} {'tilted':>6s} {'time s':>7s} {'peak MB':>8s}")

__all__ = ["convergence", "invariance", "seeds", "tilt", "main"]
#: seeds of the ``seeds`` table
SEEDS = (0, 1, 2, 3, 4)


def _row(label: str, run) -> str:
    if run.exit_code != 0:
        return f"{label:34s} failed: {run.error}"
    s = run.summary
    bound, count = s.get("lower_bound"), s.get("selected_count", 0)
    gap = "-" if not bound or not count else f"{100 * (count - bound) / count:.1f}"
    return (f"{label:34s} {s.get('coverage_units', 0):>9,} {s['candidates']:>7,} {s['valid_viewpoints']:>7,} "
            f"{count:>5} {bound if bound else '-':>5} {gap:>6} {100 * s['measurable_area_fraction']:>8.3f} "
            f"{s.get('topup_tilted', 0):>6} {run.wall_s:>7.1f} {run.peak_mb:>8.0f}")


def _print_header(title: str) -> None:
    print()
    print(f"== {title} ==")
    print(HEADER)
    print("-" * len(HEADER), flush=True)


def _plan(path: Path, config, out: Path, extra: tuple[str, ...] = ()):
    return run_pipeline("plan", path, config, out, extra_args=extra)


def convergence(parts_dir: Path, out: Path) -> dict:
    """The bunny at the default spacing, half and a quarter of it."""
    from viewplan.config import PlanConfig

    base = PlanConfig()
    spacing = base.sample_spacing_mm()
    _print_header(f"Convergence: the bunny, default settings, sample spacing {spacing:.3f} mm and finer")
    res = {}
    for label, factor in (("default", 1.0), ("half", 0.5), ("quarter", 0.25)):
        cfg = base.updated(coverage={"sample_spacing_mm": spacing * factor})
        run = _plan(parts_dir / "bunny_45k.ply", cfg, out / "convergence")
        res[label] = run
        print(_row(f"bunny, spacing {spacing * factor:.3f} mm ({label})", run), flush=True)
    a, b = res["default"], res["half"]
    if a.exit_code == 0 and b.exit_code == 0:
        ca, cb = a.summary["selected_count"], b.summary["selected_count"]
        print(f"default vs half the spacing: {ca} vs {cb} ({100 * (ca - cb) / cb:+.1f} %, target within 3 %)")
    return {k: {"wall_s": v.wall_s, "peak_mb": v.peak_mb, "summary": v.summary} for k, v in res.items()}


def invariance(parts_dir: Path, out: Path) -> dict:
    """The same surface at two tessellations, default settings."""
    from viewplan.config import PlanConfig

    base = PlanConfig()
    pairs = [
        ("bunny as read", parts_dir / "bunny_45k.ply", base),
        ("bunny max_edge_mm 0.85", parts_dir / "bunny_45k.ply", base.updated(mesh={"max_edge_mm": 0.85})),
        ("turbineblade_40k", parts_dir / "turbineblade_40k.ply", base),
        ("turbineblade_199k", parts_dir / "turbineblade_199k.ply", base),
        ("CTC-01 STEP, chord 0.05 mm", parts_dir / "step" / "nist_ctc_01_asme1_rd.stp", base),
        ("CTC-01 STEP, chord 0.0125 mm", parts_dir / "step" / "nist_ctc_01_asme1_rd.stp",
         base.updated(mesh={"step_linear_tol_mm": 0.0125})),
    ]
    _print_header("Invariance: the same surface at two tessellations, default settings")
    res = {}
    for label, path, cfg in pairs:
        if not path.is_file():
            print(f"{label:34s} missing: {path}")
            continue
        run = _plan(path, cfg, out / "invariance")
        res[label] = run
        print(_row(f"{label} ({run.summary.get('faces', 0):,} f)", run), flush=True)
    for i in range(0, len(pairs), 2):
        a, b = pairs[i][0], pairs[i + 1][0]
        ra, rb = res.get(a), res.get(b)
        if ra is not None and rb is not None and ra.exit_code == 0 and rb.exit_code == 0:
            ca, cb = ra.summary["selected_count"], rb.summary["selected_count"]
            print(f"{b} / {a}: selected {cb} vs {ca} ({100 * (cb - ca) / ca:+.1f} %, target within 2 %), "
                  f"time x{rb.wall_s / ra.wall_s:.2f} (target <= 1.3)")
    return {k: {"wall_s": v.wall_s, "peak_mb": v.peak_mb, "summary": v.summary} for k, v in res.items()}


def seeds(parts_dir: Path, out: Path) -> dict:
    """The turbine blade at 40k and 199k faces, default settings at each seed of `SEEDS`."""
    from viewplan.config import PlanConfig

    print()
    print("== Seeds: the turbine blade's two tessellations, default settings, seeds "
          f"{SEEDS[0]}-{SEEDS[-1]} ==")
    head = f"{'mesh':24s} {'cand. (seed 0)':>14s}  " + " ".join(f"{'s' + str(k):>4s}" for k in SEEDS)
    print(f"{head} {'mean':>6s} {'bounds':>20s} {'mean time s':>11s}")
    print("-" * (len(head) + 40), flush=True)
    res: dict = {}
    for name in ("turbineblade_40k.ply", "turbineblade_199k.ply"):
        path = parts_dir / name
        if not path.is_file():
            print(f"{name:24s} missing: {path}")
            continue
        runs = [_plan(path, PlanConfig().updated(seed=k), out / "seeds") for k in SEEDS]
        if any(r.exit_code != 0 for r in runs):
            print(f"{name:24s} failed: {next(r.error for r in runs if r.exit_code != 0)}")
            continue
        counts = [r.summary["selected_count"] for r in runs]
        bounds = " ".join(str(r.summary.get("lower_bound") or "-") for r in runs)
        mean_s = sum(r.wall_s for r in runs) / len(runs)
        res[name] = {"counts": counts, "mean": sum(counts) / len(counts), "mean_wall_s": mean_s,
                     "candidates": runs[0].summary["candidates"]}
        print(f"{name:24s} {runs[0].summary['candidates']:>14,}  " + " ".join(f"{c:>4}" for c in counts)
              + f" {res[name]['mean']:>6.1f} {bounds:>20s} {mean_s:>11.1f}", flush=True)
    a, b = res.get("turbineblade_40k.ply"), res.get("turbineblade_199k.ply")
    if a and b:
        print(f"199k / 40k: mean selected {b['mean']:.1f} vs {a['mean']:.1f} "
              f"({100 * (b['mean'] - a['mean']) / a['mean']:+.1f} %), seed {SEEDS[0]} {b['counts'][0]} vs "
              f"{a['counts'][0]} ({100 * (b['counts'][0] - a['counts'][0]) / a['counts'][0]:+.1f} %; target within 2 %), "
              f"mean time x{b['mean_wall_s'] / a['mean_wall_s']:.2f} (target <= 1.3)")
    return res


def tilt(parts_dir: Path, out: Path) -> dict:
    """Each tilt part with the default tilted top-up and without it."""
    from viewplan.config import PlanConfig

    base = PlanConfig()
    _print_header(f"Views from more than the normal: tilt_deg = {base.sampling.tilt_deg:g} (default) vs 0")
    res = {}
    for name, extra in TILT_PARTS:
        path = parts_dir / name
        if not path.is_file():
            print(f"{name:34s} missing")
            continue
        for label, cfg in (("tilt", base), ("no tilt", base.updated(sampling={"tilt_deg": 0.0}))):
            # a folder each: neither row's time includes stages the other computed
            run = _plan(path, cfg, out / label.replace(" ", "-"), extra)
            res[f"{name} {label}"] = run
            print(_row(f"{Path(name).name} {label}", run), flush=True)
        a, b = res.get(f"{name} tilt"), res.get(f"{name} no tilt")
        if a is not None and b is not None and a.exit_code == 0 and b.exit_code == 0:
            ua = 100 * (1 - a.summary["measurable_area_fraction"])
            ub = 100 * (1 - b.summary["measurable_area_fraction"])
            ref = FACES_RULE_UNMEASURED_PCT.get(Path(name).name)
            target = f"; faces rule before: {ref} %, target <= {ref / 2:.1f} %" if ref else ""
            print(f"{Path(name).name}: unmeasured {ua:.2f} % with tilt, {ub:.2f} % without{target}; "
                  f"selected {a.summary['selected_count']} vs {b.summary['selected_count']}", flush=True)
    return {k: {"wall_s": v.wall_s, "peak_mb": v.peak_mb, "summary": v.summary} for k, v in res.items()}


SECTIONS = {"convergence": convergence, "invariance": invariance, "seeds": seeds, "tilt": tilt}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.coverage", description=__doc__.split("\n\n")[0])
    ap.add_argument("--parts", default=str(DEFAULT_PARTS))
    ap.add_argument("--out", default=None)
    ap.add_argument("--only", default=",".join(SECTIONS))
    ap.add_argument("--json", help="write the summaries to this file")
    args = ap.parse_args(argv)
    parts_dir = Path(args.parts)
    if not parts_dir.is_dir():
        print(f"parts folder not found: {parts_dir} (the benchmark needs ../shared/parts)", file=sys.stderr)
        return 2
    out = Path(args.out or tempfile.mkdtemp(prefix="viewplan-bench-coverage-")).resolve()
    print(f"benchmark runs in {out}", flush=True)
    server = benchmark_server(out)
    try:
        results = {name: SECTIONS[name](parts_dir, out) for name in args.only.split(",") if name}
    finally:
        server.stop()
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
