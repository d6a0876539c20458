"""Benchmark of the four viewpoint-selection methods, side by side with the study (Tables 5.1, 5.2).

    python -m bench.selection [DIR]     # DIR holds measurable.npz, face_area.npy, triangles.npy

Without DIR (or when it is missing) a synthetic instance of the bunny's size is used.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from viewplan.annealing import select_annealing
from viewplan.config import PlanConfig
from viewplan.selection import coverage_counts, select_greedy_area
from viewplan.selection_weighted import select_pso_weighted
from viewplan.setcover import lower_bound, reduce_set_cover, select_set_cover

__all__ = ["STUDY", "run_selection_bench", "format_table", "load_instance", "synthetic_instance"]

#: the study's results on the bunny (4,552 candidates): count and time
STUDY = {
    "candidates": 4552,
    "greedy": {"count": 402, "time": "10 min"},
    "pso": {"count": 428, "time": "3.5 days"},
    "sa": {"count": 382, "time": "8-9 hours"},
    "exact": {"count": None, "time": "-"},
}
_LABELS = {"greedy": "Method 1 (greedy area)", "pso": "Method 2 (PSO features)", "sa": "Method 3 (annealing)", "exact": "Exact set cover"}


def run_selection_bench(measurable: sp.sparray, face_area: np.ndarray, triangles: np.ndarray, config: PlanConfig) -> list[dict]:
    """Run Methods 1-3 and the exact set cover with ``config.selection``; one row per method.

    Parameters
    ----------
    measurable : (f, p) sparse bool
    face_area : (f,) float, mm^2
    triangles : (f, 3, 3) float, mm
    config : PlanConfig

    Returns
    -------
    list of dict
        ``method``, ``count``, ``reduction_pct`` (vs candidates), ``vs_greedy_pct``,
        ``lower_bound``, ``gap`` (count vs bound), ``seconds``, ``valid``,
        ``missing_area`` mm^2, and method-specific ``info``.
    """
    sel = config.selection
    p = measurable.shape[1]
    rows: list[dict] = []
    measurable_faces = np.asarray(sp.csc_array(measurable).sum(axis=1)).ravel() > 0

    t = time.perf_counter()
    red = reduce_set_cover(measurable)
    bound = lower_bound(measurable, reduction=red, time_limit_s=sel.exact.time_limit_s)
    t_bound = time.perf_counter() - t

    results = {}
    t = time.perf_counter()
    results["greedy"] = (select_greedy_area(measurable, face_area), time.perf_counter() - t)
    t = time.perf_counter()
    results["pso"] = (
        select_pso_weighted(measurable, face_area, triangles=triangles, evaluations=sel.pso.evaluations, workers=sel.pso.workers, seed=config.seed),
        time.perf_counter() - t,
    )
    t = time.perf_counter()
    results["sa"] = (
        select_annealing(
            measurable,
            face_area,
            temperature0=sel.sa.temperature0,
            swaps0=sel.sa.swaps0,
            decay=sel.sa.decay,
            iterations=sel.sa.iterations,
            n0_step=sel.sa.n0_step,
            max_trials=sel.sa.max_trials,
            greedy=results["greedy"][0],
            seed=config.seed,
        ),
        time.perf_counter() - t,
    )
    heuristics = [r.selected_index for r, _ in results.values() if r.info.get("missing_area", 0.0) == 0.0]
    t = time.perf_counter()
    results["exact"] = (
        select_set_cover(
            measurable,
            face_area,
            time_limit_s=sel.exact.time_limit_s,
            node_limit=sel.exact.node_limit,
            mip_rel_gap=sel.exact.mip_rel_gap,
            warm_start=heuristics,
            reduction=red,
            seed=config.seed,
        ),
        time.perf_counter() - t + red.stats["seconds"],
    )
    bound = max(bound, results["exact"][0].info["lower_bound"])
    count1 = results["greedy"][0].info["count"]
    for name, (res, seconds) in results.items():
        count = int(res.info["count"])
        counts = coverage_counts(measurable, res.selected_index)
        missing = float(np.asarray(face_area)[measurable_faces & (counts == 0)].sum())
        rows.append(
            {
                "method": name,
                "count": count,
                "reduction_pct": 100.0 * (1 - count / p),
                "vs_greedy_pct": 100.0 * (count / count1 - 1),
                "lower_bound": int(bound),
                "gap": (count - bound) / count if count else 0.0,
                "seconds": seconds,
                "valid": bool(res.info["valid"]),
                "missing_area": missing,
                "info": {k: v for k, v in res.info.items() if np.isscalar(v) or v is None},
            }
        )
    rows.append({"method": "lower_bound", "count": int(bound), "seconds": t_bound})
    return rows


def format_table(rows: list[dict]) -> str:
    """The rows as a text table next to the study's Table 5.1 / 5.2 numbers."""
    head = f"{'method':26s} {'count':>6s} {'red. %':>7s} {'vs M1 %':>8s} {'bound':>6s} {'gap %':>6s} {'seconds':>8s} {'valid':>5s} {'missing mm2':>11s} | {'study':>6s} {'study time':>10s}"
    lines = [head, "-" * len(head)]
    bound_row = next((r for r in rows if r["method"] == "lower_bound"), None)
    for r in rows:
        if r["method"] == "lower_bound":
            continue
        st = STUDY.get(r["method"], {})
        sc = "-" if st.get("count") is None else str(st["count"])
        lines.append(
            f"{_LABELS.get(r['method'], r['method']):26s} {r['count']:6d} {r['reduction_pct']:7.2f} {r['vs_greedy_pct']:+8.1f} "
            f"{r['lower_bound']:6d} {100 * r['gap']:6.2f} {r['seconds']:8.1f} {str(r['valid']):>5s} {r['missing_area']:11.3g} | {sc:>6s} {st.get('time', '-'):>10s}"
        )
    if bound_row is not None:
        lines.append(f"(LP lower bound {bound_row['count']} in {bound_row['seconds']:.1f} s; study's candidates: {STUDY['candidates']})")
    return "\n".join(lines)


