"""Benchmark: the bunny with the study's settings, side by side with the study.

    python -m bench.run [--part ../shared/parts/bunny_45k.ply] [--only generation,selection,ordering,orchestration,parts]
    viewplan bench [same options]

Each depth-of-view reading runs in its own subprocess so that peak memory
(VmHWM) is that reading's alone.  Times are wall-clock on this machine; the
study's are on an i7-9700 (chapter 5, Table 5.2).  Numba kernels are compiled
(or loaded from cache) before timing.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PART = ROOT.parent / "shared" / "parts" / "bunny_45k.ply"

STUDY = {
    "viewpoints": 4552,
    "measurable_area_pct": 92.22,
    "method1_count": 402,
    "method1_reduction_pct": 91.17,
    "generation_s": 5 * 60,
    "method1_s": 10 * 60,
}


def _peak_mb() -> float:
    """Peak resident memory of this process (MB).

    ``VmHWM`` from /proc, which starts afresh at exec; ``ru_maxrss`` would carry the
    parent's peak over a fork + exec and overstate a child started by a big parent.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure_generation(part: str, dov_mode: str, seed: int = 0, return_matrix: bool = False):
    """Run generation + visibility + Method 1 in this process and return the figures.

    With ``return_matrix`` the result is ``(figures, measurable, mesh)``: the (f, p)
    measurability matrix and the loaded part, for the selection benchmark.
    """
    from viewplan.config import PlanConfig
    from viewplan.mesh import load_part
    from viewplan.raycast import PartScene
    from viewplan.selection import select_greedy_area
    from viewplan.viewpoints import check_pose_validity, compute_poses, sample_surface_points, select_seed_faces
    from viewplan.visibility import ViewCriteria, assemble_measurable, build_face_blocks, cast_visibility_chunk

    cfg = PlanConfig().updated(camera={"dov_mode": dov_mode})
    cam = cfg.camera
    t: dict[str, float] = {}
    t0 = time.perf_counter()
    mesh = load_part(part, scan_distance_mm=cam.scan_distance_mm).mesh
    t["load"] = time.perf_counter() - t0

    # warm the compiled kernels (cache) outside the timings
    crit = ViewCriteria.from_camera(cam)
    warm = build_face_blocks(mesh.triangles_center[:64], mesh.face_normals[:64])
    cast_visibility_chunk(PartScene(mesh), np.eye(4)[None], warm, crit)

    t0 = time.perf_counter()
    scene = PartScene(mesh)
    points, face_index = sample_surface_points(mesh, int(round(cfg.sampling.seed_fraction * len(mesh.faces))), seed=seed)
    seeds = select_seed_faces(face_index)
    poses = compute_poses(mesh, seeds, scan_distance_mm=cam.scan_distance_mm)
    reason = check_pose_validity(scene, mesh, poses, seeds, sphere_radius_mm=cam.sphere_radius_mm)
    t["candidates"] = time.perf_counter() - t0
    valid = poses[reason == 0]

    t0 = time.perf_counter()
    blocks = build_face_blocks(mesh.triangles_center, mesh.face_normals)
    chunks, rays, test_s, cast_s = [], 0, 0.0, 0.0
    step = cfg.visibility.chunk_viewpoints
    for s in range(0, len(valid), step):
        indptr, indices, st = cast_visibility_chunk(scene, valid[s : s + step], blocks, crit)
        chunks.append((indptr, indices))
        rays += st["candidates"]
        test_s += st["test_seconds"]
        cast_s += st["cast_seconds"]
    m = assemble_measurable(chunks, len(mesh.faces))
    t["visibility"] = time.perf_counter() - t0

    # the same number of rays, cast alone: the camera origins towards random face centroids
    rng = np.random.default_rng(seed)
    o = valid[rng.integers(0, len(valid), rays), :3, 3].astype(np.float32)
    d = mesh.triangles_center[rng.integers(0, len(mesh.faces), rays)].astype(np.float32) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t0 = time.perf_counter()
    scene.cast(o, d)
    ray_s = time.perf_counter() - t0

    area = np.asarray(mesh.area_faces)
    seen = np.zeros(len(area), dtype=bool)
    seen[m.indices] = True
    t0 = time.perf_counter()
    sel = select_greedy_area(m, area)
    t["method1"] = time.perf_counter() - t0
    figures = {
        "dov_mode": dov_mode,
        "faces": int(len(mesh.faces)),
        "seed_faces": int(len(seeds)),
        "viewpoints": int(len(valid)),
        "dropped": {int(k): int(v) for k, v in zip(*np.unique(reason[reason != 0], return_counts=True))},
        "measurable_area_pct": 100.0 * float(area[seen].sum() / area.sum()),
        "nnz": int(m.nnz),
        "method1_count": int(sel.selected_index.size),
        "method1_reduction_pct": 100.0 * (1 - sel.selected_index.size / len(valid)),
        "seconds": t,
        "generation_s": t["candidates"] + t["visibility"],
        "rays": rays,
        "ray_only_s": ray_s,
        "visibility_over_rays": t["visibility"] / ray_s if ray_s else float("nan"),
        "test_s": test_s,
        "cast_s": cast_s,
        "peak_mb": _peak_mb(),
    }
    return (figures, m, mesh) if return_matrix else figures


