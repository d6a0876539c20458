"""Shared readers of artifacts back into core objects (mesh, ray scene, matrix)."""

from __future__ import annotations

import time
from functools import lru_cache

import numpy as np
import scipy.sparse as sp
import trimesh

from tasks import store
from viewplan.raycast import PartScene

__all__ = ["load_mesh", "load_scene", "load_measurable", "Stopwatch"]


@lru_cache(maxsize=4)
def _mesh(path: str, digest: str) -> trimesh.Trimesh:
    a = store.read_artifact({"stage": "part", "path": path, "hash": digest}, ["vertices", "faces"])
    return trimesh.Trimesh(a["vertices"], a["faces"], process=False, validate=False)


def load_mesh(part: store.ArtifactRef) -> trimesh.Trimesh:
    """The cleaned part mesh (mm) of a ``part`` artifact (cached per process)."""
    return _mesh(part["path"], part["hash"])


@lru_cache(maxsize=2)
def _scene(path: str, digest: str) -> PartScene:
    return PartScene(_mesh(path, digest))


def load_scene(part: store.ArtifactRef) -> PartScene:
    """An Open3D ray-casting scene of the part (cached per process)."""
    return _scene(part["path"], part["hash"])


def load_measurable(measurable: store.ArtifactRef) -> sp.csc_array:
    """The (f, p) bool measurability matrix of a ``visibility`` artifact."""
    a = store.read_artifact(measurable, ["indptr", "indices"])
    f = int(store.read_attrs(measurable)["attrs"]["faces"])
    data = np.ones(a["indices"].size, dtype=bool)
    return sp.csc_array((data, a["indices"], a["indptr"]), shape=(f, a["indptr"].size - 1))


class Stopwatch:
    """Wall-clock span of a stage, stored in its artifact's attributes."""

    def __enter__(self) -> "Stopwatch":
        self.started = time.time()
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        self.seconds = time.perf_counter() - self._t0
        self.finished = time.time()

    def attrs(self) -> dict:
        return {"seconds": self.seconds, "started": self.started, "finished": self.finished}
