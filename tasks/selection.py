"""Tasks: viewpoint selection methods over the measurability matrix."""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_measurable, load_mesh
from tasks._prefect import current_key, stage_task
from viewplan.selection import coverage_counts, select_greedy_area

__all__ = ["select_greedy_task"]


def _write_selection(run_dir, stage, key, result, m, area, params, inputs, sw) -> dict:
    counts = coverage_counts(m, result.selected_index)
    arrays = {"selected_index": result.selected_index, "coverage_count": counts}
    arrays.update({f"trace_{k}": np.asarray(v) for k, v in result.trace.items()})
    info = {k: v for k, v in result.info.items() if isinstance(v, (int, float, str, bool)) or v is None}
    ref = store.write_artifact(
        run_dir, stage, key, arrays, params=params, inputs=inputs,
        attrs={"count": int(result.selected_index.size), "covered_area_mm2": float(area[counts > 0].sum()),
               "info": info, **sw.attrs()},
    )
    ref["meta"] = {"count": int(result.selected_index.size), "valid": bool(result.info.get("valid", True))}
    return ref


@stage_task("select_greedy")
def select_greedy_task(run_dir: str, part: dict, measurable: dict) -> dict:
    """Method 1 (greedy area): ``selected_index`` (k,), traces, ``coverage_count`` (f,)."""
    key = current_key()
    m = load_measurable(measurable)
    area = np.asarray(load_mesh(part).area_faces)
    with Stopwatch() as sw:
        result = select_greedy_area(m, area)
    return _write_selection(run_dir, "select_greedy", key, result, m, area, {}, {"part": part["hash"], "measurable": measurable["hash"]}, sw)