def format_generation_table(rows: list[dict]) -> str:
    """Issue 2's table: counts, area, times, memory per reading, next to the study."""
    head = f"{'quantity':40s} {'study (i7-9700)':>16s}" + "".join(f" {r['dov_mode'] + ' DoV':>14s}" for r in rows) + f" {'target':>12s}"
    out = [head, "-" * len(head)]

    def row(label, study, key, fmt, target=""):
        vals = "".join(f" {fmt(r) if callable(fmt) else format(r[key], fmt):>14s}" for r in rows)
        out.append(f"{label:40s} {study:>16s}{vals} {target:>12s}")

    row("faces", "45,520", "faces", ",")
    row("seed faces", "4,552", "seed_faces", ",")
    row("valid viewpoints", "4,552", "viewpoints", ",")
    row("measurable area %", "92.22", "measurable_area_pct", ".2f")
    row("measurability nonzeros", "-", "nnz", ",")
    row("Method 1 viewpoints", "402", "method1_count", ",")
    row("Method 1 reduction %", "91.17", "method1_reduction_pct", ".2f")
    row("generation incl. visibility s", "300", None, lambda r: f"{r['generation_s']:.2f}", "<= 10")
    row("  of which visibility s", "-", None, lambda r: f"{r['seconds']['visibility']:.2f}")
    row("  geometric tests s / ray casting s", "-", None, lambda r: f"{r['test_s']:.2f}/{r['cast_s']:.2f}")
    row("rays cast (visibility)", "-", "rays", ",")
    row("same rays, Open3D alone s", "-", None, lambda r: f"{r['ray_only_s']:.2f}")
    row("visibility / ray-only time", "-", None, lambda r: f"{r['visibility_over_rays']:.2f}", "<= 1.5")
    row("Method 1 s", "600", None, lambda r: f"{r['seconds']['method1']:.3f}", "<= 1")
    row("peak memory MB", "-", None, lambda r: f"{r['peak_mb']:.0f}", "<= 4096")
    return "\n".join(out)


def _child(part: str, dov_mode: str) -> dict:
    cmd = [sys.executable, "-m", "bench.run", "--child", dov_mode, "--part", part]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark child failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="viewplan bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", default=str(DEFAULT_PART))
    ap.add_argument(
        "--only", default="generation,selection,ordering,orchestration,parts",
        help="comma-separated sections: generation, selection, ordering, orchestration, parts (every reference part)",
    )
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--json", help="also write all figures to this JSON file")
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(measure_generation(args.part, args.child)))
        return 0
    if not Path(args.part).is_file():
        print(f"benchmark part not found: {args.part} (the benchmark needs ../shared/parts)", file=sys.stderr)
        return 2
    sections = set(args.only.split(","))
    results: dict = {}
    if "generation" in sections:
        rows = [_child(args.part, mode) for mode in ("axial", "radial")]
        results["generation"] = rows
        print("== Viewpoint generation and Method 1 (issue 2) ==")
        print(format_generation_table(rows))
        print(flush=True)
    if "selection" in sections:
        try:
            from bench.selection_section import run_section
        except ImportError:
            run_section = None
        if run_section is not None:
            results["selection"] = run_section(args.part)
    if "ordering" in sections:
        try:
            from bench.ordering_section import run_section as run_ordering
        except ImportError:
            run_ordering = None
        if run_ordering is not None:
            results["ordering"] = run_ordering(args.part)
    if "orchestration" in sections:
        from bench.orchestration import main as orchestration_main

        orchestration_main(["--part", args.part])
    if "parts" in sections:
        from bench.parts import main as parts_main

        parts_main([])
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
