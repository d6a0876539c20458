"""Task: read, check and clean the part, store it as the run's first artifact."""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import Stopwatch
from tasks._prefect import current_key, stage_task
from viewplan.geometry.mesh import load_part

__all__ = ["load_part_task"]


@stage_task("part")
def load_part_task(run_dir: str, part_path: str, file_hash: str, mesh: dict, scan_distance_mm: float) -> dict:
    """Load the part file (``file_hash`` is its sha256, the cache's identity of the part).

    Stores ``vertices`` (v, 3) float64 mm, ``faces`` (f, 3) int64, ``face_area``
    (f,) mm^2, ``face_normal`` (f, 3), ``face_centroid`` (f, 3) mm; the load
    report (what was cleaned or repaired, warnings) is in the attributes.
    """
    key = current_key()
    with Stopwatch() as sw:
        loaded = load_part(
            part_path,
            units=mesh["units"],
            repair=mesh["repair"],
            max_edge_mm=mesh.get("max_edge_mm_resolved"),
            step_linear_tol_mm=mesh["step_linear_tol_mm"],
            step_angular_tol_deg=mesh["step_angular_tol_deg"],
            scan_distance_mm=scan_distance_mm,
            implausible_size=mesh.get("implausible_size", "refuse"),
            footprint_mm=mesh.get("footprint_mm"),
            units_given=mesh.get("units_given", True),
        )
    m = loaded.mesh
    arrays = {
        "vertices": np.asarray(m.vertices, dtype=np.float64),
        "faces": np.asarray(m.faces, dtype=np.int64),
        "face_area": np.asarray(m.area_faces, dtype=np.float64),
        "face_normal": np.asarray(m.face_normals, dtype=np.float64),
        "face_centroid": np.asarray(m.triangles_center, dtype=np.float64),
    }
    ref = store.write_artifact(
        run_dir, "part", key, arrays,
        params={"part_path": part_path, "mesh": mesh, "scan_distance_mm": scan_distance_mm},
        inputs={"file": file_hash},
        attrs={"report": loaded.report, "mesh_hash": loaded.content_hash, "faces": int(len(m.faces)), **sw.attrs()},
    )
    ref["meta"] = {"faces": int(len(m.faces)), "area_mm2": float(m.area)}
    return ref
