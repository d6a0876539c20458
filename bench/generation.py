"""Benchmark section ``generation``: viewpoint generation and Method 1 on the bunny, beside the study.

    python -m bench.run --only generation

Each depth-of-view reading is one run of the pipeline (`bench.pipeline.run_pipeline`,
``selection.method = "greedy"``, the ordering stages shrunk: they are timed in the
ordering section).  Counts come from the run's ``summary.json``, times from the stages'
own artifacts (each stage stores the seconds its body took), rays and the split of the
visibility time from the visibility chunks' attributes.  The visibility stage's time is
then compared with Open3D casting the same number of rays alone, from the same valid
poses towards random face centroids.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from bench.pipeline import artifacts, read_array, run_pipeline, stage_attrs
from viewplan.study import study

__all__ = ["LIGHT_ORDERING", "generation_config", "measure_generation", "format_generation_table", "warm_up"]

#: ordering settings for runs that time generation or selection only
LIGHT_ORDERING = {
    "grid": {"points_per_axis": 24},
    "tour": {"ants": 4, "iterations": 2},
    "masks": {"width_px": 32, "height_px": 24},
}


def generation_config(dov_mode: str, seed: int = 0):
    """The study's settings (the defaults) with one depth-of-view reading, Method 1 feeding a light ordering."""
    from viewplan.config import PlanConfig

    return PlanConfig(seed=seed).updated(camera={"dov_mode": dov_mode}, selection={"method": "greedy"}, **LIGHT_ORDERING)


def warm_up(out_dir: str | Path) -> None:
    """Plan the embedded demo part once into ``out_dir`` so that the compiled kernels are cached before timing."""
    from viewplan.demo import write_demo_part

    part = Path(out_dir) / "warm-up" / "demo_part.stl"
    part.parent.mkdir(parents=True, exist_ok=True)
    write_demo_part(part)
    run = run_pipeline("plan", part, generation_config("axial"), out_dir)
    if run.error:
        raise RuntimeError(f"warm-up plan failed: {run.error}")


def _ray_only_seconds(run_dir: Path, rays: int, seed: int) -> float:
    """Open3D casting ``rays`` rays from the run's valid poses towards random face centroids, s."""
    import trimesh

    from viewplan.geometry.raycast import PartScene

    part = artifacts(run_dir, "part")[0]
    mesh = trimesh.Trimesh(read_array(run_dir, part, "vertices"), read_array(run_dir, part, "faces"), process=False)
    poses = read_array(run_dir, artifacts(run_dir, "poses")[0], "poses")
    valid = poses[read_array(run_dir, artifacts(run_dir, "validity")[0], "valid_index")]
    rng = np.random.default_rng(seed)
    o = valid[rng.integers(0, len(valid), rays), :3, 3].astype(np.float32)
    d = mesh.triangles_center[rng.integers(0, len(mesh.faces), rays)].astype(np.float32) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    scene = PartScene(mesh)
    scene.cast(o[:64], d[:64])  # Embree's first call builds the BVH
    t0 = time.perf_counter()
    scene.cast(o, d)
    return time.perf_counter() - t0


def measure_generation(part: str, dov_mode: str, out_dir: str | Path, *, seed: int = 0) -> dict:
    """One depth-of-view reading: plan the part and return the generation figures."""
    run = run_pipeline("plan", part, generation_config(dov_mode, seed), out_dir)
    if run.error:
        return {"dov_mode": dov_mode, "error": run.error}
    s, st = run.summary, run.summary["stage_seconds"]
    chunks = stage_attrs(run.run_dir, "visibility_chunk")
    rays = int(sum(c.get("candidates", 0) for c in chunks))
    ray_s = _ray_only_seconds(run.run_dir, rays, seed) if rays else float("nan")
    candidates_s = sum(st.get(k, 0.0) for k in ("samples", "seeds", "poses", "validity"))
    visibility_s = st.get("visibility_chunk", 0.0) + st.get("visibility", 0.0)
    return {
        "dov_mode": dov_mode,
        "faces": s["faces"],
        "seed_faces": s["seed_faces"],
        "viewpoints": s["valid_viewpoints"],
        "dropped": s["dropped"],
        "measurable_area_pct": 100.0 * s["measurable_area_fraction"],
        "greedy_count": s["greedy_count"],
        "greedy_reduction_pct": 100.0 * s["greedy_reduction"],
        "seconds": {"load": st.get("part", 0.0), "candidates": candidates_s, "visibility": visibility_s,
                    "greedy": st.get("select_greedy", 0.0)},
        "generation_s": candidates_s + visibility_s,
        "rays": rays,
        "ray_only_s": ray_s,
        "visibility_over_rays": visibility_s / ray_s if ray_s else float("nan"),
        "test_s": float(sum(c.get("test_seconds", 0.0) for c in chunks)),
        "cast_s": float(sum(c.get("cast_seconds", 0.0) for c in chunks)),
        "peak_mb": run.peak_mb,
        "run_wall_s": run.wall_s,
        "run_dir": str(run.run_dir),
    }


def format_generation_table(rows: list[dict]) -> str:
    """The generation table: counts, area, times, memory per reading, next to the study."""
    failed = [r for r in rows if "error" in r]
    rows = [r for r in rows if "error" not in r]
    head = f"{'quantity':40s} {'study (i7-9700)':>16s}" + "".join(f" {r['dov_mode'] + ' DoV':>14s}" for r in rows) + f" {'target':>12s}"
    out = [f"{r['dov_mode']} DoV: the plan failed: {r['error']}" for r in failed] + [head, "-" * len(head)]

    def row(label, ref, key, fmt, target=""):
        vals = "".join(f" {fmt(r) if callable(fmt) else format(r[key], fmt):>14s}" for r in rows)
        out.append(f"{label:40s} {ref:>16s}{vals} {target:>12s}")

    row("faces", f"{study('faces'):,}", "faces", ",")
    row("seed faces", f"{study('seed_faces'):,}", "seed_faces", ",")
    row("valid viewpoints", f"{study('viewpoints'):,}", "viewpoints", ",")
    row("measurable area %", f"{study('measurable_area_pct'):.2f}", "measurable_area_pct", ".2f")
    row("Method 1 viewpoints", f"{study('greedy_count')}", "greedy_count", ",")
    row("Method 1 reduction %", f"{study('greedy_reduction_pct'):.2f}", "greedy_reduction_pct", ".2f")
    row("generation incl. visibility s", f"{study('generation_s'):.0f}", None, lambda r: f"{r['generation_s']:.2f}", "<= 10")
    row("  of which visibility s", "-", None, lambda r: f"{r['seconds']['visibility']:.2f}")
    row("  geometric tests s / ray casting s", "-", None, lambda r: f"{r['test_s']:.2f}/{r['cast_s']:.2f}")
    row("rays cast (visibility)", "-", "rays", ",")
    row("same rays, Open3D alone s", "-", None, lambda r: f"{r['ray_only_s']:.2f}")
    row("visibility / ray-only time", "-", None, lambda r: f"{r['visibility_over_rays']:.2f}", "<= 1.5")
    row("Method 1 s", study("greedy_time"), None, lambda r: f"{r['seconds']['greedy']:.3f}", "<= 1")
    row("peak memory of the run MB", "-", None, lambda r: f"{r['peak_mb']:.0f}", "<= 4096")
    row("whole plan, wall s", "-", None, lambda r: f"{r['run_wall_s']:.1f}")
    return "\n".join(out)
