"""Task: the greedy selection by area added (the study's the greedy selection, 3.2.2.1).

In its own module, like every selection method, so that its cache code version covers
`viewplan.selection.greedy` and the shared artifact layout of `tasks.selection`, not
the other methods' algorithms.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_reduced
from tasks._prefect import current_key, stage_task
from tasks.selection import _write_selection, read_face_unit
from viewplan.selection.greedy import SelectionResult, select_greedy

__all__ = ["read_greedy_result", "select_greedy_task"]


def read_greedy_result(greedy: Mapping[str, Any]) -> SelectionResult:
    """The greedy selection's result back from its artifact (what the annealing and the exact cover start from)."""
    a = store.read_artifact(greedy, ["selected_index", "trace_area_added", "trace_missing_area"])
    k = int(a["selected_index"].size)
    return SelectionResult(
        selected_index=a["selected_index"].astype(np.int64),
        trace={"area_added": a["trace_area_added"], "missing_area": a["trace_missing_area"]},
        info={"count": k, "valid": True},
    )


@stage_task("select_greedy")
def select_greedy_task(run_dir: str, part: dict, measurable: dict) -> dict:
    """The greedy selection: ``selected_index`` (k,), traces, ``coverage_count`` (f,)."""
    key = current_key()
    red = load_reduced(measurable)
    with Stopwatch() as sw:
        result = select_greedy(red.matrix, red.element_area)
    return _write_selection(run_dir, "select_greedy", key, result, red, {}, {"part": part["hash"], "measurable": measurable["hash"]}, sw,
                            face_unit=read_face_unit(measurable))
