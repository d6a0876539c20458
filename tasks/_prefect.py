"""How every stage becomes a cached Prefect task.

A stage task's arguments are ``run_dir`` (where artifacts live), artifact
references (dicts with ``stage``, ``key``, ``path``, ``hash``) and plain JSON-able
parameters.  Its cache key is the artifact's input address (stage, parameters,
input hashes, code version: `tasks.store.stage_key`), and is only offered while
the artifact it names exists, is complete and matches its content hash; a
deleted, truncated or edited artifact therefore recomputes instead of crashing.
Results are references, persisted as JSON (never pickles).
"""

from __future__ import annotations

import contextvars
import functools
import inspect
import uuid
from typing import Any, Callable, Mapping

from prefect import task
from prefect.cache_policies import CachePolicy

from tasks import store

__all__ = ["split_arguments", "call_key", "current_key", "stage_task", "ArtifactCachePolicy"]

_KEY: contextvars.ContextVar[str] = contextvars.ContextVar("viewplan_stage_key")


def _is_ref(value: Any) -> bool:
    return isinstance(value, dict) and {"stage", "key", "path", "hash"} <= value.keys()


def split_arguments(arguments: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, str]]:
    """Separate a task call's arguments into parameters and input hashes.

    ``run_dir`` is neither: it says where, not what.  A list of references
    (mapped chunks gathered) counts as one input whose hash joins theirs.
    """
    params: dict[str, Any] = {}
    inputs: dict[str, str] = {}
    for name, value in arguments.items():
        if name == "run_dir":
            continue
        if _is_ref(value):
            inputs[name] = value["hash"]
        elif isinstance(value, (list, tuple)) and value and all(_is_ref(v) for v in value):
            inputs[name] = store.hash_bytes("".join(v["hash"] for v in value).encode())
        else:
            params[name] = value
    return params, inputs


def call_key(stage: str, arguments: Mapping[str, Any]) -> str:
    """The artifact key of one stage call."""
    params, inputs = split_arguments(arguments)
    return store.stage_key(stage, params, inputs)


class ArtifactCachePolicy(CachePolicy):
    """Cache key = artifact key, valid only while that artifact is intact."""

    def __init__(self, stage: str) -> None:
        super().__init__()
        self.stage = stage

    def compute_key(self, task_ctx, inputs: dict[str, Any], flow_parameters: dict[str, Any], **kwargs: Any) -> str | None:
        key = call_key(self.stage, inputs)
        run_dir = inputs.get("run_dir")
        if run_dir is None:
            return None
        path = store.artifact_path(run_dir, self.stage, key)
        lineage_ok = False
        if path.is_dir():
            try:
                attrs = store.read_attrs({"path": str(path)})
                digest = attrs.get("lineage", {}).get("content_hash")
                lineage_ok = digest is not None and store.verify_artifact(
                    {"stage": self.stage, "key": key, "path": str(path), "hash": digest}, deep=True
                )
            except Exception:
                lineage_ok = False
        if lineage_ok:
            return f"{self.stage}-{key}"
        # missing or damaged: a key nobody has cached forces a recompute
        return f"{self.stage}-{key}-redo-{uuid.uuid4().hex}"


def stage_task(stage: str, *, retries: int = 0, **task_kwargs: Any) -> Callable:
    """Decorate a stage function as a cached Prefect task named after its stage."""

    def wrap(fn: Callable) -> Callable:
        signature = inspect.signature(fn)

        @functools.wraps(fn)
        def body(*args: Any, **kwargs: Any) -> Any:
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()
            token = _KEY.set(call_key(stage, bound.arguments))
            try:
                return fn(*args, **kwargs)
            finally:
                _KEY.reset(token)

        return task(
            body,
            name=stage,
            cache_policy=ArtifactCachePolicy(stage),
            persist_result=True,
            result_serializer="json",
            retries=retries,
            retry_delay_seconds=1,
            **task_kwargs,
        )

    return wrap


def current_key() -> str:
    """The artifact key of the stage call being executed (set by `stage_task`)."""
    return _KEY.get()
