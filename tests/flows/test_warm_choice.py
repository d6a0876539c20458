"""The command line's choice of kernels to warm: the set cover's search only for a plan estimated large."""

from __future__ import annotations

import argparse
from types import SimpleNamespace

from flows.cli import _warm_choice
from viewplan.warmup import COVER_SEARCH_MIN_CANDIDATES


def test_the_set_cover_search_is_warmed_from_the_estimated_candidates_or_without_an_estimate():
    args = argparse.Namespace()
    assert _warm_choice(args) == {"cover_search": True}  # no estimate (a caller that skipped the preflight)
    args.plan_estimate = SimpleNamespace(candidates=3_000)  # the demo part's estimate
    assert _warm_choice(args) == {"cover_search": False}
    args.plan_estimate = SimpleNamespace(candidates=COVER_SEARCH_MIN_CANDIDATES)
    assert _warm_choice(args) == {"cover_search": True}


def test_the_warm_up_thread_and_child_leave_every_listed_kernel_compiled(tmp_path):
    """The thread compiles from the first kernel, the child from the last; where they meet the rest is
    loaded from the child's cache: at the end every kernel has its signature, in a process of its own
    whose numba cache is an empty folder."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import viewplan.warmup as w\n"
        "cheap = [k for k in w.DEFAULT_PLAN_KERNELS if k[1] in ('_cell_table', '_rarest_lengths', '_dual_value',"
        " '_subgradient_products')]\n"
        "w.plan_kernels = lambda **kw: tuple(cheap)\n"
        "from flows.runtime import warm_kernels_in_background\n"
        "thread = warm_kernels_in_background(quiet=True)\n"
        "thread.join(300)\n"
        "pairs = w.load_kernels(cheap)\n"
        "print(thread.is_alive(), all(sig in d.overloads for d, sig in pairs))\n"
    )
    env = {**{k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}, "NUMBA_CACHE_DIR": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[2], env=env,
                         capture_output=True, text=True, check=True, timeout=600)
    assert out.stdout.split() == ["False", "True"]
