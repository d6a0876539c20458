"""Task: the occupancy grid around the part (which grid points a camera may pass through)."""

from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np

from tasks import store
from tasks._io import Stopwatch, load_mesh, load_scene
from tasks._prefect import current_key, stage_task
from tasks.progress import Progress
from viewplan.geometry.grid import OccupancyGrid, build_occupancy_grid
from viewplan.ordering.distances import grid_room

__all__ = ["build_grid_task", "load_grid"]


#: grids read in this process, by (path, content hash): the distance rows' chunks, the tool path and the
#: further setups' outputs share one object (and so the core's caches keyed by it: the coarse grid,
#: the chunks' context); a grid is immutable
_GRIDS: "OrderedDict[tuple[str, str], OccupancyGrid]" = OrderedDict()
_GRIDS_MAX = 2
_GRIDS_LOCK = threading.Lock()


def load_grid(grid: store.ArtifactRef) -> OccupancyGrid:
    """The occupancy grid of a ``grid`` artifact (read once per process, under a lock: a second
    chunk asking while the first reads waits for it)."""
    key = (str(grid["path"]), str(grid["hash"]))
    with _GRIDS_LOCK:
        if key in _GRIDS:
            _GRIDS.move_to_end(key)
            return _GRIDS[key]
        a = store.read_artifact(grid, ["occupied"])
        attrs = store.read_attrs(grid)["attrs"]
        g = OccupancyGrid(
            occupied=a["occupied"],
            origin_mm=np.asarray(attrs["origin_mm"]),
            spacing_mm=np.asarray(attrs["spacing_mm"]),
            clearance_mm=attrs["clearance_mm"],
        )
        _remember(key, g)
        return g


def _remember(key: tuple[str, str], grid: OccupancyGrid) -> None:
    """Hold ``grid`` under ``key`` (path, content hash), the oldest let go past `_GRIDS_MAX`; under `_GRIDS_LOCK`."""
    _GRIDS[key] = grid
    while len(_GRIDS) > _GRIDS_MAX:
        _GRIDS.popitem(last=False)


@stage_task("grid")
def build_grid_task(run_dir: str, part: dict, points_per_axis: int, margin_mm: float, clearance_mm: float) -> dict:
    """Occupancy grid: ``occupied`` (nx, ny, nz) bool; origin, spacing, clearance in the attributes."""
    mesh = load_mesh(part)
    scene = load_scene(part).scene
    bar = Progress("grid", 1000, unit="per mille (est.)", stage="grid", run_dir=run_dir, since_start=True)
    with Stopwatch() as sw, bar:
        grid = build_occupancy_grid(
            mesh, points_per_axis=points_per_axis, margin_mm=margin_mm, clearance_mm=clearance_mm, scene=scene,
            on_progress=bar.on_share,
        )
        bar.finish()
    n = int(points_per_axis)
    ref = store.write_artifact(
        run_dir, "grid", current_key(), {"occupied": grid.occupied},
        attrs={"origin_mm": grid.origin_mm.tolist(), "spacing_mm": grid.spacing_mm.tolist(), "clearance_mm": clearance_mm,
               "occupied": int(grid.occupied.sum()), **sw.attrs()},
        chunks={"occupied": (min(n, 64), min(n, 64), min(n, 64))},
    )
    _keep(ref, grid)
    return ref


def _keep(ref: store.ArtifactRef, grid: OccupancyGrid) -> None:
    """Keep the grid just built as the one `load_grid` gives for ``ref`` in this process, with its
    sight lines' room (`viewplan.ordering.distances.grid_room`) made: off the distance rows' path,
    which needs both (0.4 s for 200 points per axis).  A process that did not build it reads it."""
    with _GRIDS_LOCK:
        _remember((str(ref["path"]), str(ref["hash"])), grid)
    grid_room(grid)
