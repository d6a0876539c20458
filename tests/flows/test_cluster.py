"""A real cluster of separate processes on 127.0.0.1.

The session's Prefect server (`flows.server.start_server`, what ``viewplan
server --db DIR`` runs), ``dask scheduler`` and two ``dask worker`` processes
(no nanny, one thread each, so a worker's process id is the one that runs its
tasks), with ``PREFECT_API_URL`` exported to all.  ``viewplan plan
--dask-address`` sends the mapped chunks (visibility, distance rows, masks) to
the workers; every artifact's recording segment names the process that wrote
it.  The run folder and Prefect's results are on this machine's file system,
which every process reads: on several machines that folder must be shared (see
the README's Operations).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tasks.segments import segment_docs
from tests.flows.conftest import SMALL_PLAN, plan_toml
from tests.flows.prefect_server import ROOT, client_env, lineage_hashes, session_server, write_block

pytestmark = pytest.mark.slow

MAPPED = ("visibility_chunk", "distance_rows", "mask_chunk")


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(api_url: str, tmp: Path, name: str, results: Path) -> dict[str, str]:
    """One process's environment: the server, the results folder, its own Prefect home.

    Prefect's results (the cached references) belong to one ``--out`` folder:
    the flow and every worker keep them in ``<out>/.viewplan/results``.
    """
    env = client_env(api_url, extra={
        "PREFECT_HOME": str(tmp / "homes" / name),
        "PREFECT_LOCAL_STORAGE_PATH": str(results),
        "PREFECT_RESULTS_PERSIST_BY_DEFAULT": "true",
        "PYTHONPATH": str(ROOT),
        "VIEWPLAN_QUIET": "1",
    })
    (tmp / "homes" / name).mkdir(parents=True, exist_ok=True)
    return env


class Cluster:
    """``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1."""

    def __init__(self, api_url: str, tmp: Path, results: Path) -> None:
        self.results = results
        dask = str(Path(sys.executable).with_name("dask"))
        self.port = _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.logs = tmp / "cluster-logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen] = {}
        self._start("scheduler", [dask, "scheduler", "--host", "127.0.0.1", "--port", str(self.port), "--no-dashboard"],
                    api_url, tmp)
        for name in ("w1", "w2"):
            self._start(name, [dask, "worker", self.address, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny",
                               "--no-dashboard", "--name", name, "--death-timeout", "60"], api_url, tmp)
        from distributed import Client

        with Client(self.address, timeout=60) as client:
            client.wait_for_workers(2, timeout=90)

    def _start(self, name: str, cmd: list[str], api_url: str, tmp: Path) -> None:
        log = open(self.logs / f"{name}.log", "wb")  # noqa: SIM115 (closed with the process)
        self.procs[name] = subprocess.Popen(cmd, cwd=ROOT, env=_env(api_url, tmp, name, self.results), stdout=log,
                                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        if name == "scheduler":
            deadline = time.monotonic() + 60
            import socket

            while time.monotonic() < deadline:
                with socket.socket() as s:
                    if s.connect_ex(("127.0.0.1", self.port)) == 0:
                        return
                time.sleep(0.1)
            raise RuntimeError("dask scheduler did not start:\n" + (self.logs / "scheduler.log").read_text()[-2000:])

    def worker_pids(self) -> dict[str, int]:
        return {n: p.pid for n, p in self.procs.items() if n != "scheduler"}

    def stop(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs.values():
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()


@pytest.fixture(scope="module")
def server(request):
    return session_server(request.config)


@pytest.fixture(scope="module")
def setup(tmp_path_factory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("cluster-part")
    cfg = d / "plan.toml"
    # the engine, not the density: the small plan's samples, grid, tour and masks (the block's ~120
    # candidates, no small-part floor), in small chunks: a dozen visibility chunks and one task per
    # distance row chunk / mask stop
    cfg.write_text(plan_toml(SMALL_PLAN, {"selection": {"method": "greedy"}, "visibility": {"chunk_viewpoints": 10},
                                          "distances": {"chunk_sources": 2}, "masks": {"chunk_stops": 2}}))
    return write_block(d / "block.stl"), cfg


def _plan(api_url: str, tmp: Path, part: Path, cfg: Path, out: Path, *extra: str, name: str = "cli") -> subprocess.Popen:
    env = _env(api_url, tmp, name, out / ".viewplan" / "results")
    return subprocess.Popen([sys.executable, "-m", "flows.cli", "plan", str(part), "--config", str(cfg), "--out", str(out),
                             *extra], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _finish(proc: subprocess.Popen, timeout_s: float = 300) -> tuple[int, str]:
    out, _ = proc.communicate(timeout=timeout_s)
    return proc.returncode, out


def _run_dir(out: Path) -> Path:
    (run_dir,) = [p for p in out.iterdir() if not p.name.startswith(".") and p.is_dir()]
    return run_dir


def _writers(run_dir: Path, stages=MAPPED) -> dict[str, set[int]]:
    """Stage -> process ids that wrote its artifacts' segments."""
    lineage = json.loads((run_dir / "lineage.json").read_text())
    out: dict[str, set[int]] = {}
    for a in lineage["artifacts"]:
        if a["task"] in stages:
            for doc in segment_docs((run_dir / a["path"]).with_suffix(".rrd")):
                out.setdefault(a["task"], set()).add(int(doc["pid"]))
    return out


