"""The benchmark's one way to plan: the pipeline itself, through the CLI, in a child process.

    run_pipeline("plan" | "compare", part, config, out_dir) -> PipelineRun

The child runs ``viewplan plan`` / ``viewplan compare`` (the ``flows.cli`` module run as
a program, so the same checks, flows, tasks and stage bodies as a user's run; the
benchmark imports nothing of the command line) and reports its exit status,
wall time and peak resident memory (VmHWM: this run's alone; Prefect's ephemeral server
is a process of its own and not counted).  Every figure the sections print is then read
back from the run folder: ``summary.json``, ``compare.json``, ``lineage.json`` and the
artifacts' attributes (each stage stores its own timings).  Runs of one benchmark share
an output folder, so a stage computed for one section comes back ``Cached`` for the next
one (the sections say which figures are timed in which run).
"""

from __future__ import annotations

import hashlib
import json
import resource
import runpy
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

__all__ = ["PipelineRun", "benchmark_server", "peak_mb", "run_pipeline", "artifacts", "artifact_attrs", "stage_attrs", "read_array"]


def benchmark_server(out: Path):
    """A Prefect server for the benchmark's runs (so no run pays the ephemeral server's start); its handle
    (``.stop()``).  Sets ``PREFECT_API_URL`` for the child runs."""
    import os

    from flows.server import start_server

    handle = start_server(Path(out) / "server", timeout_s=300)
    os.environ["PREFECT_API_URL"] = handle.api_url
    return handle


def peak_mb() -> float:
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


@dataclass
class PipelineRun:
    """One run of the pipeline: where it went and what it cost."""

    kind: str
    part: str
    exit_code: int
    wall_s: float
    peak_mb: float
    run_dir: Path | None
    error: str | None = None
    summary: dict = field(default_factory=dict)
    compare: dict = field(default_factory=dict)


def _run_dir(out_dir: Path, part: str, config) -> Path | None:
    """The run folder of ``part`` planned with ``config`` in ``out_dir`` (named as the pipeline names it:
    `tasks.report.prepare_run`, part and configuration)."""
    from tasks.report import _safe_stem, config_digest
    from tasks.store import hash_file

    path = Path(part).expanduser().resolve()
    if not path.is_file():  # a file the pipeline refuses has no run folder (the child said why)
        return None
    folder = Path(out_dir) / f"{_safe_stem(path.name)}-{hash_file(path)[:12]}-{config_digest(config)}"
    return folder if folder.is_dir() else None


def run_pipeline(kind: str, part: str | Path, config, out_dir: str | Path, *, extra_args: tuple[str, ...] = ()) -> PipelineRun:
    """Plan (``kind="plan"``) or compare (``"compare"``) one part in a child process.

    Parameters
    ----------
    kind : "plan" or "compare"
    part : the part file
    config : viewplan.config.PlanConfig
        Written as TOML beside the runs and passed with ``--config``.
    out_dir : the benchmark's output folder (shared by its runs: caches carry over)
    extra_args : further CLI options (``--units in``, ``--repair``)
    """
    from viewplan.config import dump_toml

    if kind not in ("plan", "compare"):
        raise ValueError(f"kind must be 'plan' or 'compare', got {kind!r}")
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    text = dump_toml(config, comments=False)
    cfg = out / f"bench-{hashlib.sha256(text.encode()).hexdigest()[:12]}.toml"
    cfg.write_text(text)
    cmd = [sys.executable, "-m", "bench.pipeline", kind, str(part), "--config", str(cfg), "--out", str(out), *extra_args]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    lines = proc.stdout.strip().splitlines()
    try:
        child = json.loads(lines[-1]) if lines else {}
    except ValueError:
        child = {}
    run_dir = _run_dir(out, str(part), config)
    res = PipelineRun(kind, str(part), int(child.get("exit", proc.returncode)), float(child.get("wall_s", wall)),
                      float(child.get("peak_mb", float("nan"))), run_dir)
    if res.exit_code != 0:
        lines = [line.strip() for line in proc.stderr.splitlines() if line.strip()]
        said = [line for line in lines if line.startswith("error:")]  # the CLI's one-line message
        res.error = (said or lines or [f"exit {res.exit_code}"])[-1]
        return res
    if run_dir is not None and (run_dir / "summary.json").is_file() and kind == "plan":
        res.summary = json.loads((run_dir / "summary.json").read_text())
    if run_dir is not None and (run_dir / "compare.json").is_file() and kind == "compare":
        res.compare = json.loads((run_dir / "compare.json").read_text())
    return res


def artifacts(run_dir: Path, stage: str) -> list[dict]:
    """The lineage entries of one stage in a run folder (every artifact it produced there)."""
    lineage = json.loads((Path(run_dir) / "lineage.json").read_text())
    return [a for a in lineage["artifacts"] if a["task"] == stage]


def artifact_attrs(run_dir: Path, entry: dict) -> dict:
    """The ``attrs`` of one artifact named by a lineage entry."""
    from tasks import store

    return store.read_attrs({"path": str(Path(run_dir) / entry["path"])})["attrs"]


def stage_attrs(run_dir: Path, stage: str, *, hash_: str | None = None) -> list[dict]:
    """The ``attrs`` of a stage's artifacts (only the one with content hash ``hash_`` when given)."""
    rows = [a for a in artifacts(run_dir, stage) if hash_ is None or a["content_hash"] == hash_]
    return [artifact_attrs(run_dir, a) for a in rows]


def read_array(run_dir: Path, entry: dict, name: str):
    """One array of an artifact named by a lineage entry."""
    from tasks import store

    ref = {"stage": entry["task"], "key": entry["key"], "path": str(Path(run_dir) / entry["path"]), "hash": entry["content_hash"]}
    return store.read_artifact(ref, [name])[name]


def _child(argv: list[str]) -> int:
    """``python -m bench.pipeline plan|compare PART --config C --out O [...]``: the CLI, then one JSON line.

    The CLI runs in this process as ``python -m flows.cli`` would run it (`runpy`, as
    ``__main__`` with ``argv`` as its arguments), so that this process's VmHWM is the
    plan's own peak, with no import of the command line: the benchmark drives it as a
    program only.
    """
    sys.argv = ["viewplan", *argv]
    t0 = time.perf_counter()
    try:
        runpy.run_module("flows.cli", run_name="__main__", alter_sys=True)
        code = 0  # the CLI always exits through SystemExit; a return is a success
    except SystemExit as exc:  # the CLI's status (argparse's too)
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    print(json.dumps({"exit": code, "wall_s": time.perf_counter() - t0, "peak_mb": peak_mb()}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(_child(sys.argv[1:]))
