"""Tasks: the exact set cover (HiGHS) warm-started from the heuristics, and its LP lower bound.

In their own module so that their cache code version covers `viewplan.setcover` only.
"""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_measurable, load_mesh
from tasks._prefect import current_key, stage_task
from tasks.selection import _order_by_area_added, _write_selection
from viewplan.setcover import lower_bound, reduce_set_cover, select_set_cover

__all__ = ["lower_bound_task", "select_exact_task"]


@stage_task("lower_bound")
def lower_bound_task(run_dir: str, measurable: dict, time_limit_s: float) -> dict:
    """A proven lower bound on the number of viewpoints covering every measurable face.

    Computed once per matrix and shown next to every method's count.

    Parameters
    ----------
    run_dir : the run folder
    measurable : the ``visibility`` artifact
    time_limit_s : wall-clock limit of the LP (`viewplan.config.ExactConfig.time_limit_s`);
        past it the bound falls back to the forced viewpoints (weaker, still valid)

    Returns
    -------
    dict : reference of ``lower_bound``: array ``lower_bound`` (1,) int64 (an array,
        so that the content hash changes with the bound); attributes ``reduction``
        (sizes) and ``seconds``
    """
    key = current_key()
    m = load_measurable(measurable)
    with Stopwatch() as sw:
        red = reduce_set_cover(m)
        bound = lower_bound(m, reduction=red, time_limit_s=float(time_limit_s))
    ref = store.write_artifact(
        run_dir, "lower_bound", key, {"lower_bound": np.asarray([bound], dtype=np.int64)},
        params={"time_limit_s": time_limit_s}, inputs={"measurable": measurable["hash"]},
        attrs={"reduction": dict(red.stats), "candidates": int(m.shape[1]), **sw.attrs()},
    )
    ref["meta"] = {"lower_bound": int(bound)}
    return ref


@stage_task("select_exact")
def select_exact_task(run_dir: str, part: dict, measurable: dict, warm: list[dict], exact: dict) -> dict:
    """Minimum set cover of the measurable faces, its proven bound and gap.

    Parameters
    ----------
    run_dir : the run folder
    part, measurable : the ``part`` and ``visibility`` artifacts
    warm : ``select_<method>`` artifacts whose selections warm-start the MIP (each is
        repaired to a full cover first; the smallest is the starting incumbent)
    exact : `viewplan.config.ExactConfig` as a dict (``time_limit_s``, ``node_limit``,
        ``mip_rel_gap``; optional ``seed``, default 0)

    Returns
    -------
    dict : reference of ``select_exact``; ``selected_index`` in Method 1's order
        among its members; traces ``area_added``, ``missing_area`` (k,),
        attributes ``lower_bound``, ``gap``,
        ``time_limited``, ``info`` (``status``, ``nodes``, ``lp_value``,
        ``warm_start_count``, ...), ``reduction``
    """
    key = current_key()
    m = load_measurable(measurable)
    area = np.asarray(load_mesh(part).area_faces)
    starts = [store.read_artifact(r, ["selected_index"])["selected_index"] for r in warm]
    with Stopwatch() as sw:
        result = select_set_cover(
            m, area, time_limit_s=float(exact["time_limit_s"]), node_limit=exact.get("node_limit"),
            mip_rel_gap=float(exact.get("mip_rel_gap", 0.0)), warm_start=starts or None,
            seed=int(exact.get("seed", 0)),
        )
    order, steps = _order_by_area_added(m, area, result.selected_index)
    result.selected_index = order
    result.trace.update(steps)
    return _write_selection(
        run_dir, "select_exact", key, result, m, area, {"exact": exact},
        {"part": part["hash"], "measurable": measurable["hash"], "warm": "".join(r["hash"] for r in warm)}, sw,
        extra={"reduction": dict(result.info.get("reduction", {})), "warm_methods": [r["stage"] for r in warm]},
    )
