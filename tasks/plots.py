"""Task: PNG plots of the selection methods in ``<run>/plots/`` (matplotlib, Agg).

Figures (the study's numbering):

    area_added.png        area added per step and missing area, each method (Figure 4.5 top)
    times_seen.png        histogram of times each measurable face is seen, each method (4.5 bottom)
    weighted_cost.png          weighted: viewpoints per evaluation and best so far (4.7)
    annealing_cost.png           annealing: cost and best cost per iteration, temperature and n_swap
                          schedules (4.10, 4.11), and the trials over n0
    coverage_<method>.png the faces coloured by times seen, four views

Plots are files of the run folder, not artifacts: the task is not a Prefect
cached stage.  It keeps its own record instead, ``plots/manifest.json`` with a
digest of its inputs' content hashes and of its code version: when the digest
matches and every file it lists exists, nothing is drawn again (a cached plan
rerun costs milliseconds), and a deleted or stale PNG is redrawn.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from prefect import task
from prefect.cache_policies import NO_CACHE

from tasks import store
from tasks._prefect import stage_code_version
from tasks.report import atomic_write_text
from tasks.selection import method_of

__all__ = ["plot_selection", "plot_selection_task", "PLOT_DIR"]

PLOT_DIR = "plots"
_LABELS = {"greedy": "greedy", "weighted": "weighted (PSO)", "annealing": "annealing",
           "exact": "Exact set cover"}
_COLORS = {"greedy": "tab:blue", "weighted": "tab:orange", "annealing": "tab:green", "exact": "tab:red"}
#: face centroids drawn per view at most (a random subsample above it)
_MAX_POINTS = 200_000
#: pixels along the longer side of one coverage view
_PIXELS = 400
#: view directions (from the part towards the viewer) of the coverage pictures, part frame
_VIEWS = {"from -Y": (0.0, -1.0, 0.0), "from +Y": (0.0, 1.0, 0.0), "from -X": (-1.0, 0.0, 0.0), "from +Z": (0.0, 0.0, 1.0)}
_DPI = 100


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> str:
    """Save beside, then rename: a reader never sees half a PNG."""
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=_DPI)
    os.replace(tmp, path)
    return str(path)


def _layout(fig) -> None:
    """Fixed margins: ``tight_layout`` costs about half a second a figure, more than the drawing."""
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.1, top=0.93, hspace=0.3, wspace=0.25)


def _label(name: str) -> str:
    return _LABELS.get(name, name)


def _plot_area_added(plt, data: dict, path: Path) -> str | None:
    have = [n for n, d in data.items() if "trace_area_added" in d and d["trace_area_added"].size]
    if not have:
        return None
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for n in have:
        added = data[n]["trace_area_added"]
        steps = np.arange(1, added.size + 1)
        top.plot(steps, added, color=_COLORS.get(n), lw=1, label=f"{_label(n)} ({added.size})")
        bottom.plot(steps, data[n]["trace_missing_area"], color=_COLORS.get(n), lw=1)
    top.set_ylabel("area added (mm²)")
    top.set_yscale("log")
    top.legend(fontsize=8)
    top.set_title("Area added per selected viewpoint (study Fig. 4.5)")
    bottom.set_ylabel("measurable area still missing (mm²)")
    # the missing area ends at 0: linear below the smallest area any step added, log above
    smallest = min(float(data[n]["trace_area_added"][data[n]["trace_area_added"] > 0].min(initial=1.0)) for n in have)
    bottom.set_yscale("symlog", linthresh=max(smallest, 1e-6))
    bottom.set_ylim(bottom=0.0)
    bottom.set_xlabel("viewpoint (selection order; SA and exact: greedy order among their members)")
    _layout(fig)
    out = _save(fig, path)
    plt.close(fig)
    return out


def _plot_times_seen(plt, data: dict, measurable: np.ndarray, path: Path) -> str:
    fig, ax = plt.subplots(figsize=(9, 4.5))
    names = list(data)
    top = max(int(d["coverage_count"][measurable].max(initial=0)) for d in data.values()) if names else 0
    width = 0.8 / max(1, len(names))
    for i, n in enumerate(names):
        hist = np.bincount(data[n]["coverage_count"][measurable], minlength=top + 1)
        ax.bar(np.arange(top + 1) + (i - (len(names) - 1) / 2) * width, hist, width=width, color=_COLORS.get(n),
               label=f"{_label(n)}: {int(hist[0])} faces unseen")
    ax.set_xlabel("times a measurable face is seen")
    ax.set_ylabel("faces")
    ax.set_title("Times seen (study Fig. 4.5 bottom)")
    ax.legend(fontsize=8)
    _layout(fig)
    out = _save(fig, path)
    plt.close(fig)
    return out


def _plot_weighted(plt, d: Mapping[str, np.ndarray], path: Path) -> str | None:
    if "trace_cost" not in d:
        return None
    cost = d["trace_cost"]
    ev = np.arange(1, cost.size + 1)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.plot(ev, cost, ".", ms=3, color="tab:orange", label="viewpoints of the evaluation")
    ax.plot(ev, d["trace_best_cost"], "-", color="k", lw=1.2, label="best so far")
    ax.axhline(cost[0], color="tab:blue", ls="--", lw=0.8, label=f"greedy weights (1,0,0,0,0,0): {int(cost[0])}")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("viewpoints")
    ax.set_title("weighted: PSO cost per evaluation (study Fig. 4.7)")
    ax.legend(fontsize=8)
    _layout(fig)
    out = _save(fig, path)
    plt.close(fig)
    return out


def _plot_annealing(plt, d: Mapping[str, np.ndarray], path: Path) -> str | None:
    """Cost, best cost, schedules of the chosen trial, and every trial over n0.

    When no trial was valid (the greedy selection is kept) only the trials are drawn.
    """
    if "trace_trial_n0" not in d and "trace_iteration" not in d:
        return None
    fig, axes = plt.subplots(2, 2, figsize=(12, 7.5))
    if "trace_iteration" in d and d["trace_iteration"].size:
        it = d["trace_iteration"]
        ax = axes[0, 0]
        ax.plot(it, 100 * d["trace_cost"], lw=0.6, color="tab:green", alpha=0.6, label="new solution")
        if "trace_current_cost" in d:
            ax.plot(it, 100 * d["trace_current_cost"], lw=0.8, color="tab:olive", label="current")
        ax.plot(it, 100 * d["trace_best_cost"], lw=1.2, color="k", label="best")
        if np.all(d["trace_cost"] > 0):
            ax.set_yscale("log")
        ax.set_xlabel("iteration")
        ax.set_ylabel("missing area (% of measurable)")
        ax.set_title("annealing: cost per iteration, chosen trial (study Fig. 4.10)")
        ax.legend(fontsize=8)
        ax = axes[0, 1]
        ax.plot(it, d["trace_temperature"], color="tab:red")
        ax.set_xlabel("iteration")
        ax.set_ylabel("temperature")
        ax.set_title("temperature schedule (Fig. 4.11)")
        ax = axes[1, 0]
        ax.step(it, d["trace_n_swap"], where="post", color="tab:purple")
        ax.set_xlabel("iteration")
        ax.set_ylabel("n_swap")
        ax.set_title("swaps per iteration (Fig. 4.11)")
    else:
        for ax in (axes[0, 0], axes[0, 1], axes[1, 0]):
            ax.axis("off")
        axes[0, 0].text(0.0, 0.5, "no valid trial: the greedy selection is kept", fontsize=12)
    ax = axes[1, 1]
    if "trace_trial_n0" in d and d["trace_trial_n0"].size:
        n0 = d["trace_trial_n0"]
        valid = d["trace_trial_valid"].astype(bool)
        miss = d["trace_trial_missing_area"]
        ax.scatter(n0[valid], miss[valid], color="tab:green", label="valid")
        ax.scatter(n0[~valid], miss[~valid], color="tab:red", marker="x", label="invalid")
        ax.set_xlabel("n0 (viewpoints of the trial)")
        ax.set_ylabel("best missing area (mm²)")
        ax.set_title("trials")
        ax.legend(fontsize=8)
    else:
        ax.axis("off")
    _layout(fig)
    out = _save(fig, path)
    plt.close(fig)
    return out


def _view_basis(direction: Sequence[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = np.asarray(direction, dtype=np.float64)
    d /= np.linalg.norm(d)
    up = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    right = np.cross(up, d)
    right /= np.linalg.norm(right)
    return d, right, np.cross(d, right)


def _splat(u: np.ndarray, v: np.ndarray, depth: np.ndarray, rgba: np.ndarray, radius_mm: float,
           pixels: int) -> np.ndarray:
    """An (h, w, 4) image of points drawn as squares of side ``2 radius_mm``, nearest on top (z-buffer).

    Numpy only: every point is written to the pixels of its square; of the points
    falling on one pixel the nearest (smallest ``depth``) is kept.
    """
    lo_u, hi_u, lo_v, hi_v = u.min() - radius_mm, u.max() + radius_mm, v.min() - radius_mm, v.max() + radius_mm
    size = max(hi_u - lo_u, hi_v - lo_v, 1e-9) / pixels
    w, h = int(np.ceil((hi_u - lo_u) / size)) + 1, int(np.ceil((hi_v - lo_v) / size)) + 1
    r = max(0, int(np.ceil(radius_mm / size)) - 1)
    offsets = np.arange(-r, r + 1)
    near = np.argsort(depth, kind="stable")  # nearest first
    cu = np.floor((u[near] - lo_u) / size).astype(np.int64)
    cv = np.floor((hi_v - v[near]) / size).astype(np.int64)  # image rows go down
    du, dv = np.meshgrid(offsets, offsets)
    pu = np.clip(cu[:, None] + du.ravel()[None, :], 0, w - 1).ravel()  # (n * s,) point-major: nearest first
    pv = np.clip(cv[:, None] + dv.ravel()[None, :], 0, h - 1).ravel()
    pixel, first = np.unique(pv * w + pu, return_index=True)  # first occurrence = nearest point
    image = np.ones((h * w, 4))
    image[:, 3] = 0.0
    image[pixel] = rgba[near][first // offsets.size**2]
    return image.reshape(h, w, 4)


def _plot_coverage(plt, name: str, counts: np.ndarray, measurable: np.ndarray, centroid: np.ndarray,
                   normal: np.ndarray, area: np.ndarray, path: Path, rng: np.random.Generator) -> str:
    """Faces coloured by times seen, one z-buffered splat image of the face centroids per view.

    Back faces are culled, each centroid is a square about one face wide, the
    nearest wins each pixel: about 0.1 s a view for 45k faces (a matplotlib
    scatter of the same points took seconds to save).
    """
    from matplotlib.colors import BoundaryNorm

    top = max(1, int(counts.max(initial=0)))
    cmap = plt.get_cmap("viridis", top)
    colors = np.empty((counts.size, 4))
    colors[:] = cmap(np.clip(counts - 1, 0, top - 1) / max(1, top - 1))
    colors[counts == 0] = (0.9, 0.15, 0.15, 1.0)
    colors[~measurable] = (0.3, 0.3, 0.3, 1.0)
    f = counts.size
    pick = np.arange(f) if f <= _MAX_POINTS else np.sort(rng.choice(f, _MAX_POINTS, replace=False))
    radius = 0.75 * float(np.sqrt(np.mean(area[pick]) if pick.size else 1.0))
    fig, axes = plt.subplots(1, len(_VIEWS), figsize=(4 * len(_VIEWS), 4.4))
    for ax, (view, direction) in zip(axes, _VIEWS.items()):
        d, right, up = _view_basis(direction)
        facing = pick[normal[pick] @ d > 0.0]
        ax.set_title(view, fontsize=9)
        ax.axis("off")
        if facing.size == 0:
            continue
        c = centroid[facing]
        image = _splat(c @ right, c @ up, -(c @ d), colors[facing], radius, _PIXELS)
        ax.imshow(image, interpolation="nearest")
    mappable = plt.cm.ScalarMappable(norm=BoundaryNorm(np.arange(0.5, top + 1.5), top), cmap=cmap)
    bar = fig.colorbar(mappable, ax=list(axes), shrink=0.8, pad=0.01,
                       ticks=np.unique(np.linspace(1, top, min(top, 10)).round().astype(int)))
    bar.set_label("times seen (red: measurable, unseen; grey: unmeasurable)")
    seen = measurable & (counts > 0)
    fig.suptitle(f"{_label(name)}: {100 * area[seen].sum() / max(area[measurable].sum(), 1e-300):.3f} % of the measurable area seen")
    out = _save(fig, path)
    plt.close(fig)
    return out


def plot_selection(run_dir: str, part: Mapping[str, Any], measurable: Mapping[str, Any],
                   selections: Sequence[Mapping[str, Any]], *, seed: int = 0) -> dict[str, str]:
    """Draw the plots of the given selections into ``<run_dir>/plots/``.

    Parameters
    ----------
    run_dir : the run folder
    part, measurable : the ``part`` and ``visibility`` artifacts
    selections : ``select_<method>`` artifacts
    seed : subsampling of the coverage pictures

    Returns
    -------
    dict : plot name -> PNG path
    """
    plt = _pyplot()
    folder = Path(run_dir) / PLOT_DIR
    folder.mkdir(parents=True, exist_ok=True)
    p = store.read_artifact(part, ["face_centroid", "face_normal", "face_area"])
    vis = store.read_artifact(measurable, ["measurable_face"])
    seen = np.asarray(vis["measurable_face"], dtype=bool)
    data = {method_of(r): store.read_artifact(r) for r in selections}
    out: dict[str, str] = {}
    rng = np.random.default_rng(seed)
    for name, fn in (("area_added", lambda: _plot_area_added(plt, data, folder / "area_added.png")),
                     ("times_seen", lambda: _plot_times_seen(plt, data, seen, folder / "times_seen.png")),
                     ("weighted_cost", lambda: _plot_weighted(plt, data["weighted"], folder / "weighted_cost.png") if "weighted" in data else None),
                     ("annealing_cost", lambda: _plot_annealing(plt, data["annealing"], folder / "annealing_cost.png") if "annealing" in data else None)):
        path = fn()
        if path is not None:
            out[name] = path
    for name, d in data.items():
        out[f"coverage_{name}"] = _plot_coverage(
            plt, name, np.asarray(d["coverage_count"], dtype=np.int64), seen, p["face_centroid"], p["face_normal"],
            p["face_area"], folder / f"coverage_{name}.png", rng,
        )
    return out


def _digest(part: Mapping, measurable: Mapping, selections: Sequence[Mapping], seed: int) -> str:
    payload = json.dumps({"part": part["hash"], "measurable": measurable["hash"],
                          "selections": [[r["stage"], r["hash"]] for r in selections], "seed": seed,
                          "code": stage_code_version(__name__)}, sort_keys=True)
    return store.hash_bytes(payload.encode())


@task(name="plots", cache_policy=NO_CACHE, persist_result=False)
def plot_selection_task(run_dir: str, part: dict, measurable: dict, selections: list[dict], seed: int = 0) -> dict[str, str]:
    """`plot_selection`, skipped when ``plots/manifest.json`` says the same inputs were drawn and every PNG exists.

    Returns
    -------
    dict : plot name -> PNG path
    """
    manifest = Path(run_dir) / PLOT_DIR / "manifest.json"
    digest = _digest(part, measurable, selections, seed)
    try:
        old = json.loads(manifest.read_text(encoding="utf-8"))
        if old.get("digest") == digest and all(Path(p).is_file() for p in old["plots"].values()):
            return dict(old["plots"])
    except (OSError, ValueError, KeyError):
        pass
    plots = plot_selection(run_dir, part, measurable, selections, seed=seed)
    atomic_write_text(manifest, json.dumps({"digest": digest, "plots": plots}, indent=2) + "\n")
    return plots
