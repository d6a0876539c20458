"""Task: the weighted selection, greedy by PSO-weighted PCA features (the study's Method 2, 3.2.2.2).

In its own module so that its cache code version covers `viewplan.selection.weighted`
(and `viewplan.selection.features`) but not the annealing or the set cover.
"""

from __future__ import annotations

import numpy as np

from tasks._io import Stopwatch, load_mesh, load_reduced
from viewplan.coverage.reduction import quantize_area
from tasks._prefect import current_key, stage_task
from tasks import store
from tasks.selection import _write_selection, read_face_unit
from viewplan.selection.weighted import select_weighted

__all__ = ["select_weighted_task"]


@stage_task("select_weighted")
def select_weighted_task(run_dir: str, part: dict, measurable: dict, weighted: dict, seed: int, units: dict | None = None) -> dict:
    """The weighted selection's ``selected_index`` (k,) in pick order, ``coverage_count`` (f,) and traces.

    Parameters
    ----------
    run_dir : the run folder
    part, measurable : the ``part`` and ``visibility`` artifacts
    weighted : `viewplan.config.WeightedConfig` as a dict (``evaluations``, ``workers``)
    seed : the plan's random seed

    Returns
    -------
    dict : reference of ``select_weighted``; traces ``cost`` (e,) and ``best_cost`` (e,)
        per evaluation, ``weight_<feature>`` (e,), and the best run's
        ``area_added``, ``missing_area``, ``score``, ``feature_<feature>`` (k,);
        attributes also hold the best ``weights``.
    """
    key = current_key()
    red = load_reduced(measurable)
    triangles, area = _unit_shapes(part, units)
    with Stopwatch() as sw:
        result = select_weighted(
            red.matrix, area, triangles=triangles, face_row=red.face_element,
            evaluations=int(weighted["evaluations"]),
            workers=int(weighted.get("workers", 2)), seed=seed,
        )
    return _write_selection(
        run_dir, "select_weighted", key, result, red, {"weighted": weighted, "seed": seed},
        {"part": part["hash"], "measurable": measurable["hash"]}, sw,
        extra={"weights": [float(w) for w in result.info["weights"]]}, face_unit=read_face_unit(measurable),
    )


def _unit_shapes(part: dict, units: dict | None) -> tuple[np.ndarray, np.ndarray]:
    """The units' shapes for the PCA features: (u, 3, 3) triangles and (u,) quantized areas.

    Faces are their triangles; a coverage sample is a point mass (a triangle with its three
    corners at the sample: its moments are its area at that point), carrying its area share.
    """
    if units is None:
        mesh = load_mesh(part)
        return np.asarray(mesh.triangles), quantize_area(np.asarray(mesh.area_faces))
    u = store.read_artifact(units, ["point", "area"])
    point = np.asarray(u["point"], dtype=np.float64)
    return np.repeat(point[:, None, :], 3, axis=1), quantize_area(np.asarray(u["area"], dtype=np.float64))
