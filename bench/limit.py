"""Benchmark section ``limit``: each stage of the default plan against its irreducible kernel, and the critical path.

    python -m bench.limit [--part PART ...] [--run-dir DIR ...] [--out DIR]
    (also: python -m bench.run --only limit: the bunny and NIST CTC-01 from STEP)

For each part, ``viewplan plan PART`` runs with the default settings a user gets, in a new
process, into a new folder (its wall time is the command's, imports and the Prefect server's
start included); ``--run-dir`` reads a finished run folder instead (no command time then).
From the run folder's lineage (each artifact's start and end, its inputs) it prints:

* per stage: its artifacts (mapped chunks), the stage's time (the sum of its artifacts'
  spans), the time of its irreducible kernel alone on the same data, measured here and
  now, and their ratio.  The kernels: the visibility chunks' rays (``rays_cast``) at
  Open3D's raw ``cast_rays`` rate on the part's own scene; the masks' pixel rays (the
  candidate pixels each mask casts, found from its own inputs as its task finds them) at the
  same rate; the distance rows' dijkstra3d fields (the rows recomputed
  here from the run's own inputs, timing only dijkstra3d's ``euclidean_distance_field``
  calls; the rows must come out as the run's); and for every stage the bytes of its
  artifacts at this disk's write rate (page cache).  A stage with none of these kernels
  (a search, a reduction, I/O and bookkeeping) shows its writes only, and no ratio;
* the time outside every stage: before the first stage starts (imports, the mesh check,
  the server's start), in the gaps between stages (Prefect's task overhead, waits), after
  the last ends (the report, the recording, the server's stop);
* the critical path: from the artifact that ends last back to the first, each step the
  input that ended last (what that stage waited on), with its start, end and wait;
* then the same command again (a fully cached rerun: answered from the plan's record, with no
  flow run, `tasks.plan_record`), and both wall times beside the targets: the bunny cold <= 25 s
  and cached <= 5 s, CTC-01 from STEP cold <= 75 s.

Kernel rates are measured in this process, with the machine as busy as it is: print
``uptime`` beside them.  Ratios near 1 mean the stage is at the machine's limit.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "parts"
DEFAULT_PARTS = (SHARED / "bunny_45k.ply", SHARED / "step" / "nist_ctc_01_asme1_rd.stp")
#: rays cast to measure Open3D's raw rate
RATE_RAYS = 2_000_000
#: bytes written to measure the disk's rate
RATE_BYTES = 256 * 1024 * 1024

__all__ = ["StageRow", "plan_once", "stage_rows", "outside_stages", "critical_path", "ray_rate", "mask_rays", "dijkstra_seconds",
           "write_rate", "format_stage_table", "format_targets", "format_critical_path", "main"]


@dataclass(frozen=True)
class StageRow:
    """One stage: artifacts, summed span (s), bytes written and their time at the disk's rate (s), its
    kernel's time alone (s; None: no single kernel) and what the kernel is."""

    stage: str
    artifacts: int
    seconds: float
    bytes_written: int
    writes_s: float
    kernel_s: float | None
    kernel: str

    @property
    def floor_s(self) -> float:
        """The stage's irreducible time: its kernel and its writes (s)."""
        return (self.kernel_s or 0.0) + self.writes_s


def plan_once(part: Path, out: Path) -> tuple[float, Path]:
    """``viewplan plan PART --out OUT`` with the defaults in a new process: its wall seconds and run folder."""
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "flows.cli", "plan", str(part), "--out", str(out), "--quiet"], cwd=ROOT,
                   check=True, stdout=subprocess.DEVNULL)
    seconds = time.perf_counter() - t0
    runs = [p for p in out.iterdir() if (p / "lineage.json").is_file()]
    return seconds, max(runs, key=lambda p: (p / "lineage.json").stat().st_mtime)


def _artifacts(run_dir: Path) -> list[dict]:
    return json.loads((run_dir / "lineage.json").read_text())["artifacts"]


def _bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else 0


def _ref(run_dir: Path, a: dict) -> dict:
    return {"stage": a["task"], "key": a["key"], "path": str(run_dir / a["path"]), "hash": a["content_hash"]}


