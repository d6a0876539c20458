"""A first run after a fresh install: the README's first command and the first bunny plan, cold and warm.

    python -m bench.firstrun [--out DIR] [--part ../shared/parts/bunny_45k.ply] [--suite]
    (also: python -m bench.run --only firstrun)

The repository's committed HEAD is cloned into a new folder (no
``__pycache__``, so numba's kernel cache is empty), and every command runs there as a
newcomer runs it, with ``VIEWPLAN_CACHE_DIR`` a new empty folder (no Prefect schema
template either) and no ``PREFECT_*``, ``VIEWPLAN_*`` or ``NUMBA_*`` variable of the
caller's.  pip's own download cache is the machine's (a fresh machine downloads the
wheels once more; that is the registry's time, not the project's).

    first command    the README's first line, split where the demo starts: the install
                     (venv + ``pip install -e .``), then ``viewplan demo --out runs``
    second command   the same line again: the install finds everything installed, the demo
                     plans into a new folder (``--out runs-second``), so nothing is cached
                     but what a second run may reuse (compiled kernels, the schema template)
    bunny            ``viewplan plan <bunny>`` with the defaults, into a new folder, after the
                     demo (first) and once more into another new folder (second)
    suite            with ``--suite``: the README's second line (`.ci/run`) in a second fresh
                     clone, timed whole (install included)

Each figure is the wall-clock time of the command in a child process on this machine.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PART = ROOT.parent / "shared" / "parts" / "bunny_45k.ply"
#: the target: a first run within this factor of a second run's time
RATIO_TARGET = 1.3
#: the target for the README's test command on a fresh clone, install included (s)
SUITE_TARGET_S = 12 * 60

__all__ = ["Step", "readme_commands", "fresh_clone", "clean_env", "timed", "run_section", "format_table", "main"]


@dataclass(frozen=True)
class Step:
    """One timed command: its label, wall-clock seconds, exit status and last console lines."""

    label: str
    seconds: float
    returncode: int
    tail: str


def readme_commands(readme: Path) -> tuple[str, str]:
    """The README's two commands: the first two lines of its first ``bash`` block.

    Returns
    -------
    (install_and_demo, install_and_test) : tuple of str
    """
    m = re.search(r"```bash\n(.*?)\n```", readme.read_text(), re.S)
    if m is None:
        raise ValueError(f"{readme}: no ```bash block")
    lines = [ln for ln in m.group(1).splitlines() if ln.strip()]
    if len(lines) < 2:
        raise ValueError(f"{readme}: the first bash block has fewer than two commands")
    return lines[0], lines[1]


def fresh_clone(dest: Path) -> Path:
    """Clone the repository's committed HEAD into ``dest`` (a new folder) and return it."""
    subprocess.run(["git", "clone", "-q", "--no-hardlinks", str(ROOT), str(dest)], check=True)
    return dest


def clean_env(cache_dir: Path) -> dict[str, str]:
    """The caller's environment without Prefect's, viewplan's or numba's settings; a new cache folder."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PREFECT_", "VIEWPLAN_", "NUMBA_")) and k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env["VIEWPLAN_CACHE_DIR"] = str(cache_dir)
    return env


def timed(label: str, command: str, cwd: Path, env: dict[str, str], *, timeout_s: float = 3600.0) -> Step:
    """Run ``command`` with bash in ``cwd``; its wall-clock time, status and last 3 output lines."""
    t0 = time.perf_counter()
    proc = subprocess.run(["bash", "-c", command], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout_s)
    seconds = time.perf_counter() - t0
    lines = (proc.stdout + proc.stderr).strip().splitlines()
    return Step(label, seconds, proc.returncode, "\n".join(lines[-3:]))


def _split_demo(command: str) -> tuple[str, str]:
    """The README's first command split before its ``viewplan demo``: (install, demo)."""
    head, sep, tail = command.rpartition(" && ")
    if not sep or "viewplan demo" not in tail:
        raise ValueError(f"the README's first command does not end with `viewplan demo`: {command!r}")
    return head, tail


