"""The run folder's files without numpy, Zarr or Prefect: hashes, stat signatures, atomic writes, and
the encoding of its images on threads (`encoded`).

What the store (`tasks.store`), the cache policy (`tasks._prefect`) and the run's files
(`tasks.report`) share, kept here so that the command line can check a finished plan's
record (`tasks.plan_record`) without importing the array and orchestration stacks.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import uuid
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping

__all__ = ["hash_bytes", "hash_file", "file_hash", "tree_digest", "cell_file_hashes", "artifacts_dir", "stat_signature", "record_stat",
           "unchanged_since_verified", "atomic_write_bytes", "atomic_write_text", "encoded", "ENCODE_THREADS"]

#: threads that encode a run's images (PNG, JPEG): Pillow's encoders release Python's lock, so the
#: encodings of the stops' masks and views run side by side (measured: 2 threads on 2 cores, twice as fast)
ENCODE_THREADS = max(1, min(4, os.cpu_count() or 1))


def encoded(encode: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
    """``encode(item)`` of every item, in their order, encoded on `ENCODE_THREADS` threads; each result
    comes as soon as it and the ones before it are done (the same results as a loop)."""
    items = list(items)
    if ENCODE_THREADS == 1 or len(items) < 2:
        yield from map(encode, items)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(ENCODE_THREADS, thread_name_prefix="encode") as pool:
        yield from pool.map(encode, items)


def hash_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def hash_file(path: str | Path) -> str:
    """sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def tree_digest(root: Path, folders: tuple[str, ...], *, suffix: str = "") -> str:
    """sha256 (hex) of viewplan's version and every file under ``root/<folder>`` whose name ends with
    ``suffix`` (its path relative to ``root`` and its bytes), ``__pycache__`` left out, in path order."""
    import viewplan

    h = hashlib.sha256(viewplan.__version__.encode())
    for folder in folders:
        paths = [Path(d) / f for d, _dirs, files in os.walk(root / folder) for f in files
                 if f.endswith(suffix) and "__pycache__" not in Path(d).relative_to(root).parts]
        for path in sorted(paths):
            h.update(path.relative_to(root).as_posix().encode() + b"\0")
            h.update(path.read_bytes())
    return h.hexdigest()


@functools.lru_cache(maxsize=64)
def _file_hash(path: str, mtime_ns: int, size: int) -> str:
    return hash_file(path)


def file_hash(path: Path) -> str:
    """Content hash of a file (memoised on its path, mtime and size); "missing" where it is not there."""
    try:
        st = path.stat()
    except OSError:
        return "missing"
    return _file_hash(str(path), st.st_mtime_ns, st.st_size)


_MESH_URI = re.compile(r"""filename\s*=\s*["']([^"']+)["']""")


def cell_file_hashes(robot: Mapping[str, Any]) -> dict[str, str]:
    """Input hashes of the files a ``[robot]`` section names: its URDF and each cell object's mesh.

    The section names files by path; their contents are inputs of every stage that reads them,
    so an edited URDF, link mesh or fixture recomputes those stages instead of reading a plan
    made with the old cell.  The URDF's hash covers its text and every mesh file it references
    (``filename="..."``, resolved as the loader resolves them); a ``.xacro``'s includes are not
    followed.
    """
    out: dict[str, str] = {}
    urdf = robot.get("urdf")
    if urdf:
        from viewplan.robot.urdf import resolve_mesh_path

        path = Path(urdf)
        h = hashlib.sha256(file_hash(path).encode())
        try:
            text = path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            text = ""
        package_paths = tuple(Path(p) for p in robot.get("package_paths") or ())
        for uri in sorted(set(_MESH_URI.findall(text))):
            mesh = resolve_mesh_path(uri, path, package_paths)
            h.update(f"{uri}={file_hash(mesh) if mesh is not None else 'missing'}".encode())
        out["robot.urdf"] = h.hexdigest()
    for i, obj in enumerate(robot.get("objects") or ()):
        if isinstance(obj, Mapping) and obj.get("mesh"):
            out[f"robot.objects[{i}]"] = file_hash(Path(obj["mesh"]))
    return out


def artifacts_dir(run_dir: str | Path) -> Path:
    """The folder of a run folder's artifacts, resolved: ``<run>/artifacts`` is a link to the part's
    store shared by every configuration of the part (`tasks.report.prepare_run`)."""
    return (Path(run_dir) / "artifacts").resolve()


def _stat_path(path: Path) -> Path:
    return path.with_name(path.name + ".stat")


def stat_signature(path: Path) -> str:
    """Names, sizes and modification times of every file of a Zarr group, hashed."""
    h = hashlib.sha256()
    for f in sorted(path.rglob("*")):
        if f.is_file():
            st = f.stat()
            h.update(f"{f.relative_to(path).as_posix()}:{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()


def record_stat(ref: Mapping[str, Any]) -> None:
    """Remember the files of a verified artifact, so that `unchanged_since_verified` can skip re-hashing."""
    path = Path(ref["path"])
    tmp = _stat_path(path).with_suffix(f".{uuid.uuid4().hex[:8]}.tmp")
    tmp.write_text(json.dumps({"hash": ref["hash"], "files": stat_signature(path)}))
    os.replace(tmp, _stat_path(path))


def unchanged_since_verified(ref: Mapping[str, Any]) -> bool:
    """Whether no file of the artifact changed (name, size, mtime) since it was last verified.

    Any edit, truncation, deletion or addition changes the signature; then the
    caller re-hashes the arrays (`tasks.store.verify_artifact` with ``deep=True``).
    """
    path = Path(ref["path"])
    try:
        saved = json.loads(_stat_path(path).read_text())
    except (OSError, ValueError):
        return False
    return saved.get("hash") == ref["hash"] and saved.get("files") == stat_signature(path)


def atomic_write_bytes(path: Path, data: bytes, *, skip_unchanged: bool = False) -> None:
    """Write beside, then rename: a reader sees the old file or the new one, never half.

    The temporary file has a name of its own, so two plans writing into one run folder at once
    never share a half-written file; ``skip_unchanged`` leaves a file that already holds ``data``.
    """
    path = Path(path)
    if skip_unchanged and path.is_file() and path.read_bytes() == data:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)  # a full disk leaves no half-written file behind


def atomic_write_text(path: Path, text: str) -> None:
    """`atomic_write_bytes` of UTF-8 text."""
    atomic_write_bytes(path, text.encode("utf-8"))
