"""Task: the tour over the stops (ant colony + local search on the distance matrix)."""

from __future__ import annotations

import numpy as np

from tasks import store
from tasks._io import Stopwatch
from tasks._prefect import current_key, stage_task
from tasks.progress import Progress
from viewplan.ordering.stops import home_index
from viewplan.ordering.tour import order_tour_aco

__all__ = ["order_tour_task"]


@stage_task("tour")
def order_tour_task(run_dir: str, distances: dict, tour: dict, home: bool, seed: int) -> dict:
    """ACO + local search: ``order`` (n,) stops (indices into the selection; home is the last stop when fixed)."""
    d = store.read_artifact(distances, ["matrix"])["matrix"]
    n = d.shape[0]
    bar = Progress("tour iterations", tour["iterations"], unit="iterations", stage="tour", series=("best_length",),
                   timeline="tour_iteration", run_dir=run_dir)
    with Stopwatch() as sw, bar:
        result = order_tour_aco(
            d, ants=tour["ants"], iterations=tour["iterations"], alpha=tour["alpha"], beta=tour["beta"],
            rho=tour["rho"], q=tour["q"], polish=tour["polish"], closed=tour["closed"], on_iteration=bar.on_iteration,
            start_index=home_index(n - 1, home), seed=seed,
        )
    info = {k: v for k, v in result.info.items() if isinstance(v, (int, float, str, bool)) or v is None}
    arrays = {"order": result.order}
    arrays.update({f"trace_{k}": np.asarray(v) for k, v in result.trace.items()})
    ref = store.write_artifact(
        run_dir, "tour", current_key(), arrays, attrs={"length_mm": float(result.length), "info": info, **sw.attrs()},
    )
    ref["meta"] = {"length_mm": float(result.length)}
    return ref
