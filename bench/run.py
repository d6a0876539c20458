"""Benchmark: the bunny with the study's settings, side by side with the study.

    python -m bench.run [--part ../shared/parts/bunny_45k.ply] [--only generation,selection,ordering,orchestration,parts,robot]
    viewplan bench [same options]

Every section runs the pipeline itself (`bench.pipeline`: ``viewplan plan`` /
``viewplan compare`` in a child process, so peak memory is that run's alone) and reads
its figures back from the run folder; the sections share one output folder, so a stage
one section computed comes back cached in the next (each figure is the time the stage's
own artifact recorded when it ran).  The compiled kernels are cached by a warm-up plan
of the demo part before anything is timed.  Times are wall-clock on this machine; the
study's (`viewplan.study`) are on an i7-9700 (chapter 5, Table 5.2).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from bench import fuzz, generation, ordering, orchestration, parts, robot, scale, selection_section

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PART = ROOT.parent / "shared" / "parts" / "bunny_45k.ply"
SECTIONS = ("generation", "selection", "ordering", "orchestration", "parts", "robot", "cell", "scale", "fuzz", "soak", "faults", "workers", "firstrun", "compile", "limit", "curve", "progress")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="viewplan bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", default=str(DEFAULT_PART))
    ap.add_argument("--only", default=",".join(SECTIONS),
                    help="comma-separated sections: generation, selection, ordering, orchestration, parts (every reference part), "
                         "robot (reach, selection with the arm, joint-space tour), "
                         "cell (the bunny with a UR5 from its URDF and a fixture mesh, beside the built-in UR5e), "
                         "scale (every part and STEP file with the defaults, resolution, a 5 M-face part), "
                         "fuzz (seeded mutations of every reader and the configuration through the CLI, and the settings campaign: "
                         "every field of the configuration's model through config --check and plan), "
                         "soak (the inbox unattended, its serving process and server killed at random), "
                         "faults (SIGKILL at seeded points, a full disk, a dying server, two plans at once), "
                         "workers (two Dask workers pinned one a core over one, the refined bunny), "
                         "firstrun (the README's first command and the first bunny plan on a fresh clone, "
                         "first vs second run), "
                         "compile (every numba kernel of the warm-up list compiled on an empty cache, then loaded; "
                         "what the demo compiles), "
                         "limit (the bunny and CTC-01 from STEP: each stage against its kernel alone, the time "
                         "outside the stages, the critical path), "
                         "curve (the coverage-cost curve of the bunny, CTC-03 from STEP and the gears; the report's size and time), "
                         "progress (each long stage's ETA at a tenth of its run against its actual time, the bunny and "
                         "CTC-01 from STEP)")
    ap.add_argument("--out", default=None, help="output folder of the benchmark's runs (default: a temporary folder)")
    ap.add_argument("--seeds", type=int, default=3, help="seeds of the tour comparison (ordering)")
    ap.add_argument("--json", help="also write all figures to this JSON file")
    args = ap.parse_args(argv)
    if not Path(args.part).is_file():
        print(f"benchmark part not found: {args.part} (the benchmark needs ../shared/parts)", file=sys.stderr)
        return 2
    sections = set(args.only.split(","))
    unknown = sections - set(SECTIONS)
    if unknown:
        print(f"unknown sections {sorted(unknown)}; choose from {', '.join(SECTIONS)}", file=sys.stderr)
        return 2
    out = Path(args.out or tempfile.mkdtemp(prefix="viewplan-bench-"))
    print(f"benchmark runs in {out}", flush=True)
    if sections & {"generation", "selection", "ordering", "parts"}:
        generation.warm_up(out)
    results: dict = {}
    if "generation" in sections:
        rows = [generation.measure_generation(args.part, mode, out) for mode in ("axial", "radial")]
        results["generation"] = rows
        print("== Viewpoint generation and the greedy selection (the study's Method 1) ==")
        print(generation.format_generation_table(rows))
        print(flush=True)
    if "selection" in sections:
        results["selection"] = selection_section.run_section(args.part, out)
    if "ordering" in sections:
        results["ordering"] = ordering.run_section(args.part, out, seeds=args.seeds)
    if "orchestration" in sections:
        orchestration.main(["--part", args.part])
    if "parts" in sections:
        parts.main(["--out", str(out / "parts")])
    if "scale" in sections:
        scale.main(["--out", str(out / "scale"), "--synthetic"])
    if "robot" in sections:
        results["robot"] = robot.run_section(out / "robot")
    if "cell" in sections:
        from bench import cell

        results["cell"] = cell.run_section(out / "cell")
    if "fuzz" in sections:
        fuzz.main(["--variants", "8"])
    if "soak" in sections:
        from bench import soak

        results["soak"] = soak.result_dict(soak.run_section(out / "soak"))
    if "faults" in sections:
        from bench import faults

        results["faults"] = faults.run_section(out / "faults")
    if "workers" in sections:
        from bench import workers

        results["workers"] = workers.run_section(args.part, out / "workers", cores=[0, 1],
                                                 max_edge_mm=workers.HEAVY_EDGE_MM)
    _print_only_sections(sections, args.part, out)
    if "progress" in sections:
        from bench import progress

        results["progress"] = progress.run_section(out / "progress")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=str))
    return 0


def _print_only_sections(sections: set[str], part: str, out: Path) -> None:
    """The sections that print their tables and return no figures: first run, compile, limit, curve."""
    if "firstrun" in sections:
        from bench import firstrun

        firstrun.main(["--out", str(out / "firstrun"), "--part", part])
    if "compile" in sections:
        from bench import compile as compile_section

        compile_section.main(["--out", str(out / "compile"), "--plan", "demo"])
    if "limit" in sections:
        from bench import limit

        limit.main(["--out", str(out / "limit"), "--part", part, "--part", str(limit.DEFAULT_PARTS[1])])
    if "curve" in sections:
        from bench import curve

        curve.main(["--out", str(out / "curve")])


if __name__ == "__main__":
    raise SystemExit(main())
