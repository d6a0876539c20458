"""Task: the coverage samples of the part (``coverage.unit = "samples"``), the unit every later stage covers."""

from __future__ import annotations

import threading

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_mesh
from tasks._prefect import current_key, run_logger, stage_task
from tasks.progress import Progress
from viewplan.coverage.samples import sample_coverage
from viewplan.coverage.visibility import build_face_blocks

__all__ = ["sample_coverage_task", "read_units", "measure_blocks"]


@stage_task("coverage_samples")
def sample_coverage_task(run_dir: str, part: dict, spacing_mm: float, curved_mm: float, turn_deg: float,
                         seed: int) -> dict:
    """Blue-noise samples ``spacing_mm`` apart, ``curved_mm`` where the normal turns by ``turn_deg``
    (`viewplan.coverage.samples.sample_coverage`).

    Arrays: ``point`` (s, 3) mm, ``normal`` (s, 3), ``face`` (s,), ``area`` (s,) mm^2,
    ``face_unit`` (f,), and the face-sample area weights ``face_indptr`` (f+1,),
    ``face_sample`` (w,), ``face_weight`` (w,) mm^2.
    """
    mesh = load_mesh(part)
    bar = Progress("coverage samples", 1000, unit="per mille (est.)", stage="coverage_samples", run_dir=run_dir,
                   since_start=True)
    share = np.zeros(1)  # the share of the estimated work done, written as the sampling runs
    with Stopwatch() as sw, bar:
        with bar.polling(lambda: (int(share[0] * bar.total), None)):
            s = sample_coverage(mesh, spacing_mm, curved_spacing_mm=curved_mm, turn_deg=turn_deg, seed=seed,
                                share=share)
        bar.finish()
    density = s.count / float(mesh.area)
    run_logger().info("%d coverage samples %.3g mm apart (%.3g mm where the surface turns; %.3g per mm^2), %.2f s",
                      s.count, spacing_mm, curved_mm, density, sw.seconds)
    arrays = {"point": s.point, "normal": s.normal, "face": s.face, "area": s.area, "face_unit": s.face_unit,
              "face_indptr": s.face_indptr, "face_sample": s.face_sample, "face_weight": s.face_weight}
    ref = store.write_artifact(
        run_dir, "coverage_samples", current_key(), arrays,
        attrs={"count": s.count, "spacing_mm": float(spacing_mm), "curved_spacing_mm": float(curved_mm), "dense": s.dense, "density_per_mm2": density,
               **sw.attrs()},
        chunks={"face_sample": (1 << 20,), "face_weight": (1 << 20,)},
    )
    ref["meta"] = {"count": s.count, "spacing_mm": float(spacing_mm), "curved_spacing_mm": float(curved_mm)}
    measure_blocks(part, ref)
    return ref


_BLOCKS: dict[str, object] = {}
_BLOCKS_LOCK = threading.Lock()


def measure_blocks(part: dict, units: dict | None):
    """The blocks of what a viewpoint measures (faces, or with ``units`` the coverage samples:
    `viewplan.coverage.visibility.build_face_blocks`), built once per process; safe under the
    thread runner.  The coverage samples' stage builds them as it ends, beside the candidates, so
    that the visibility chunks find them (on CTC-01 they took the first chunk's first 1.3 s)."""
    name = part["hash"] + ("" if units is None else units["hash"])
    with _BLOCKS_LOCK:
        if name not in _BLOCKS:
            _BLOCKS.clear()
            if units is None:
                mesh = load_mesh(part)
                _BLOCKS[name] = build_face_blocks(mesh.triangles_center, mesh.face_normals)
            else:
                u = read_units(part, units)
                _BLOCKS[name] = build_face_blocks(u["point"], u["normal"], face=u["face"])
        return _BLOCKS[name]


def read_units(part: dict, units: dict | None, mesh=None) -> dict:
    """What a viewpoint measures, as arrays: ``point`` (u, 3), ``normal`` (u, 3), ``face`` (u,), ``area`` (u,).

    ``units`` None: the part's faces by their centroids (the study's rule); else the
    ``coverage_samples`` artifact.
    """
    if units is None:
        mesh = load_mesh(part) if mesh is None else mesh
        f = len(mesh.faces)
        return {"point": np.asarray(mesh.triangles_center), "normal": np.asarray(mesh.face_normals),
                "face": np.arange(f, dtype=np.int64), "area": np.asarray(mesh.area_faces, dtype=np.float64)}
    return store.read_artifact(units, ["point", "normal", "face", "area"])
