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

import ast
import functools
import hashlib
import inspect
import json
import sys
import threading
import uuid
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol

from prefect import task
from prefect.cache_policies import CachePolicy

from tasks import store
from tasks._files import cell_file_hashes

__all__ = ["split_arguments", "cell_file_hashes", "call_key", "current_key", "current_code", "stage_code_version", "stage_task", "ArtifactCachePolicy",
           "StageListener", "add_stage_listener", "remove_stage_listener"]

def _is_ref(value: Any) -> bool:
    return isinstance(value, dict) and {"stage", "key", "path", "hash"} <= value.keys()


def split_arguments(arguments: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, str]]:
    """Separate a task call's arguments into parameters and input hashes.

    ``run_dir`` is neither: it says where, not what.  Every artifact reference is an
    input; a list of references (mapped chunks gathered) gives one input per element,
    ``name[i]``, so the lineage links an assembled artifact to each of its chunks.
    A ``robot`` section stays a parameter, and the files it names (`cell_file_hashes`) are
    inputs too.
    """
    params: dict[str, Any] = {}
    inputs: dict[str, str] = {}
    for name, value in arguments.items():
        if name == "run_dir":
            continue
        if name == "robot" and isinstance(value, Mapping):
            inputs.update(cell_file_hashes(value))
            params[name] = value
        elif _is_ref(value):
            inputs[name] = value["hash"]
        elif isinstance(value, (list, tuple)) and value and all(_is_ref(v) for v in value):
            inputs.update({f"{name}[{i}]": v["hash"] for i, v in enumerate(value)})
        else:
            params[name] = value
    return params, inputs


_PROJECT_PACKAGES = ("viewplan", "tasks")
_ALWAYS = ("tasks.store", "tasks._prefect", "tasks._io")


_ROOT = Path(__file__).resolve().parents[1]


