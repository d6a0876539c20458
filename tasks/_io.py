"""Shared readers of artifacts back into core objects (mesh, ray scene, matrix)."""

from __future__ import annotations

import threading
import time
from functools import lru_cache

import numpy as np
import scipy.sparse as sp
import trimesh

from tasks import store
from viewplan.geometry.raycast import PartScene
from viewplan.coverage.reduction import ReducedProblem, concat_ranges

__all__ = ["load_mesh", "load_scene", "load_reduced", "load_measurable", "load_columns", "load_column_faces", "faces_of_units",
           "Stopwatch"]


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


def load_reduced(measurable: store.ArtifactRef) -> ReducedProblem:
    """The reduced coverage problem of a ``visibility`` artifact (elements x viewpoints)."""
    a = store.read_artifact(
        measurable, ["element_indptr", "element_indices", "unit_element", "element_area", "element_unit"]
    )
    e, p = int(a["element_area"].size), int(a["element_indptr"].size - 1)
    data = np.ones(a["element_indices"].size, dtype=bool)
    matrix = sp.csc_array((data, a["element_indices"], a["element_indptr"]), shape=(e, p))
    return ReducedProblem(matrix, a["unit_element"], a["element_area"], a["element_unit"])


def load_measurable(measurable: store.ArtifactRef) -> sp.csc_array:
    """The unreduced (u, p) bool measurability matrix of a ``visibility`` artifact (expanded: small parts);
    its rows are the units (faces, or coverage samples)."""
    return load_reduced(measurable).expand()


#: held while a visibility artifact's column readers are looked up or built: the mask chunks that start
#: together (one a worker) wait for one build instead of each building its own
_READERS_LOCK = threading.Lock()


@lru_cache(maxsize=2)
def _column_reader(path: str, digest: str) -> tuple[ReducedProblem, tuple[np.ndarray, np.ndarray]]:
    red = load_reduced({"stage": "visibility", "path": path, "hash": digest})
    return red, red.element_faces()


def load_columns(measurable: store.ArtifactRef, columns: np.ndarray) -> list[np.ndarray]:
    """The units (faces, or coverage samples) each given viewpoint (column) measures, as index arrays
    (the artifact's matrix read once per process: the mask chunks each read a few columns)."""
    with _READERS_LOCK:
        red, element_faces = _column_reader(measurable["path"], measurable["hash"])
    return red.expand_columns(np.asarray(columns, dtype=np.int64), element_faces)


@lru_cache(maxsize=2)
def _unit_faces(path: str, digest: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``unit_face``, and the units by ``face_unit`` (the order and the sorted values) of a
    ``visibility`` artifact with coverage samples."""
    a = store.read_artifact({"stage": "visibility", "path": path, "hash": digest}, ["unit_face", "face_unit"])
    unit_face, face_unit = np.asarray(a["unit_face"], np.int64), np.asarray(a["face_unit"], np.int64)
    order = np.argsort(face_unit, kind="stable")
    return unit_face, order, face_unit[order]


def load_column_faces(measurable: store.ArtifactRef, columns: np.ndarray) -> list[np.ndarray]:
    """The faces each given viewpoint measures, (m_i,) int64 increasing.

    With coverage samples: the faces of the samples it measures, and every face whose
    largest share (``face_unit``) is one of them (so a face smaller than the spacing,
    with no sample of its own, is in it when its sample is).
    """
    return faces_of_units(measurable, load_columns(measurable, columns))


def faces_of_units(measurable: store.ArtifactRef, cols: list[np.ndarray]) -> list[np.ndarray]:
    """The faces of each list of measured units (`load_column_faces`'s rule), (m_i,) int64 increasing.

    ``measurable`` is the ``visibility`` artifact (its ``unit``, ``unit_face`` and ``face_unit``
    say what a unit is); ``cols`` the units, faces or coverage samples, of each viewpoint.
    """
    if store.read_attrs(measurable)["attrs"].get("unit", "faces") == "faces":
        return [np.unique(np.asarray(c, np.int64)) for c in cols]  # the units are the faces
    with _READERS_LOCK:
        unit_face, order, sorted_units = _unit_faces(measurable["path"], measurable["hash"])
    out = []
    for units in cols:
        lo, hi = np.searchsorted(sorted_units, units, "left"), np.searchsorted(sorted_units, units, "right")
        held = order[concat_ranges(lo, hi)]
        out.append(np.union1d(unit_face[units], held).astype(np.int64))
    return out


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
