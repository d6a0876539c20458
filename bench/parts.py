"""Benchmark: plan every reference part in ``../shared/parts`` and say why faces stay uncovered.

    python -m bench.parts [--parts DIR] [--only NAME,NAME] [--no-refine] [--json FILE]

Each part runs in its own subprocess (so its peak resident memory, VmHWM, is that part's alone)
through the core stages in-process, as the flow runs them but without Prefect or
Zarr: load_part -> samples -> seeds -> poses -> validity -> visibility (chunks of
``visibility.chunk_viewpoints``, one after the other) -> Method 1 -> diagnosis.
Units follow ``../shared/parts/README.md``: the 69k bunny is in decimetres (x100 to
mm, which ``--units`` has no word for, so the bench scales it in memory and cleans
it with `viewplan.mesh.prepare_part`), the inch block and the cast part (README:
"unknown (inches?)") are read with ``units="in"``, the open bunny in metres is
first refused (the message is printed) and then planned with ``repair=True``.
A second table plans one NIST part with and without ``mesh.max_edge_mm``
refinement (the default derived from the camera, `viewplan.refine.default_max_edge_for`).
Times are wall-clock on this machine, Numba kernels warmed (cache) before timing.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PARTS = ROOT.parent / "shared" / "parts"

#: file -> how to read it (units of ``load_part``, or an explicit scale to mm) and a note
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

from bench.run import _peak_mb  # noqa: E402  (one definition of the peak-memory reading)


def _load(path: Path, spec: dict, *, repair: bool, max_edge_mm: float | None, scan_distance_mm: float):
    from viewplan.mesh import load_part, prepare_part

    if "scale" in spec:
        import trimesh

        raw = trimesh.load(str(path), force="mesh", process=False)
        raw = trimesh.Trimesh(np.asarray(raw.vertices) * spec["scale"], raw.faces, process=False)
        return prepare_part(raw, units="mm", repair=repair, max_edge_mm=max_edge_mm,
                            scan_distance_mm=scan_distance_mm, source=str(path))
    return load_part(path, units=spec.get("units", "mm"), repair=repair, max_edge_mm=max_edge_mm,
                     scan_distance_mm=scan_distance_mm)


def plan_in_process(path: str, spec: dict, *, repair: bool = False, refine: bool = False, seed: int = 0) -> dict:
    """Plan one part with the default configuration in this process; returns its figures."""
    from viewplan.config import PlanConfig
    from viewplan.diagnosis import diagnose_uncovered, summarise_diagnosis, what_would_help
    from viewplan.mesh import PartError, body_labels
    from viewplan.raycast import PartScene
    from viewplan.refine import default_max_edge_for
    from viewplan.selection import select_greedy_area
    from viewplan.viewpoints import check_pose_validity, compute_poses, sample_surface_points, select_seed_faces
    from viewplan.visibility import ViewCriteria, assemble_measurable, build_face_blocks, cast_visibility_chunk

    cfg = PlanConfig()
    cam = cfg.camera
    crit = ViewCriteria.from_camera(cam)
    max_edge = default_max_edge_for(cam) if refine else None
    t: dict[str, float] = {}
    out: dict = {"part": Path(path).name, "refined": refine, "max_edge_mm": max_edge}
    t_all = time.perf_counter()
    t0 = time.perf_counter()
    try:
        loaded = _load(Path(path), spec, repair=repair, max_edge_mm=max_edge, scan_distance_mm=cam.scan_distance_mm)
    except PartError as exc:
        return {**out, "error": str(exc), "peak_mb": _peak_mb()}
    mesh = loaded.mesh
    t["load"] = time.perf_counter() - t0
    out["warnings"] = loaded.report.get("warnings", [])
    out["bodies"] = loaded.report.get("bodies")

    # warm the compiled kernels (cache) outside the timings
    warm = build_face_blocks(mesh.triangles_center[:64], mesh.face_normals[:64])
    cast_visibility_chunk(PartScene(mesh), np.eye(4)[None], warm, crit)

    t0 = time.perf_counter()
    scene = PartScene(mesh)
    count = max(1, int(round(cfg.sampling.seed_fraction * len(mesh.faces))))
    _, face_index = sample_surface_points(mesh, count, seed=seed)
    seeds = select_seed_faces(face_index)
    poses = compute_poses(mesh, seeds, scan_distance_mm=cam.scan_distance_mm)
    reason = check_pose_validity(scene, mesh, poses, seeds, sphere_radius_mm=cam.sphere_radius_mm)
    valid = poses[reason == 0]
    t["candidates"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    blocks = build_face_blocks(mesh.triangles_center, mesh.face_normals)
    chunks = []
    step = cfg.visibility.chunk_viewpoints
    for s in range(0, len(valid), step):
        indptr, indices, _ = cast_visibility_chunk(scene, valid[s : s + step], blocks, crit)
        chunks.append((indptr, indices))
    m = assemble_measurable(chunks, len(mesh.faces))
    t["visibility"] = time.perf_counter() - t0

    area = np.asarray(mesh.area_faces)
    seen = np.zeros(len(area), dtype=bool)
    seen[m.indices] = True
    t0 = time.perf_counter()
    sel = select_greedy_area(m, area)
    t["method1"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    diag, detail = diagnose_uncovered(mesh, scene, poses, reason, seeds, seen, crit,
                                      sphere_radius_mm=cam.sphere_radius_mm, scan_distance_mm=cam.scan_distance_mm)
    labels = body_labels(np.asarray(mesh.faces)) if (out["bodies"] or 1) > 1 else None
    summary = summarise_diagnosis(diag, area, mesh.triangles_center, labels=labels)
    t["diagnosis"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    helps = what_would_help(mesh, scene, poses, reason, seeds, detail, crit, sphere_radius_mm=cam.sphere_radius_mm)
    t["what_would_help"] = time.perf_counter() - t0
    out.update({
        "faces": int(len(mesh.faces)),
        "candidates": int(len(seeds)),
        "valid": int(len(valid)),
        "measurable_area_pct": 100.0 * float(area[seen].sum() / area.sum()),
        "method1_count": int(sel.selected_index.size),
        "uncovered": summary,
        "what_would_help": helps,
        "diagnosis_stats": detail["stats"],
        "seconds": t,
        "total_s": time.perf_counter() - t_all,
        "peak_mb": _peak_mb(),
    })
    return out


def _child(parts_dir: Path, name: str, *, repair: bool, refine: bool) -> dict:
    cmd = [sys.executable, "-m", "bench.parts", "--child", name, "--parts", str(parts_dir)]
    cmd += ["--repair"] if repair else []
    cmd += ["--refine"] if refine else []
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        return {"part": name, "refined": refine, "crash": proc.stderr.strip().splitlines()[-1:] or ["?"],
                "wall_s": time.perf_counter() - t0}
    row = json.loads(proc.stdout.strip().splitlines()[-1])
    row["wall_s"] = time.perf_counter() - t0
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
            f"{r['measurable_area_pct']:>8.2f} {r['method1_count']:>5,} {r['total_s']:>7.1f} {r['peak_mb']:>8.0f}  "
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
        ("Method 1 viewpoints", lambda r: f"{r['method1_count']:,}"),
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
        lines = [f"{r['part']}{' (refined)' if r.get('refined') else ''}: "
                 f"diagnosis {r['seconds']['diagnosis']:.2f} s + what-would-help {r['seconds']['what_would_help']:.2f} s"]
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
    ap.add_argument("--json", help="also write all figures to this JSON file")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--repair", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--refine", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    parts_dir = Path(args.parts)
    if args.child:
        row = plan_in_process(str(parts_dir / args.child), PARTS.get(args.child, {}), repair=args.repair, refine=args.refine)
        row["repaired"] = args.repair
        print(json.dumps(row, default=float))
        return 0
    if not parts_dir.is_dir():
        print(f"reference parts not found: {parts_dir} (the benchmark needs ../shared/parts)", file=sys.stderr)
        return 2
    names = args.only.split(",") if args.only else [n for n in PARTS if (parts_dir / n).is_file()]
    rows = []
    for name in names:
        spec = PARTS.get(name, {})
        row = _child(parts_dir, name, repair=False, refine=False)
        rows.append(row)
        if spec.get("open") and "error" in row:
            rows.append(_child(parts_dir, name, repair=True, refine=False))
        print(format_parts_table(rows[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
    print("== Every reference part (issue 6), study camera, meshes as read (mesh.max_edge_mm = 'off') ==")
    print(format_parts_table(rows))
    print()
    print(_details(rows))
    results: dict = {"parts": rows}
    if not args.no_refine and (parts_dir / REFINE_PART).is_file():
        plain = next((r for r in rows if r["part"] == REFINE_PART and not r.get("refined")), None)
        plain = plain or _child(parts_dir, REFINE_PART, repair=False, refine=False)
        refined = _child(parts_dir, REFINE_PART, repair=False, refine=True)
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
