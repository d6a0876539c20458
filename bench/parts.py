"""Benchmark: plan every reference part in ``../shared/parts`` and say why faces stay uncovered.

    python -m bench.parts [--parts DIR] [--only NAME,NAME] [--no-refine] [--out DIR] [--json FILE]

Each part is one run of the pipeline (`bench.pipeline.run_pipeline`: ``viewplan plan`` in
its own child process, so its peak resident memory, VmHWM, is that part's alone) with the
default configuration, meshes as read (``mesh.max_edge_mm = "off"``), Method 1 feeding a
light ordering (`bench.generation.LIGHT_ORDERING`: those stages are timed in the ordering
section); the figures and the diagnosis come from its ``summary.json``.  Units follow
``../shared/parts/README.md``: the 69k bunny is in decimetres (x100 to mm, which
``--units`` has no word for, so the bench writes a scaled copy into its output folder and
plans that), the inch block and the cast part (README: "unknown (inches?)") are planned
with ``--units in``, the open bunny in metres is first refused (the message is printed)
and then planned with ``--repair``.  A second table plans one NIST part with and without
``mesh.max_edge_mm`` refinement (``"auto"``, derived from the camera).
Times are wall-clock on this machine, compiled kernels cached by a warm-up plan first.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from bench.generation import generation_config, warm_up
from bench.pipeline import run_pipeline

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PARTS = ROOT.parent / "shared" / "parts"

#: file -> how to read it (units of ``--units``, or an explicit scale to mm) and a note
PARTS: dict[str, dict] = {
    "bunny_45k.ply": {"units": "mm"},
    "bunny_closed_69k.obj": {"scale": 100.0, "note": "x100 to mm (decimetres)"},
    "bunny_open.ply": {"units": "m", "open": True, "note": "open: refused, then --repair"},
    "nist_ctc01_plate.stl": {"units": "mm"},
    "nist_ctc03_bracket.stl": {"units": "mm"},
    "nist_ctc05_flange.stl": {"units": "mm"},
    "nist_ftc06_block.stl": {"units": "mm"},
    "nist_ftc08_frame_286k.ply": {"units": "mm", "note": "scale test: <= 10 min, <= 8 GB"},
    "turbineblade_40k.ply": {"units": "mm"},
    "turbineblade_199k.ply": {"units": "mm"},
    "cast_idgh.stl": {"units": "in", "note": "units unknown, read as inches"},
    "gears_7body.stl": {"units": "mm", "note": "7 bodies"},
    "featuretype_inch.stl": {"units": "in"},
}
#: the NIST part whose refinement is compared
REFINE_PART = "nist_ftc06_block.stl"


def _input_file(path: Path, spec: dict, out_dir: Path) -> Path:
    """The file to plan: the part itself, or a copy scaled to mm (for a unit ``--units`` cannot name)."""
    if "scale" not in spec:
        return path
    import trimesh

    scaled = out_dir / "inputs" / f"{path.stem}_x{spec['scale']:g}.stl"
    if not scaled.is_file():
        raw = trimesh.load(str(path), force="mesh", process=False)
        scaled.parent.mkdir(parents=True, exist_ok=True)
        trimesh.Trimesh(np.asarray(raw.vertices) * spec["scale"], raw.faces, process=False).export(scaled)
    return scaled


def plan_part_row(path: Path, spec: dict, out_dir: Path, *, repair: bool = False, refine: bool = False, seed: int = 0) -> dict:
    """Plan one part through the pipeline; returns its row of figures."""
    config = generation_config("axial", seed).updated(mesh={"max_edge_mm": "auto" if refine else "off"})
    args = ("--units", spec.get("units", "mm")) if "scale" not in spec else ()
    args += ("--repair",) if repair else ()
    run = run_pipeline("plan", _input_file(path, spec, out_dir), config, out_dir, extra_args=args)
    row: dict = {"part": path.name, "refined": refine, "repaired": repair, "peak_mb": run.peak_mb, "total_s": run.wall_s}
    if run.error:  # exit 2: the part was refused (bad input); otherwise the planner crashed
        return {**row, "error": run.error} if run.exit_code == 2 else {**row, "crash": [run.error]}
    s = run.summary
    st = s.get("stage_seconds", {})
    row.update({
        "max_edge_mm": config.resolved_max_edge_mm() if refine else None,
        "warnings": (s.get("load_report") or {}).get("warnings", []),
        "bodies": (s.get("load_report") or {}).get("bodies"),
        "faces": int(s["faces"]),
        "candidates": int(s["seed_faces"]),
        "valid": int(s["valid_viewpoints"]),
        "measurable_area_pct": 100.0 * float(s["measurable_area_fraction"]),
        "greedy_count": int(s["greedy_count"]),
        "uncovered": s.get("uncovered", []),
        "what_would_help": s.get("what_would_help", []),
        "seconds": {"load": st.get("part", 0.0), "diagnosis": st.get("diagnosis", 0.0)},
    })
    return row


def _top_reason(row: dict) -> str:
    if not row.get("uncovered"):
        return "-"
    top = row["uncovered"][0]
    return f"{top['slug']} {top['area_pct']:.2f} %"


def format_parts_table(rows: list[dict]) -> str:
    """One line per part: faces, candidates, measurable area, Method 1, time, memory, top reason."""
    head = (f"{'part':28s} {'read as':9s} {'faces':>8s} {'cand.':>7s} {'valid':>7s} {'meas. %':>8s} "
            f"{'M1':>5s} {'time s':>7s} {'peak MB':>8s}  top uncovered reason")
    out = [head, "-" * len(head)]
    for r in rows:
        spec = PARTS.get(r["part"], {})
        read_as = f"x{spec['scale']:g}" if "scale" in spec else spec.get("units", "mm")
        if r.get("repaired"):
            read_as += "+rep"
        if "crash" in r:
            out.append(f"{r['part']:28s} {read_as:9s} CRASHED: {r['crash'][0]}")
            continue
        if "error" in r:
            out.append(f"{r['part']:28s} {read_as:9s} refused: {r['error']}")
            continue
        out.append(
            f"{r['part']:28s} {read_as:9s} {r['faces']:>8,} {r['candidates']:>7,} {r['valid']:>7,} "
            f"{r['measurable_area_pct']:>8.2f} {r['greedy_count']:>5,} {r['total_s']:>7.1f} {r['peak_mb']:>8.0f}  "
            f"{_top_reason(r)}"
        )
    return "\n".join(out)


def format_refine_table(plain: dict, refined: dict) -> str:
    """One NIST part with and without refinement."""
    head = f"{REFINE_PART + ' refinement':40s} {'as read':>12s} {'refined':>12s}"
    out = [head, "-" * len(head)]
    if any("crash" in r or "error" in r for r in (plain, refined)):
        return "\n".join(out + [f"failed: {plain.get('crash') or plain.get('error')} / {refined.get('crash') or refined.get('error')}"])
    rows = [
        ("mesh.max_edge_mm", lambda r: "-" if r["max_edge_mm"] is None else f"{r['max_edge_mm']:.2f}"),
        ("faces", lambda r: f"{r['faces']:,}"),
        ("candidates (seed faces)", lambda r: f"{r['candidates']:,}"),
        ("valid viewpoints", lambda r: f"{r['valid']:,}"),
        ("measurable area %", lambda r: f"{r['measurable_area_pct']:.2f}"),
        ("Method 1 viewpoints", lambda r: f"{r['greedy_count']:,}"),
        ("load (incl. refinement) s", lambda r: f"{r['seconds']['load']:.1f}"),
        ("time s (all stages)", lambda r: f"{r['total_s']:.1f}"),
        ("peak memory MB", lambda r: f"{r['peak_mb']:.0f}"),
        ("top uncovered reason", _top_reason),
    ]
    for label, fmt in rows:
        out.append(f"{label:40s} {fmt(plain):>12s} {fmt(refined):>12s}")
    return "\n".join(out)


def _details(rows: list[dict]) -> str:
    out = []
    for r in rows:
        if "faces" not in r:
            continue
        lines = [f"{r['part']}{' (refined)' if r.get('refined') else ''}: diagnosis {r['seconds']['diagnosis']:.2f} s"]
        lines += [f"  {u['sentence']}" for u in r["uncovered"][:3]]
        lines += [f"  -> {h['sentence']}" for h in r["what_would_help"] if h["area_pct"] >= 0.005][:3]
        lines += [f"  warning: {w}" for w in r.get("warnings", [])][:2]
        out.append("\n".join(lines))
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.parts", description=__doc__.split("\n\n")[0])
    ap.add_argument("--parts", default=str(DEFAULT_PARTS), help="folder of reference parts")
    ap.add_argument("--only", help="comma-separated file names")
    ap.add_argument("--no-refine", action="store_true", help="skip the refinement comparison")
    ap.add_argument("--out", default=None, help="output folder of the runs (default: a temporary folder)")
    ap.add_argument("--json", help="also write all figures to this JSON file")
    args = ap.parse_args(argv)
    parts_dir = Path(args.parts)
    if not parts_dir.is_dir():
        print(f"reference parts not found: {parts_dir} (the benchmark needs ../shared/parts)", file=sys.stderr)
        return 2
    out = Path(args.out or tempfile.mkdtemp(prefix="viewplan-parts-"))
    warm_up(out)
    names = args.only.split(",") if args.only else [n for n in PARTS if (parts_dir / n).is_file()]
    rows = []
    for name in names:
        spec = PARTS.get(name, {})
        row = plan_part_row(parts_dir / name, spec, out)
        rows.append(row)
        if spec.get("open") and "error" in row:
            rows.append(plan_part_row(parts_dir / name, spec, out, repair=True))
        print(format_parts_table(rows[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
    print("== Every reference part, study camera, meshes as read (mesh.max_edge_mm = 'off') ==")
    print(format_parts_table(rows))
    print()
    print(_details(rows))
    results: dict = {"parts": rows}
    if not args.no_refine and (parts_dir / REFINE_PART).is_file():
        plain = next((r for r in rows if r["part"] == REFINE_PART and not r.get("refined")), None)
        plain = plain or plan_part_row(parts_dir / REFINE_PART, PARTS[REFINE_PART], out)
        refined = plan_part_row(parts_dir / REFINE_PART, PARTS[REFINE_PART], out, refine=True)
        results["refinement"] = [plain, refined]
        print()
        print("== Face resolution: mesh.max_edge_mm on one NIST part ==")
        print(format_refine_table(plain, refined))
        print(_details([refined]))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