def stage_rows(run_dir: Path) -> list[StageRow]:
    """Every stage of the run in the order it started, with its kernel's time measured here."""
    arts = _artifacts(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    by_stage: dict[str, list[dict]] = {}
    for a in sorted(arts, key=lambda a: a["started"]):
        by_stage.setdefault(a["task"], []).append(a)
    first = {a["task"]: a for a in arts}
    rays_s = ray_rate(run_dir, first["part"])
    disk = write_rate(run_dir)
    rows = []
    for stage, group in by_stage.items():
        written = sum(_bytes(run_dir / a["path"]) for a in group)
        kernel_s, kernel = _kernel(stage, summary, first, run_dir, rays_s)
        rows.append(StageRow(stage, len(group), sum(a["finished"] - a["started"] for a in group), written,
                             written / disk, kernel_s, kernel))
    return rows


def _kernel(stage: str, summary: dict, first: dict, run_dir: Path, rays_per_s: float) -> tuple[float | None, str]:
    """The irreducible kernel of ``stage`` on this run's data: (seconds, what), or (None, "")."""
    if stage == "visibility_chunk":
        return summary["rays_cast"] / rays_per_s, f"{summary['rays_cast'] / 1e6:.1f} M rays"
    if stage == "mask_chunk":
        pixels = mask_rays(run_dir, [a for a in _artifacts(run_dir) if a["task"] == stage])
        return pixels / rays_per_s, f"{pixels / 1e6:.1f} M pixel rays"
    if stage == "distance_rows":
        t0 = time.perf_counter()
        seconds, fields = dijkstra_seconds(run_dir, [a for a in _artifacts(run_dir) if a["task"] == stage])
        again = time.perf_counter() - t0
        return seconds, (f"{fields} dijkstra3d fields (the rows recomputed here took {again:.2f} s: "
                         f"{again / max(seconds, 1e-9):.1f} x their fields)")
    return None, ""


def dijkstra_seconds(run_dir: Path, chunks: list[dict]) -> tuple[float, int]:
    """The distance rows recomputed here from their own inputs, timing dijkstra3d alone: (seconds in its
    ``euclidean_distance_field`` calls, how many).  Checks the rows come out as the run's."""
    import dijkstra3d

    from tasks import store
    from tasks._stops import part_scene, selected_poses
    from tasks.grid import load_grid
    from viewplan.ordering import distances
    from viewplan.ordering.stops import stop_positions

    by_hash = {a["content_hash"]: a for a in _artifacts(run_dir)}
    spent, calls = [0.0], [0]
    raw = dijkstra3d.euclidean_distance_field

    def timed(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return raw(*args, **kwargs)
        finally:
            spent[0] += time.perf_counter() - t0
            calls[0] += 1

    distances.dijkstra3d.euclidean_distance_field = timed
    try:
        for chunk in chunks:
            refs = {name: _ref(run_dir, by_hash[h]) for name, h in chunk["inputs"].items()}
            grid = load_grid(refs["grid"])
            positions = stop_positions(selected_poses(refs["poses"], refs["visibility"], refs["selection"]),
                                       chunk["params"]["home_mm"])
            span = chunk["params"]["span"]
            rows = distances.compute_distance_rows(grid, positions, np.arange(span[0], span[1], dtype=np.int64),
                                                   mesh_scene_or_mesh=part_scene(refs["part"]),
                                                   clearance_mm=grid.clearance_mm)
            if not np.array_equal(rows, store.read_artifact(_ref(run_dir, chunk), ["rows"])["rows"]):
                raise RuntimeError(f"{chunk['path']}: the rows recomputed here differ from the run's")
    finally:
        distances.dijkstra3d.euclidean_distance_field = raw
    return spent[0], calls[0]


def mask_rays(run_dir: Path, chunks: list[dict]) -> int:
    """The pixel rays the masks cast: each chunk's candidate pixels, from its own inputs as its task finds them."""
    from tasks._io import load_column_faces, load_mesh
    from tasks._stops import selected_poses
    from tasks import store
    from tasks.masks import _camera_stops
    from viewplan import masks

    by_hash = {a["content_hash"]: a for a in _artifacts(run_dir)}
    total = 0
    for chunk in chunks:
        refs = {name: _ref(run_dir, by_hash[h]) for name, h in chunk["inputs"].items() if h in by_hash}
        prm = chunk["params"]
        mesh = load_mesh(refs["part"])
        poses = selected_poses(refs["poses"], refs["visibility"], refs["selection"], refs.get("robot_tour"))
        stops = _camera_stops(refs["tour"], len(poses))[prm["span"][0]: prm["span"][1]]
        selected = store.read_artifact(refs["selection"], ["selected_index"])["selected_index"]
        intr = masks.camera_intrinsics(prm["fov_h_deg"], prm["fov_v_deg"], prm["masks"]["width_px"],
                                       prm["masks"]["height_px"])
        jobs = masks._mask_jobs(poses[stops], load_column_faces(refs["visibility"], selected[stops]),
                                np.asarray(mesh.vertices), np.asarray(mesh.faces), intr)
        total += sum(len(pix) for _, pix, _ in jobs)
    return total


def ray_rate(run_dir: Path, part: dict) -> float:
    """Open3D's ``cast_rays`` rate (rays/s) on the part's own scene: rays from a sphere round it to its surface."""
    from tasks._io import load_mesh
    from viewplan._open3d import o3d

    mesh = load_mesh(_ref(run_dir, part))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))
    rng = np.random.default_rng(0)
    centre, radius = mesh.bounds.mean(axis=0), float(np.ptp(mesh.bounds, axis=0).max())
    start = rng.normal(size=(RATE_RAYS, 3))
    start = centre + radius * start / np.linalg.norm(start, axis=1, keepdims=True)
    target = mesh.sample(RATE_RAYS, seed=0)
    rays = o3d.core.Tensor(np.hstack([start, target - start]).astype(np.float32))
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        scene.cast_rays(rays)
        best = min(best, time.perf_counter() - t0)
    return RATE_RAYS / best


