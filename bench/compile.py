"""Benchmark section ``compile``: what a first plan compiles, kernel by kernel, with an empty numba cache.

    python -m bench.compile [--plan PART|demo] [--out DIR]
    (also: python -m bench.run --only compile)

1. Every kernel of the warm-up list (`viewplan.warmup.plan_kernels`, the default plan's, in
   the order of its stages), compiled in a new process whose ``NUMBA_CACHE_DIR`` is a new
   empty folder, one after the other as the warm-up does: each kernel's CPU seconds (its
   callees, and numba's own helpers it is the first to need, compile with it), then the
   same list loaded from that cache in another new process (what every later run pays).
2. With ``--plan``: ``viewplan plan PART`` (or ``viewplan demo``) with the default settings
   in a new process on another empty cache, then the cache's index read back: every kernel
   the plan compiled with each signature it compiled, flagging a kernel compiled for more
   than one signature (each costs a compile) and a kernel the warm-up does not list (the
   plan compiles it in the stage that calls it, on the plan's critical path).

CPU seconds are the child's ``time.process_time`` (the compiling thread's process); the
machine's load changes them less than wall times but still changes them: give ``uptime``
beside a figure.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

__all__ = ["compile_times", "cache_signatures", "plan_signatures", "format_compile_table", "format_signature_table",
           "main"]

_CHILD = r"""
import json, sys, time
from viewplan.warmup import load_kernels, plan_kernels
kernels = plan_kernels()
pairs = load_kernels(kernels)
rows = []
for (dispatcher, signature), (module, name, _) in zip(pairs, kernels):
    t0 = time.process_time()
    dispatcher.compile(signature)
    rows.append([module, name, time.process_time() - t0])
print(json.dumps(rows))
"""


def _child_env(cache_dir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env["NUMBA_CACHE_DIR"] = str(cache_dir)
    return env


def compile_times(cache_dir: Path) -> list[tuple[str, str, float]]:
    """Compile the warm-up list into ``cache_dir`` in a new process: (module, kernel, CPU s) in stage order.

    An empty ``cache_dir`` gives the compile times; the same folder again gives the load times.
    """
    proc = subprocess.run([sys.executable, "-c", _CHILD], cwd=ROOT, env=_child_env(cache_dir), capture_output=True,
                          text=True, check=True)
    return [(m, n, float(s)) for m, n, s in json.loads(proc.stdout.strip().splitlines()[-1])]


def cache_signatures(cache_dir: Path) -> dict[str, list[str]]:
    """Every kernel in a numba cache folder and the signatures its index holds: {"module.kernel": [sig, ...]}.

    Reads numba's index files (``*.nbi``: a pickled version, then a pickled (stamp, overloads)
    whose keys start with the signature); an index numba cannot read back is skipped.
    """
    out: dict[str, list[str]] = {}
    for path in sorted(Path(cache_dir).rglob("*.nbi")):
        try:
            with open(path, "rb") as fh:
                pickle.load(fh)
                _, overloads = pickle.loads(fh.read())
        except Exception:  # noqa: BLE001 - another numba's format: not ours to read
            continue
        name = path.name.split("-")[0]  # module.kernel-<line>.py311.nbi
        out.setdefault(name, []).extend(str(key[0]) for key in overloads)
    return out


def plan_signatures(part: str, out: Path) -> tuple[float, dict[str, list[str]]]:
    """``viewplan plan PART`` (``demo``: ``viewplan demo``) on an empty numba cache: its wall seconds and signatures."""
    cache = Path(tempfile.mkdtemp(prefix="numba-", dir=out))
    args = ["demo"] if part == "demo" else ["plan", str(Path(part).resolve())]
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "flows.cli", *args, "--out", str(out / "runs"), "--quiet"], cwd=ROOT,
                   env=_child_env(cache), check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0, cache_signatures(cache)


def format_compile_table(compiled: list[tuple[str, str, float]], loaded: list[tuple[str, str, float]]) -> str:
    """Per kernel: CPU seconds compiling with an empty cache, milliseconds loading from the cache; totals."""
    rows = [f"{'kernel':<44} {'compile s':>10} {'load ms':>8}", "-" * 64]
    for (module, name, c), (_, _, ld) in zip(compiled, loaded):
        rows.append(f"{module.rsplit('.', 1)[-1] + '.' + name:<44} {c:>10.2f} {1000 * ld:>8.1f}")
    rows.append("-" * 64)
    rows.append(f"{f'all {len(compiled)} kernels of the warm-up list':<44} {sum(c for *_, c in compiled):>10.2f} "
                f"{1000 * sum(ld for *_, ld in loaded):>8.1f}")
    from viewplan.warmup import COVER_SEARCH_KERNELS

    search = {(m, n) for m, n, _ in COVER_SEARCH_KERNELS}
    picked = [(c, ld) for (m, n, c), (_, _, ld) in zip(compiled, loaded) if (m, n) in search]
    if picked:
        rows.append(f"{f'  of which the {len(picked)} of the set cover search':<44} {sum(c for c, _ in picked):>10.2f} "
                    f"{1000 * sum(ld for _, ld in picked):>8.1f}")
        rows.append("  (left out of the warm-up of a plan estimated below "
                    "viewplan.warmup.COVER_SEARCH_MIN_CANDIDATES candidates)")
    return "\n".join(rows)


def format_signature_table(signatures: dict[str, list[str]]) -> str:
    """The kernels a plan compiled: signatures each, flagged where more than one or not in the warm-up list."""
    from viewplan.warmup import ROBOT_KERNELS, plan_kernels

    listed = {f"{m.rsplit('.', 1)[-1]}.{n}" for m, n, _ in plan_kernels() + ROBOT_KERNELS}
    rows = [f"{'kernel (and callee) compiled by the plan':<44} {'signatures':>10}  note", "-" * 72]
    for name in sorted(signatures):
        notes = []
        if len(signatures[name]) > 1:
            notes.append("more than one signature")
        if name in listed:
            notes.append("warm-up list")
        rows.append(f"{name:<44} {len(signatures[name]):>10}  {', '.join(notes)}")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    """Command line: print the compile table (and with ``--plan`` the plan's signatures)."""
    ap = argparse.ArgumentParser(prog="python -m bench.compile", description=__doc__.split("\n\n")[0])
    ap.add_argument("--plan", default=None, help="also plan this part (or 'demo') on an empty cache and list "
                                                 "what it compiled")
    ap.add_argument("--out", default=None, help="folder of the caches and runs (default: a temporary folder)")
    args = ap.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="viewplan-compile-")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()[0]
    print(f"== numba kernels with an empty cache (default plan's warm-up list, stage order; "
          f"load {load:.1f} on {os.cpu_count()} cores) ==", flush=True)
    cache = Path(tempfile.mkdtemp(prefix="numba-", dir=out))
    compiled = compile_times(cache)
    print(format_compile_table(compiled, compile_times(cache)), flush=True)
    if args.plan:
        seconds, signatures = plan_signatures(args.plan, out)
        print(f"\n== what `viewplan {'demo' if args.plan == 'demo' else 'plan ' + Path(args.plan).name}` compiled "
              f"with an empty cache ({seconds:.1f} s wall, default settings) ==")
        print(format_signature_table(signatures), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