def run_section(out: Path, part: Path, *, suite: bool = False) -> dict[str, Step]:
    """Time the first and second runs (see the module's docstring) under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    clone = fresh_clone(out / "clone")
    env = clean_env(out / "cache")
    first, second = readme_commands(clone / "README.md")
    install, demo = _split_demo(first)
    if "--out runs" not in demo:
        raise ValueError(f"the README's demo writes somewhere else than runs/: {demo!r}")
    demo_second = demo.replace("--out runs", "--out runs-second")
    plan = f".venv/bin/viewplan plan {part} --out"
    steps = {}
    for key, label, cmd in (
        ("install_first", "install (venv + pip install -e .), first", install),
        ("demo_first", "viewplan demo, first", demo),
        ("install_second", "install, second (all installed)", install),
        ("demo_second", "viewplan demo, second (new folder)", demo_second),
        ("bunny_first", f"viewplan plan {part.name}, first after the demo", f"{plan} bunny-first"),
        ("bunny_second", f"viewplan plan {part.name}, second (new folder)", f"{plan} bunny-second"),
    ):
        print(f"  {label} ...", flush=True)
        steps[key] = timed(label, cmd, clone, env)
        if steps[key].returncode != 0:
            print(f"  exit {steps[key].returncode}:\n{steps[key].tail}", flush=True)
    if suite:
        print("  README's test command on a second fresh clone ...", flush=True)
        suite_clone = fresh_clone(out / "clone-suite")
        steps["suite"] = timed("README's test command (.ci/run), fresh clone", second, suite_clone,
                               clean_env(out / "cache-suite"))
    return steps


def format_table(steps: dict[str, Step]) -> str:
    """The section's table: first and second run side by side, with the ratios and targets."""
    def pair(label: str, a: float, b: float, target: str) -> str:
        return f"{label:<52} {a:>8.1f} {b:>9.1f} {a / b:>7.2f}  {target}"

    s = steps
    rows = [
        f"{'command':<52} {'first s':>8} {'second s':>9} {'ratio':>7}  target",
        "-" * 90,
        pair("README's first command (install + demo)", s["install_first"].seconds + s["demo_first"].seconds,
             s["install_second"].seconds + s["demo_second"].seconds, f"<= {RATIO_TARGET}"),
        pair("  of which the install", s["install_first"].seconds, s["install_second"].seconds, ""),
        pair("  of which viewplan demo", s["demo_first"].seconds, s["demo_second"].seconds, f"<= {RATIO_TARGET}"),
        pair(s["bunny_first"].label.replace(", first after the demo", ""), s["bunny_first"].seconds,
             s["bunny_second"].seconds, f"<= {RATIO_TARGET}"),
    ]
    if "suite" in s:
        rows.append(f"{s['suite'].label:<52} {s['suite'].seconds:>8.1f} {'':>9} {'':>7}  "
                    f"<= {SUITE_TARGET_S} s (exit {s['suite'].returncode})")
    failed = [st.label for st in s.values() if st.returncode != 0]
    if failed:
        rows.append("failed: " + "; ".join(failed))
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    """Command line: run the section and print its table."""
    ap = argparse.ArgumentParser(prog="python -m bench.firstrun", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=None, help="folder of the clones and runs (default: a temporary folder)")
    ap.add_argument("--part", default=str(DEFAULT_PART))
    ap.add_argument("--suite", action="store_true", help="also time the README's test command on a fresh clone")
    ap.add_argument("--keep", action="store_true", help="keep the clones (default: removed after)")
    args = ap.parse_args(argv)
    part = Path(args.part).resolve()
    if not part.is_file():
        print(f"benchmark part not found: {part} (the benchmark needs ../shared/parts)", file=sys.stderr)
        return 2
    out = Path(args.out or tempfile.mkdtemp(prefix="viewplan-firstrun-")).resolve()
    print(f"== A first run after a fresh install: a fresh clone of HEAD, empty caches, "
          f"default settings; in {out} ==", flush=True)
    steps = run_section(out, part, suite=args.suite)
    print(format_table(steps), flush=True)
    if not args.keep:
        for name in ("clone", "clone-suite"):
            shutil.rmtree(out / name, ignore_errors=True)
    return 0 if all(st.returncode == 0 for st in steps.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