def write_rate(folder: Path) -> float:
    """Bytes per second written to a new file in ``folder`` (into the page cache, as the artifacts are)."""
    data = np.random.default_rng(0).integers(0, 255, RATE_BYTES, dtype=np.uint8)
    fd, name = tempfile.mkstemp(dir=folder, suffix=".rate")
    try:
        t0 = time.perf_counter()
        with os.fdopen(fd, "wb") as fh:
            fh.write(data.tobytes())
        return RATE_BYTES / (time.perf_counter() - t0)
    finally:
        os.unlink(name)


def outside_stages(run_dir: Path, command_s: float | None, command_start: float | None) -> dict[str, float]:
    """Seconds outside every stage: before the first starts, in the gaps between stages, after the last ends."""
    spans = sorted((a["started"], a["finished"]) for a in _artifacts(run_dir))
    gaps, reach = 0.0, spans[0][1]
    for start, end in spans[1:]:
        if start > reach:
            gaps += start - reach
        reach = max(reach, end)
    out = {"in the gaps between stages": gaps, "first stage start to last stage end": reach - spans[0][0]}
    if command_s is not None and command_start is not None:
        out["command start to first stage"] = spans[0][0] - command_start
        out["last stage end to command end"] = command_start + command_s - reach
    return out


def critical_path(run_dir: Path) -> list[tuple[str, float, float, float]]:
    """(stage, start, end, wait) from the first artifact to the one that ends last; times from the first start (s).

    Each step back is the input that ended last (the one the stage waited on); ``wait`` is the
    time between that input's end and the stage's start.
    """
    arts = _artifacts(run_dir)
    by_hash = {a["content_hash"]: a for a in arts}
    t0 = min(a["started"] for a in arts)
    node = max(arts, key=lambda a: a["finished"])
    chain = []
    while node is not None:
        inputs = [by_hash[h] for h in node.get("inputs", {}).values() if h in by_hash]
        prev = max(inputs, key=lambda a: a["finished"]) if inputs else None
        wait = node["started"] - prev["finished"] if prev else node["started"] - t0
        chain.append((node["task"], node["started"] - t0, node["finished"] - t0, wait))
        node = prev
    return chain[::-1]


def format_stage_table(rows: list[StageRow]) -> str:
    """Stage, artifacts, stage s, kernel-alone s (with the writes), ratio, what the kernel is."""
    out = [f"{'stage':<18} {'n':>3} {'stage s':>8} {'kernel s':>9} {'writes s':>9} {'ratio':>6}  kernel alone "
           f"(measured here on the run's data)", "-" * 100]
    for r in rows:
        kernel = f"{r.kernel_s:>9.2f}" if r.kernel_s is not None else f"{'-':>9}"
        ratio = f"{r.seconds / r.floor_s:>6.1f}" if r.kernel_s else f"{'-':>6}"
        out.append(f"{r.stage:<18} {r.artifacts:>3} {r.seconds:>8.2f} {kernel} {r.writes_s:>9.3f} {ratio}  "
                   f"{r.kernel or 'no single kernel'}; writes {r.bytes_written / 1e6:.1f} MB")
    total = sum(r.seconds for r in rows)
    with_kernel = [r for r in rows if r.kernel_s is not None]
    out += ["-" * 100,
            f"{'all stages (sum)':<18} {'':>3} {total:>8.2f}",
            f"{'with a kernel':<18} {'':>3} {sum(r.seconds for r in with_kernel):>8.2f} "
            f"{sum(r.kernel_s for r in with_kernel):>9.2f} {sum(r.writes_s for r in with_kernel):>9.3f} "
            f"{sum(r.seconds for r in with_kernel) / max(sum(r.floor_s for r in with_kernel), 1e-9):>6.1f}"]
    return "\n".join(out)


