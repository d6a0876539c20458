"""The Dask path (prefect-dask on a LocalCluster on loopback) gives the same plan as the local path."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


def _hashes(run_dir: Path) -> dict[str, str]:
    lineage = json.loads((run_dir / "lineage.json").read_text())
    return {a["path"]: a["content_hash"] for a in lineage["artifacts"]}


@pytest.mark.slow
def test_dask_cluster_gives_the_same_plan(tmp_path, prefect_harness, demo_part):
    distributed = pytest.importorskip("distributed")
    from flows.plan import plan_part_for
    from viewplan.config import PlanConfig

    config = PlanConfig().updated(visibility={"chunk_viewpoints": 128})
    local = plan_part_for(config)(part=str(demo_part), config=config, out_dir=str(tmp_path / "local"))

    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1", scheduler_port=0, dashboard_address=None
    ) as cluster:
        on_dask = config.updated(execution={"dask_address": cluster.scheduler_address})
        remote = plan_part_for(on_dask)(part=str(demo_part), config=on_dask, out_dir=str(tmp_path / "dask"))

    assert remote["method1_count"] == local["method1_count"]
    assert remote["valid_viewpoints"] == local["valid_viewpoints"]
    a, b = _hashes(Path(local["run_dir"])), _hashes(Path(remote["run_dir"]))
    assert a == b and len(a) > 8
