"""Lineage is derived from a stage call's own arguments, never listed by hand; cache keys are per run folder."""

from __future__ import annotations

import numpy as np
import pytest

from tasks import store
from tasks._prefect import ArtifactCachePolicy, current_key, stage_code_version, stage_task


def _ref(run_dir, stage: str, value: int) -> dict:
    key = store.stage_key(stage, {"v": value}, {})
    return store.write_artifact(run_dir, stage, key, {"x": np.array([value])}, params={"v": value}, inputs={})


@stage_task("lineage_probe")
def probe_task(run_dir: str, source: dict, chunks: list[dict], n: int) -> dict:
    # no params= or inputs=: the call's own arguments are the lineage
    return store.write_artifact(run_dir, "lineage_probe", current_key(), {"y": np.arange(n)})


def test_every_reference_argument_is_an_input(tmp_path):
    run = str(tmp_path)
    source, c0, c1 = _ref(run, "a", 1), _ref(run, "b", 2), _ref(run, "b", 3)
    ref = probe_task.fn(run, source, [c0, c1], 4)
    lineage = store.read_attrs(ref)["lineage"]
    assert lineage["inputs"] == {"source": source["hash"], "chunks[0]": c0["hash"], "chunks[1]": c1["hash"]}
    assert lineage["params"] == {"n": 4}
    assert lineage["code_version"] == stage_code_version(__name__)
    # the lineage holds exactly what the key hashes: the key can be recomputed from it
    assert store.stage_key("lineage_probe", lineage["params"], lineage["inputs"], lineage["code_version"]) == ref["key"]


def test_no_stage_call_outside_a_task():
    with pytest.raises(LookupError, match="no stage call"):
        current_key()
    assert store.current_call() is None


def test_cache_keys_differ_between_run_folders(tmp_path):
    """One part's bytes under two names (two run folders): each folder caches references to its own artifacts."""
    a, b = tmp_path / "a", tmp_path / "b"
    policy = ArtifactCachePolicy("lineage_probe", __name__)
    ka = policy.compute_key(None, {"run_dir": str(a), "n": 1}, {})
    kb = policy.compute_key(None, {"run_dir": str(b), "n": 1}, {})
    assert ka != kb and ka.startswith("lineage_probe-") and kb.startswith("lineage_probe-")
    assert ka == policy.compute_key(None, {"run_dir": str(a), "n": 1}, {})