def format_critical_path(chain: list[tuple[str, float, float, float]]) -> str:
    """The critical path, one stage a line, with its start, end and wait (s from the first stage's start)."""
    out = [f"{'critical path':<20} {'start s':>8} {'end s':>8} {'own s':>8} {'waited s':>9}", "-" * 58]
    for stage, start, end, wait in chain:
        out.append(f"{stage:<20} {start:>8.2f} {end:>8.2f} {end - start:>8.2f} {wait:>9.2f}")
    return "\n".join(out)


#: wall-clock targets (s) on two cores with the defaults: (cold, fully cached) by file name
TARGETS_S = {"bunny_45k.ply": (25.0, 5.0), "nist_ctc_01_asme1_rd.stp": (75.0, None)}


def format_targets(timed: list[tuple[str, float, float]]) -> str:
    """Per part its cold and cached wall times beside their targets."""
    out = [f"{'part':<28} {'cold s':>8} {'target':>8} {'cached s':>9} {'target':>8}", "-" * 66]
    for name, cold, cached in timed:
        t_cold, t_cached = TARGETS_S.get(name, (None, None))
        out.append(f"{name:<28} {cold:>8.1f} {f'<= {t_cold:.0f}' if t_cold else '-':>8} {cached:>9.1f} "
                   f"{f'<= {t_cached:.0f}' if t_cached else '-':>8}")
    return "\n".join(out)


def _report(run_dir: Path, command_s: float | None, command_start: float | None) -> None:
    print(format_stage_table(stage_rows(run_dir)))
    print()
    for label, seconds in outside_stages(run_dir, command_s, command_start).items():
        print(f"  {label:<38} {seconds:>8.2f} s")
    if command_s is not None:
        print(f"  {'the command (wall)':<38} {command_s:>8.2f} s")
    print()
    print(format_critical_path(critical_path(run_dir)), flush=True)


def main(argv: list[str] | None = None) -> int:
    """Command line: plan each part (or read each run folder) and print its tables."""
    ap = argparse.ArgumentParser(prog="python -m bench.limit", description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", action="append", default=None, help="a part to plan (repeatable; default: the bunny "
                                                                   "and NIST CTC-01 from STEP)")
    ap.add_argument("--run-dir", action="append", default=[], help="a finished run folder to read instead")
    ap.add_argument("--out", default=None, help="folder of the runs (default: a temporary folder)")
    args = ap.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="viewplan-limit-")).resolve()
    parts = [] if args.run_dir and not args.part else [Path(p) for p in (args.part or DEFAULT_PARTS)]
    missing = [p for p in parts if not p.is_file()]
    if missing:
        print(f"part not found: {missing[0]} (the benchmark needs ../shared/parts)", file=sys.stderr)
        return 2
    timed: list[tuple[str, float, float]] = []
    from flows.kept_server import stop_kept_server

    for part in parts:
        print(f"== {part.name}: the default plan's stages against their kernels (load "
              f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores, default settings) ==", flush=True)
        start = time.time()
        try:
            seconds, run_dir = plan_once(part.resolve(), out / part.stem)
            _report(run_dir, seconds, start)
            # the same command again: every stage cached, answered from the plan's record without a flow run
            timed.append((part.name, seconds, plan_once(part.resolve(), out / part.stem)[0]))
        finally:
            stop_kept_server(out / part.stem / ".viewplan" / "server")  # not left running after the benchmark
    if timed:
        print(f"\n== the targets, cold (a new folder) and fully cached (the same command again); load "
              f"{os.getloadavg()[0]:.1f} ==")
        print(format_targets(timed), flush=True)
    for run_dir in map(Path, args.run_dir):
        print(f"== {run_dir.name}: stages against their kernels (load {os.getloadavg()[0]:.1f}) ==", flush=True)
        _report(run_dir, None, None)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
