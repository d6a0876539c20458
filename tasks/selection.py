"""Tasks: the artifact layout every selection method shares, and the choice of one.

Every ``select_<method>`` artifact holds ``selected_index`` (k,) (in selection
order), ``coverage_count`` (f,) (times each face is seen, recounted from the
matrix) and the method's ``trace_*`` series; its attributes hold ``count``,
``valid``, ``lower_bound``, ``gap``, ``seconds``, ``time_limited``,
``missing_area_mm2`` (recounted) and the method's scalar ``info``.  Each method's
task lives in its own module (`tasks.selection_greedy`, `tasks.selection_weighted`,
`tasks.selection_annealing`, `tasks.selection_exact`) so that a change in one
algorithm's code invalidates only that method's cache.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import scipy.sparse as sp

from tasks import store
from tasks._io import Stopwatch, load_reduced
from tasks._prefect import current_key, stage_task
from viewplan.coverage.reduction import ReducedProblem
from viewplan.selection.greedy import SelectionResult, coverage_counts, select_greedy
from viewplan.selection.exact import complete_cover

__all__ = [
    "METHOD_ORDER",
    "method_of",
    "read_lower_bound",
    "selection_summary",
    "pick_method",
    "choose_selection_task",
]

#: tie-break order of ``method = "best"``: the simplest method wins a tie
METHOD_ORDER: tuple[str, ...] = ("greedy", "annealing", "exact", "weighted")


def method_of(ref: Mapping[str, Any]) -> str:
    """Method name of a ``select_<method>`` reference (``select_annealing`` -> ``annealing``)."""
    stage = str(ref["stage"])
    if not stage.startswith("select_"):
        raise ValueError(f"not a selection artifact: stage {stage!r}")
    return stage.removeprefix("select_")


def _scalars(info: Mapping[str, Any]) -> dict:
    return {k: v for k, v in info.items() if isinstance(v, (int, float, str, bool)) or v is None}


def _order_by_area_added(m: sp.csc_array, area: np.ndarray, selected: np.ndarray) -> tuple[np.ndarray, dict]:
    """A selection without an order of its own (annealing, exact) in the greedy selection's order among its members.

    The viewpoints are ordered by area added (greedy on the selected columns
    only), those that add nothing go last, so that the ``area_added`` and
    ``missing_area`` traces (study Figure 4.5) read the same for every method.
    """
    sel = np.asarray(selected, dtype=np.int64)
    if sel.size == 0:
        return sel, {"area_added": np.zeros(0), "missing_area": np.zeros(0)}
    sub = select_greedy(m[:, sel], area)
    order = sel[sub.selected_index]
    rest = np.setdiff1d(sel, order, assume_unique=False)
    measurable = np.zeros(m.shape[0], dtype=bool)
    measurable[m.indices] = True
    added = np.concatenate([sub.trace["area_added"], np.zeros(rest.size)])
    missing = np.maximum(float(area[measurable].sum()) - np.cumsum(added), 0.0)
    return np.concatenate([order, rest]), {"area_added": added, "missing_area": missing}


def _write_selection(
    run_dir: str,
    stage: str,
    key: str,
    result: SelectionResult,
    red: ReducedProblem,
    params: Mapping[str, Any],
    inputs: Mapping[str, str],
    sw: Stopwatch,
    *,
    extra: Mapping[str, Any] | None = None,
    face_unit: np.ndarray | None = None,
) -> dict:
    """Write one selection artifact (layout in the module docstring) and return its reference.

    ``face_unit`` (f,): the unit (coverage sample) holding each face's largest share
    (`read_face_unit`); the face's times seen is that unit's.  None: the units are the faces.

    ``valid`` means one thing for every method: the selection covers every
    measurable face (no measurable area unseen).  A method's own relaxed verdict
    (the study's rule for the annealing) is kept as ``within_tolerance`` beside the
    ``missing_area_mm2`` it leaves, never as ``valid``.
    """
    m, area = red.matrix, red.element_area
    element_counts = coverage_counts(m, result.selected_index)
    counts = red.face_counts(element_counts)
    if face_unit is not None:
        counts = counts[face_unit]
    missing = float(area[element_counts == 0].sum())
    arrays = {"selected_index": np.asarray(result.selected_index, dtype=np.int64), "coverage_count": counts}
    arrays.update({f"trace_{k}": np.asarray(v) for k, v in result.trace.items()})
    count = int(result.selected_index.size)
    bound = result.info.get("lower_bound")
    full = bool(np.all(element_counts > 0))
    attrs = {
        "count": count,
        "valid": full,
        "within_tolerance": bool(result.info.get("valid", full)),
        "lower_bound": None if bound is None else int(bound),
        "gap": None if bound is None else float(result.info.get("gap", (count - bound) / count if count else 0.0)),
        "time_limited": bool(result.info.get("time_limited", False)),
        "covered_area_mm2": float(area[element_counts > 0].sum()),
        "measurable_area_mm2": float(area.sum()),
        "missing_area_mm2": missing,
        "candidates": int(m.shape[1]),
        "elements": int(m.shape[0]),
        "element_nnz": int(m.nnz),
        "info": _scalars(result.info),
        **(extra or {}),
        **sw.attrs(),
    }
    ref = store.write_artifact(run_dir, stage, key, arrays, params=params, inputs=inputs, attrs=attrs)
    ref["meta"] = {"count": count, "valid": attrs["valid"]}
    return ref


def read_face_unit(visibility: Mapping[str, Any]) -> np.ndarray | None:
    """``face_unit`` (f,) of a ``visibility`` artifact, or None where the units are the faces."""
    if store.read_attrs(visibility)["attrs"].get("unit", "faces") == "faces":
        return None
    return np.asarray(store.read_artifact(visibility, ["face_unit"])["face_unit"], dtype=np.int64)


def selection_summary(selections: Sequence[Mapping[str, Any]]) -> dict[str, dict]:
    """Method name -> the attributes of its artifact (``count``, ``valid``, ...), in the given order."""
    out: dict[str, dict] = {}
    for ref in selections:
        name = method_of(ref)
        if name in out:
            raise ValueError(f"two selections of method {name!r}")
        out[name] = store.read_attrs(ref)["attrs"]
    return out


def pick_method(attrs: Mapping[str, Mapping[str, Any]], method: str) -> str:
    """Which method's selection to use.

    Parameters
    ----------
    attrs : method name -> the figures of its (repaired) selection: ``count`` and
        ``valid`` (a full cover of the measurable area)
    method : a method name, or ``"best"``: the smallest full cover, ties to the
        first in `METHOD_ORDER`; a method that is no full cover is never chosen
        while another is

    Raises
    ------
    ValueError
        ``method`` names a method that was not computed, or nothing was.
    """
    if not attrs:
        raise ValueError("no selection to choose from")
    if method != "best":
        if method not in attrs:
            raise ValueError(f"selection.method = {method!r} but only {sorted(attrs)} were computed")
        return method
    rank = {m: i for i, m in enumerate(METHOD_ORDER)}
    names = sorted(attrs, key=lambda m: rank.get(m, len(rank)))
    valid = [m for m in names if attrs[m].get("valid") and int(attrs[m]["count"]) > 0]
    pool = valid or names
    return min(pool, key=lambda m: (int(attrs[m]["count"]), names.index(m)))


@stage_task("selection")
def choose_selection_task(
    run_dir: str, measurable: dict, selections: list[dict], method: str, bound: dict | None = None,
    exact: dict | None = None, seed: int = 0,
) -> dict:
    """The selection that feeds the tour: a full cover of the measurable area.

    Every candidate selection that leaves measurable area unseen (the annealing under
    the study's relaxed rule, a method stopped early) is first completed with the
    fewest viewpoints that close it (`viewplan.selection.exact.complete_cover`, on the
    uncovered elements only); ``best`` then takes the smallest full cover.

    Parameters
    ----------
    run_dir : the run folder
    measurable : the ``visibility`` artifact
    selections : references of ``select_<method>`` artifacts (a list, so that
        the cache key hashes their contents, not their paths)
    method : ``"best"`` or a method name (see `pick_method`)
    bound : the ``lower_bound`` artifact, optional: adds ``lower_bound`` and ``gap``
    exact : `viewplan.config.ExactConfig` as a dict (the limits of the completion solve)
    seed : the plan's seed

    Returns
    -------
    dict : reference of the ``selection`` artifact: ``selected_index`` (k,) (the
        method's order, completions appended); attributes ``method``, ``count``,
        ``valid``, ``missing_area_mm2`` (measurable area the fed selection leaves
        unseen: 0 for a full cover), ``method_missing_area_mm2`` (what the method
        itself left), ``completed_with`` (viewpoints added), ``counts`` (per method,
        as completed), ``lower_bound``, ``gap``
    """
    key = current_key()
    red = load_reduced(measurable)
    limits = exact or {}
    with Stopwatch() as sw:
        attrs = selection_summary(selections)
        completed: dict[str, np.ndarray] = {}
        figures: dict[str, dict] = {}
        for ref in selections:
            name = method_of(ref)
            chosen_index = store.read_artifact(ref, ["selected_index"])["selected_index"].astype(np.int64)
            added = complete_cover(red.matrix, chosen_index, node_limit=limits.get("node_limit", 500),
                                   lp_iteration_limit=limits.get("lp_iteration_limit", 20_000), seed=seed) \
                if not attrs[name].get("valid") and chosen_index.size else np.zeros(0, dtype=np.int64)
            completed[name] = np.concatenate([chosen_index, added]) if added.size else chosen_index
            counts_e = coverage_counts(red.matrix, completed[name])
            figures[name] = {"count": int(completed[name].size), "valid": bool(np.all(counts_e > 0)),
                             "added": int(added.size),
                             "missing_area_mm2": float(red.element_area[counts_e == 0].sum())}
        chosen = pick_method(figures, method)
        ref = next(r for r in selections if method_of(r) == chosen)
        selected = completed[chosen]
    count = int(selected.size)
    lb = read_lower_bound(bound)["lower_bound"] if bound is not None else None
    lb = None if lb is not None and lb < 0 else lb
    ref_out = store.write_artifact(
        run_dir, "selection", key, {"selected_index": selected.astype(np.int64)},
        params={"method": method, "exact": exact, "seed": seed},
        inputs={"measurable": measurable["hash"], **{f"select_{m}": r["hash"] for m, r in zip(attrs, selections)},
                **({"bound": bound["hash"]} if bound else {})},
        attrs={
            "method": chosen,
            "requested": method,
            "count": count,
            "valid": figures[chosen]["valid"],
            "missing_area_mm2": figures[chosen]["missing_area_mm2"],
            "method_missing_area_mm2": float(attrs[chosen].get("missing_area_mm2", 0.0)),
            "completed_with": figures[chosen]["added"],
            "counts": {m: f["count"] for m, f in figures.items()},
            "method_counts": {m: int(a["count"]) for m, a in attrs.items()},
            "lower_bound": lb,
            "gap": None if lb is None else ((count - lb) / count if count else 0.0),
            "source": {"stage": ref["stage"], "key": ref["key"], "hash": ref["hash"]},
            **sw.attrs(),
        },
    )
    ref_out["meta"] = {"method": chosen, "count": count}
    return ref_out


def read_lower_bound(bound: Mapping[str, Any]) -> dict:
    """The ``lower_bound`` artifact's figures: ``lower_bound`` (int), ``lp_value``, ``lp_optimal``, ``seconds``."""
    a = store.read_artifact(bound, ["lower_bound"])
    attrs = store.read_attrs(bound)["attrs"]
    return {**attrs, "lower_bound": int(a["lower_bound"][0])}