def load_instance(folder: str | Path) -> tuple[sp.csc_array, np.ndarray, np.ndarray]:
    """Read ``measurable.npz`` (scipy.sparse.save_npz), ``face_area.npy``, ``triangles.npy``."""
    folder = Path(folder)
    m = sp.csc_array(sp.load_npz(folder / "measurable.npz"), dtype=bool)
    return m, np.load(folder / "face_area.npy"), np.load(folder / "triangles.npy")


def synthetic_instance(*, count: int = 106, p: int = 4500, mean_faces: int = 500, seed: int = 0) -> tuple[sp.csc_array, np.ndarray, np.ndarray]:
    """A bunny-sized stand-in: a bumpy sphere (~45k faces), ``p`` elliptical caps with holes,
    and 'pocket' regions measurable only from viewpoints looking nearly straight at them."""
    import trimesh

    rng = np.random.default_rng(seed)
    mesh = trimesh.creation.uv_sphere(radius=50.0, count=[count, count])
    d = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    r = 50 * (1 + 0.15 * np.sin(3 * d[:, 0]) * np.cos(2 * d[:, 1]) + 0.1 * np.sin(5 * d[:, 2]))
    mesh = trimesh.Trimesh(d * r[:, None], mesh.faces, process=False)
    tri, area = np.asarray(mesh.triangles), np.asarray(mesh.area_faces)
    cen = mesh.triangles_center
    cd = cen / np.linalg.norm(cen, axis=1, keepdims=True)
    hard = np.sin(7 * cd[:, 0] + 1) * np.sin(6 * cd[:, 1] + 2) * np.sin(5 * cd[:, 2] + 3) > 0.15
    frac = mean_faces / len(area)
    rows, cols = [], []
    for j in range(p):
        c = rng.normal(size=3)
        c /= np.linalg.norm(c)
        a = rng.normal(size=3)
        a -= a.dot(c) * c
        a /= np.linalg.norm(a)
        b = np.cross(c, a)
        th = np.arccos(1 - 2 * frac * rng.uniform(0.4, 1.6))
        ecc = rng.uniform(0.6, 1.0)
        inside = np.arctan2(np.hypot((cd @ a) / ecc, (cd @ b) * ecc), cd @ c) < th
        for _ in range(rng.integers(0, 3)):
            h = c + rng.normal(scale=th, size=3)
            h /= np.linalg.norm(h)
            inside &= np.arccos(np.clip(cd @ h, -1, 1)) > th * rng.uniform(0.1, 0.3)
        inside &= ~hard | ((cd @ c) > np.cos(th * 0.4))
        idx = np.flatnonzero(inside)
        rows.append(idx)
        cols.append(np.full(idx.size, j))
    ri, ci = np.concatenate(rows), np.concatenate(cols)
    m = sp.csc_array((np.ones(ri.size, dtype=bool), (ri, ci)), shape=(len(area), p))
    return m, area, tri


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    folder = Path(argv[0]) if argv else Path("/tmp/viewplan_bunny")
    if (folder / "measurable.npz").exists():
        m, area, tri = load_instance(folder)
        print(f"instance: {folder} ({m.shape[0]} faces x {m.shape[1]} candidates, {m.nnz} nonzeros)")
    else:
        m, area, tri = synthetic_instance()
        print(f"instance: synthetic ({m.shape[0]} faces x {m.shape[1]} candidates, {m.nnz} nonzeros)")
    rows = run_selection_bench(m, area, tri, PlanConfig())
    print(format_table(rows))


if __name__ == "__main__":
    main()
