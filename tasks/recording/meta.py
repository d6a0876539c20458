"""Recording of the run's facts: the ``meta/summary`` document `viewplan audit` reads back."""

from __future__ import annotations

import json
from typing import Any, Mapping

import rerun as rr

from tasks import store
from tasks.recording._common import _attrs


#: a TextDocument with the run's facts as JSON (`log_meta`); belongs in `Paths` once that file is open again
META_SUMMARY = "meta/summary"
_TIMING_ATTRS = frozenset({"started", "finished", "seconds"})


def _small(value: Any) -> bool:
    if isinstance(value, (bool, int, float, str)) or value is None:
        return True
    return isinstance(value, dict) and all(isinstance(v, (bool, int, float, str)) or v is None for v in value.values())


def log_meta(rec: rr.RecordingStream, refs: Mapping[str, Any]) -> None:
    """The run's facts as a static JSON TextDocument at ``meta/summary``, for `viewplan audit`.

    ``artifacts``: stage -> list of ``{"key", "hash"}`` of every artifact recorded
    (so an audit can tell that the recording was made from exactly the run's
    artifacts); ``counts``: stage -> its artifact's small scalar attributes (no
    timings); ``code_version``.
    """
    artifacts: dict[str, list[dict]] = {}
    counts: dict[str, dict] = {}
    for name in sorted(refs):
        items = refs[name] if isinstance(refs[name], list) else [refs[name]]
        items = [r for r in items if isinstance(r, Mapping) and {"key", "hash", "path"} <= r.keys()]
        if not items:
            continue
        artifacts[name] = [{"key": r["key"], "hash": r["hash"]} for r in items]
        if len(items) == 1:
            attrs = _attrs(items[0])
            counts[name] = {k: v for k, v in sorted(attrs.items()) if k not in _TIMING_ATTRS and not k.endswith("seconds") and _small(v)}
    doc = {"artifacts": artifacts, "counts": counts, "code_version": store.code_version()}
    rec.log(META_SUMMARY, rr.TextDocument(json.dumps(doc, indent=1, sort_keys=True)), static=True, strict=True)
