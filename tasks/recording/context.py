"""What a stage's logger may read: its own inputs, else the artifacts found through the lineage."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable, Mapping

import rerun as rr

from rerun_blueprints.paths import METHODS
from tasks import store
from tasks.recording._common import Ref, _DEFAULT_FOV_DEG, lineage_params


#: artifacts that stand for others downstream: the top-up's ``candidates`` holds every candidate in the
#: layouts of the ``seeds``, ``poses`` and ``validity`` artifacts (and so does the arm's top-up, ``reach_topup``)
STANDS_FOR: dict[str, tuple[str, ...]] = {"topup": ("seeds", "poses", "validity"),
                                          "reach_topup": ("seeds", "poses", "validity")}


def is_ref(value: Any) -> bool:
    """Whether ``value`` is an artifact reference (``stage``, ``key``, ``path``, ``hash``)."""
    return isinstance(value, Mapping) and {"stage", "key", "path", "hash"} <= value.keys()


def store_of(ref: Ref) -> Path:
    """The store holding an artifact: the folder of ``<stage>-<key>.zarr`` (a run folder's ``artifacts``, resolved)."""
    return Path(ref["path"]).parent


def _tour_selection(refs: Mapping[str, Any]) -> tuple[str, Ref] | None:
    """The selection the tour was built from: ``tour_selection``, else the one in the tour's lineage, else greedy."""
    if "tour_selection" in refs:
        ref = refs["tour_selection"]
        return ref["stage"].removeprefix("select_"), ref
    present = [(m, refs[f"select_{m}"]) for m in METHODS if f"select_{m}" in refs]
    inputs = set(store.read_attrs(refs["tour"]).get("lineage", {}).get("inputs", {}).values())
    for m, ref in present:
        if ref["hash"] in inputs:
            return m, ref
    return present[0] if present else None


# ---------------------------------------------------------------- what a stage can see


class Context:
    """The artifacts a segment logger may read: the stage's own inputs, else found by lineage.

    ``refs`` maps stage names to references (or lists of them: mapped chunks).
    A stage that is not among them is looked up through the lineage: the
    content hashes of the inputs of the known artifacts, transitively, matched
    against the artifacts of the run folder (e.g. the ``seeds`` stage reads only
    ``samples``, whose input is the ``part``).
    """

    def __init__(self, refs: Mapping[str, Any], run_dir: str | Path | None = None) -> None:
        self.refs = {k: v for k, v in refs.items() if v is not None}
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self._index: dict[str, dict] | None = None

    def _artifact_index(self) -> dict[str, dict]:
        """content hash -> {"stage", "key", "path", "hash", "inputs", "params"} of the run folder's artifacts."""
        if self._index is None:
            self._index = {}
            folder = self.run_dir / "artifacts" if self.run_dir is not None else self._guess_store()
            for meta in sorted(folder.glob("*.zarr/zarr.json")) if folder is not None and folder.is_dir() else []:
                try:
                    attrs = json.loads(meta.read_text(encoding="utf-8")).get("attributes", {})
                except (OSError, ValueError):
                    continue
                lin = attrs.get("lineage", {})
                if not attrs.get("viewplan_complete") or "content_hash" not in lin:
                    continue
                self._index[lin["content_hash"]] = {
                    "stage": lin["stage"], "key": lin["key"], "path": str(meta.parent), "hash": lin["content_hash"],
                    "inputs": lin.get("inputs", {}), "params": lin.get("params", {}),
                }
        return self._index

    def _guess_store(self) -> Path | None:
        for v in self.refs.values():
            for r in v if isinstance(v, list) else [v]:
                if is_ref(r):
                    return store_of(r)
        return None

    def _known(self) -> list[Ref]:
        out = []
        for v in self.refs.values():
            out += [r for r in (v if isinstance(v, list) else [v]) if is_ref(r)]
        return out

    def get(self, stage: str) -> Ref | None:
        """The artifact of ``stage`` this context descends from (None if there is none)."""
        value = self.refs.get(stage)
        if is_ref(value):
            return value
        for other, stands in STANDS_FOR.items():
            if stage in stands and is_ref(self.refs.get(other)):
                return self.refs[other]
        if stage == "selection" and self.refs.get("tour_selection") is not None:
            return self.refs["tour_selection"]
        index = self._artifact_index()
        seen: set[str] = set()
        todo = [r["hash"] for r in self._known()]
        while todo:
            h = todo.pop(0)
            if h in seen:
                continue
            seen.add(h)
            a = index.get(h)
            if a is None:
                continue
            if a["stage"] == stage or stage in STANDS_FOR.get(a["stage"], ()):
                return {k: a[k] for k in ("stage", "key", "path", "hash")}
            todo += list(a["inputs"].values())
        if stage == "selection":
            # the method's own artifact holds the same selection (refs built by hand, or older runs)
            chosen = _tour_selection(self.refs) if is_ref(self.refs.get("tour")) else None
            return chosen[1] if chosen else None
        return None

    def fov_deg(self) -> tuple[float, float]:
        """The camera's field of view, from a visibility chunk's criteria (default: the study's)."""
        chunks = self.refs.get("visibility_chunk") or []
        for c in chunks if isinstance(chunks, list) else [chunks]:
            crit = lineage_params(c).get("criteria", {})
            if "fov_h_deg" in crit:
                return float(crit["fov_h_deg"]), float(crit["fov_v_deg"])
        poses = self.get("poses")
        for a in self._artifact_index().values():
            crit = a["params"].get("criteria", {})
            if a["stage"] == "visibility_chunk" and "fov_h_deg" in crit and (poses is None or a["inputs"].get("poses") == poses["hash"]):
                return float(crit["fov_h_deg"]), float(crit["fov_v_deg"])
        return _DEFAULT_FOV_DEG


def with_stages(*stages: str, fn: Callable) -> Callable[[rr.RecordingStream, Ref, Context], None]:
    """A logger that calls ``fn(rec, *those artifacts, ref)`` when every named stage is known."""

    def log(rec: rr.RecordingStream, ref: Ref, ctx: Context) -> None:
        found = [ctx.get(s) for s in stages]
        if all(f is not None for f in found):
            fn(rec, *found, ref)

    return log