def test_plan_on_a_cluster_of_processes_matches_threads_and_survives_a_worker_kill(server, setup, tmp_path):
    part, cfg = setup
    api = server.api_url
    t_start = time.monotonic()
    shared = tmp_path / "dask"  # the --out folder of the cluster's runs, on a file system every process reads
    cluster = Cluster(api, tmp_path, shared / ".viewplan" / "results")
    try:
        pids = cluster.worker_pids()
        # the same plan on the local thread runner (started while the cluster comes up would race for 2 cores)
        local = _plan(api, tmp_path, part, cfg, tmp_path / "local", name="local")
        code, log = _finish(local)
        assert code == 0, log[-3000:]
        reference = _run_dir(tmp_path / "local")
        ref_hashes = lineage_hashes(reference)

        code, log = _finish(_plan(api, tmp_path, part, cfg, shared, "--dask-address", cluster.address, name="dask"))
        assert code == 0, log[-3000:]
        run_dir = _run_dir(shared)
        assert lineage_hashes(run_dir) == ref_hashes and len(ref_hashes) > 20
        writers = _writers(run_dir)
        assert set(writers) == set(MAPPED), writers
        everyone = set().union(*writers.values())
        assert everyone <= set(pids.values()), (writers, pids)  # every mapped chunk ran on a worker
        assert os.getpid() not in everyone
        assert writers["visibility_chunk"] == set(pids.values()), (writers, pids)  # and both workers took part

        # the run folder and the part's artifact store gone (the cached references stay, and are not
        # trusted), then a plan during which one worker is killed while the visibility chunks run
        import shutil

        shutil.rmtree(run_dir)
        shutil.rmtree(shared / ".viewplan" / "artifacts")
        out = shared
        proc = _plan(api, tmp_path, part, cfg, out, "--dask-address", cluster.address, name="killed")
        victim = cluster.procs["w1"]
        artifacts = out / reference.name / "artifacts"
        deadline = time.monotonic() + 180
        killed = False
        while time.monotonic() < deadline and proc.poll() is None and not killed:
            for seg in artifacts.glob("visibility_chunk-*.rrd") if artifacts.is_dir() else []:
                try:
                    if any(d["pid"] == victim.pid for d in segment_docs(seg)):
                        victim.send_signal(signal.SIGKILL)
                        killed = True
                        break
                except Exception:  # noqa: BLE001 (a segment being renamed into place)
                    continue
            time.sleep(0.05)
        assert killed, "worker w1 wrote no visibility chunk before the plan ended"
        victim.wait(timeout=30)
        code, log = _finish(proc)
        resumed = False
        if code != 0:
            # the flow gave up on a task of the dead worker: the cache resumes the plan
            resumed = True
            code, log = _finish(_plan(api, tmp_path, part, cfg, out, "--dask-address", cluster.address, name="resume"))
        assert code == 0, log[-3000:]
        run_dir = _run_dir(out)
        assert lineage_hashes(run_dir) == ref_hashes
        assert (run_dir / "recording.rrd").is_file()
        writers = _writers(run_dir)
        assert writers["visibility_chunk"] <= set(pids.values())
        assert pids["w2"] in writers["distance_rows"] | writers["mask_chunk"]  # the survivor carried on
        print(f"cluster test: {time.monotonic() - t_start:.1f} s, resumed after the kill: {resumed}")
    finally:
        cluster.stop()