def _module_file(name: str) -> Path | None:
    base = _ROOT.joinpath(*name.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _parse_imports(name: str, path: Path, source: bytes) -> frozenset[str]:
    """Project names imported anywhere in one module's source (its import statements, read by `ast`):
    modules, and ``module.name`` for every name taken from one (which may be a module or not)."""
    out: set[str] = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                parts = package.split(".")
                parts = parts[: len(parts) - (node.level - 1)] if node.level > 1 else parts
                mod = ".".join(p for p in [*parts, mod] if p)
            names = [mod] + [f"{mod}.{a.name}" for a in node.names]
        else:
            continue
        out.update(n for n in names if n.split(".")[0] in _PROJECT_PACKAGES)
    return frozenset(out)


#: where the parsed imports of the project's modules are kept between processes, keyed by each
#: source's content hash (so an edited module is parsed again); unwritable: parsed in every process
_IMPORTS_CACHE = _ROOT / "tasks" / "__pycache__" / "viewplan-project-imports.json"
_imports_cache: dict[str, list[str]] | None = None
_imports_cache_dirty = False
#: module -> the cache key of its source as this process read it
_keys: dict[str, str] = {}


def _cached_imports() -> dict[str, list[str]]:
    global _imports_cache
    if _imports_cache is None:
        try:
            loaded = json.loads(_IMPORTS_CACHE.read_text(encoding="utf-8"))
            _imports_cache = loaded if isinstance(loaded, dict) else {}
        except (OSError, ValueError):
            _imports_cache = {}
    return _imports_cache


def _save_cached_imports(current: Mapping[str, str]) -> None:
    """Write the cache back, keeping only the entries of sources as they are now (``current``:
    cache key of each module read by this process; others kept as they were)."""
    global _imports_cache_dirty
    if not _imports_cache_dirty:
        return
    cache = _cached_imports()
    # an entry of a module this process read, under another content hash than the one read, is stale
    keep = {k: v for k, v in cache.items() if current.get(k.partition("@")[0], k) == k}
    try:
        _IMPORTS_CACHE.parent.mkdir(parents=True, exist_ok=True)
        tmp = _IMPORTS_CACHE.with_name(f".{_IMPORTS_CACHE.name}.{uuid.uuid4().hex}")
        tmp.write_text(json.dumps(keep, sort_keys=True), encoding="utf-8")
        tmp.replace(_IMPORTS_CACHE)
    except OSError:
        pass
    _imports_cache_dirty = False


@functools.lru_cache(maxsize=None)
def _project_imports(name: str, path: Path) -> frozenset[str]:
    """Project modules imported anywhere in a module's source (static, so independent of run state).

    Parsed once per source content: every stage's code version walks the same modules (about
    1,500 parses a plan otherwise), and a process finds the parses of earlier ones on disk.
    """
    global _imports_cache_dirty
    source = path.read_bytes()
    key = f"{name}@{hashlib.sha256(source).hexdigest()[:20]}"
    _keys[name] = key
    cache = _cached_imports()
    names = cache.get(key)
    if not isinstance(names, list):
        names = cache[key] = sorted(_parse_imports(name, path, source))
        _imports_cache_dirty = True
    # which of the names are modules is decided by the files there now, never by the cache
    return frozenset(n for n in names if _module_file(n) is not None)


#: CPython 3.11's parser is not safe to enter from two threads at once ("AST constructor
#: recursion depth mismatch"): stages started side by side compute their code versions in turn
_AST_LOCK = threading.Lock()


def stage_code_version(module_name: str) -> str:
    """See `_stage_code_version`; computed once per module, one thread at a time."""
    with _AST_LOCK:
        return _stage_code_version(module_name)


@functools.lru_cache(maxsize=None)
def _stage_code_version(module_name: str) -> str:
    """Version of the code one stage runs: its task module and every project module it imports.

    Found by reading the sources' import statements (transitively), so it does
    not depend on what happens to be imported at run time.  A change in one
    stage's algorithm invalidates that stage (and, through the content hashes of
    its outputs, what they feed), not the whole cache.
    """
    import viewplan

    seen: dict[str, Path] = {}
    todo = [module_name, *_ALWAYS]
    while todo:
        name = todo.pop()
        path = _module_file(name)
        if name in seen or path is None:
            continue
        seen[name] = path
        todo.extend(_project_imports(name, path) - seen.keys())
    _save_cached_imports(_keys)
    h = hashlib.sha256(viewplan.__version__.encode())
    for name in sorted(seen):
        h.update(name.encode())
        h.update(seen[name].read_bytes())
    return f"{viewplan.__version__}+{h.hexdigest()[:12]}"



def _clear_code_versions() -> None:
    """Forget the code versions and the parsed imports (tests that edit a module's source)."""
    global _imports_cache
    _stage_code_version.cache_clear()
    _project_imports.cache_clear()
    _imports_cache = None
    _keys.clear()


stage_code_version.cache_clear = _clear_code_versions  # type: ignore[attr-defined]

def call_key(stage: str, arguments: Mapping[str, Any], code: str | None = None) -> str:
    """The artifact key of one stage call."""
    params, inputs = split_arguments(arguments)
    return store.stage_key(stage, params, inputs, code)


class ArtifactCachePolicy(CachePolicy):
    """Cache key = artifact key, valid only while that artifact is intact."""

    def __init__(self, stage: str, module: str) -> None:
        super().__init__()
        self.stage = stage
        self.module = module

    def compute_key(self, task_ctx, inputs: dict[str, Any], flow_parameters: dict[str, Any], **kwargs: Any) -> str | None:
        key = call_key(self.stage, inputs, stage_code_version(self.module))
        run_dir = inputs.get("run_dir")
        if run_dir is None:
            return None
        path = store.artifact_path(run_dir, self.stage, key)
        lineage_ok = False
        if path.is_dir():
            try:
                attrs = store.read_attrs({"path": str(path)})
                digest = attrs.get("lineage", {}).get("content_hash")
                ref = {"stage": self.stage, "key": key, "path": str(path), "hash": digest}
                # re-hash the arrays unless no file changed since they were last verified
                quick = digest is not None and store.unchanged_since_verified(ref)
                lineage_ok = digest is not None and store.verify_artifact(ref, deep=not quick)
                if lineage_ok and not quick:
                    store.record_stat(ref)
            except Exception:
                lineage_ok = False
        # the cached result is a reference naming a path in this part's store: two stores with
        # the same inputs (one part's bytes under two names) must not share it; the run folders
        # of one part's configurations share one store, and so their results
        folder = store.hash_bytes(str(store.artifacts_dir(Path(run_dir).expanduser())).encode())[:8]
        base = f"{self.stage}-{key}-{folder}"
        if lineage_ok:
            _tell_listeners("stage_cached", self.stage, inputs, ref)
            return base
        # artifact missing or damaged: if a cached reference to it exists, a key nobody has
        # cached forces a recompute (which rewrites the same artifact); otherwise compute
        # under the base key so that the next run finds it
        store_ = getattr(task_ctx, "result_store", None)
        try:
            recorded = bool(store_ is not None and store_.exists(base))
        except Exception:
            recorded = True
        return f"{base}-redo-{uuid.uuid4().hex}" if recorded else base


class StageListener(Protocol):
    """What hears of every stage call in a process (`tasks.segments` is one: it writes and shows
    the stage's recording segment).  A listener catches its own errors: it never fails a stage."""

    def stage_finished(self, stage: str, arguments: Mapping[str, Any], result: Any) -> None: ...

    def stage_cached(self, stage: str, arguments: Mapping[str, Any], ref: dict) -> None: ...


#: the listeners of this process, filled by the flows (and, on Dask workers, by their worker plugin):
#: the stages never import them, so the recording code is no input of any stage's code version
_LISTENERS: list[StageListener] = []
_LISTENERS_LOCK = threading.Lock()


def add_stage_listener(listener: StageListener) -> None:
    """Tell ``listener`` of every stage that finishes or is found cached in this process (idempotent)."""
    with _LISTENERS_LOCK:
        if all(existing is not listener for existing in _LISTENERS):
            _LISTENERS.append(listener)


def remove_stage_listener(listener: StageListener) -> None:
    """Stop telling ``listener`` (no error if it was not listening)."""
    with _LISTENERS_LOCK:
        _LISTENERS[:] = [existing for existing in _LISTENERS if existing is not listener]


def _tell_listeners(name: str, *args: Any) -> None:
    """Tell every listener that a stage finished (``stage_finished``) or was found cached (``stage_cached``)."""
    with _LISTENERS_LOCK:
        listeners = list(_LISTENERS)
    for listener in listeners:
        getattr(listener, name)(*args)


def stage_task(stage: str, *, retries: int = 0, **task_kwargs: Any) -> Callable:
    """Decorate a stage function as a cached Prefect task named after its stage."""

    def wrap(fn: Callable) -> Callable:
        signature = inspect.signature(fn)

        @functools.wraps(fn)
        def body(*args: Any, **kwargs: Any) -> Any:
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()
            code = stage_code_version(fn.__module__)
            params, inputs = split_arguments(bound.arguments)
            call = store.StageCall(stage, store.stage_key(stage, params, inputs, code), code, params, inputs)
            with store.stage_call(call):
                result = fn(*args, **kwargs)
            _tell_listeners("stage_finished", stage, bound.arguments, result)
            return result

        # importable under its own name, so that Dask pickles it by reference
        body.__name__ = body.__qualname__ = f"{fn.__name__}__body"
        setattr(sys.modules[fn.__module__], body.__name__, body)
        return task(
            body,
            name=stage,
            cache_policy=ArtifactCachePolicy(stage, fn.__module__),
            persist_result=True,
            result_serializer="json",
            retries=retries,
            retry_delay_seconds=1,
            **task_kwargs,
        )

    return wrap


def _call() -> store.StageCall:
    call = store.current_call()
    if call is None:
        raise LookupError("no stage call is being executed (call the task, or its .fn, of a stage_task)")
    return call


def current_key() -> str:
    """The artifact key of the stage call being executed (set by `stage_task`)."""
    return _call().key


def current_code() -> str:
    """The code version of the stage call being executed (set by `stage_task`)."""
    return _call().code


def run_logger():
    """Prefect's run logger inside a run, the module logger outside (e.g. ``task.fn`` in tests)."""
    import logging

    from prefect import get_run_logger
    from prefect.exceptions import MissingContextError

    try:
        return get_run_logger()
    except MissingContextError:
        return logging.getLogger("viewplan")
