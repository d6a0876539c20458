"""Fixtures shared by every test layer, the suite's order, and the numba kernels compiled once."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

import pytest

#: every plan of the suite starts and stops a private server of its own (the default keeps it ten minutes
#: for the next plan into the same folder: a server per test folder would outlive its test); the tests of
#: the kept server set it themselves
os.environ.setdefault("VIEWPLAN_SERVER_KEEP_S", "0")

#: the shared reference parts live beside the repository, never inside it
SHARED_PARTS = Path(__file__).resolve().parents[1].parent / "shared" / "parts"  # tests/ -> repo -> sibling

#: the slowest modules, slowest first (about 2-4 min down to 30 s each on two idle cores). The suite runs
#: on two workers that each take a whole module at a time (``--dist loadfile``, in this order): starting
#: the long ones first and leaving the many short modules to fill in at the end keeps both workers busy
#: to the end. Only the order depends on this list; a module missing from it runs after those listed.
SLOWEST_FIRST = (
    "tests/flows/test_faults.py",
    "tests/flows/test_cluster.py",
    "tests/flows/test_soak.py",
    "tests/flows/test_resume.py",
    "tests/flows/test_plan_flow.py",
    "tests/flows/test_live.py",
    "tests/flows/test_determinism.py",
    "tests/flows/test_inbox.py",
    "tests/flows/test_cli_errors.py",
    "tests/flows/test_fuzz.py",
    "tests/flows/test_robot_flow.py",
    "tests/core/ordering/test_clearance.py",
    "tests/flows/test_size_guard.py",
    "tests/flows/test_compare_flow.py",
    "tests/core/coverage/test_reduction.py",
    "tests/flows/test_step_flow.py",
    "tests/flows/test_stage_cache.py",
    "tests/flows/test_server_ui.py",
    "tests/core/selection/test_selection_methods.py",
    "tests/core/selection/test_localsearch.py",
)


def pytest_collection_modifyitems(session, config, items) -> None:
    """Run the slowest modules first (a stable sort: the order inside a module is kept)."""
    rank = {path: i for i, path in enumerate(SLOWEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::", 1)[0], len(rank)))


def _run_shared(tmp_path_factory) -> Path:
    """A folder shared by this run's xdist workers, and by nothing else.

    A worker's base folder is ``pytest-N/popen-gwK``, so its parent is this run's; without xdist
    the base folder itself is this run's (its parent holds every earlier run's).
    """
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@pytest.fixture(scope="session")
def run_shared_tmp(tmp_path_factory) -> Path:
    """`_run_shared` as a fixture: what one run's workers share (a reference run made once)."""
    return _run_shared(tmp_path_factory)


@pytest.fixture(scope="session", autouse=True)
def numba_kernels_compiled_once(tmp_path_factory):
    """The default plan's numba kernels in numba's on-disk cache before any test runs.

    On a fresh clone the cache is empty: without this, both workers and every planning process
    they start compile the same kernels at once (and a process that exits while its warm-up thread
    is still compiling can die in LLVM). Each kernel is compiled once, under a lock of its own: the
    workers take the list from opposite ends (gw0 from the first, gw1 from the last, and so on), so
    that the two cores compile different kernels (35 s on one core with an empty cache) and each
    then loads the other's from the cache (`viewplan.warmup.warm_kernels`).
    """
    from viewplan.warmup import load_kernels, warm_kernels

    kernels = load_kernels()
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    order = list(range(len(kernels)))
    if worker[2:].isdigit() and int(worker[2:]) % 2:
        order.reverse()
    locks = _run_shared(tmp_path_factory) / "numba-warmup"
    locks.mkdir(exist_ok=True)
    for i in order:
        with open(locks / f"{i}.lock", "w") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            warm_kernels([kernels[i]])


@pytest.fixture(scope="session")
def shared_parts() -> Path:
    """``../shared/parts`` beside the repository; skips the test where it is absent."""
    if not SHARED_PARTS.is_dir():
        pytest.skip(f"../shared/parts not present: {SHARED_PARTS} (reference parts are not part of the repository)")
    return SHARED_PARTS
