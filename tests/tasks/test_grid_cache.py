"""The occupancy grid of an artifact is read once per process and shared by the tasks that load it."""

import threading

import numpy as np

from tasks import store
from tasks.grid import load_grid


def _grid_ref(tmp_path, key: str, fill: bool) -> dict:
    occupied = np.zeros((6, 5, 4), dtype=bool)
    occupied[2:4, 1:3, 1:3] = fill
    return store.write_artifact(tmp_path, "grid", key, {"occupied": occupied},
                                attrs={"origin_mm": [0.0, 1.0, 2.0], "spacing_mm": [0.5, 0.5, 0.5], "clearance_mm": 1.0})


def test_one_grid_object_per_artifact_even_from_threads(tmp_path):
    ref = _grid_ref(tmp_path, "a" * 20, True)
    seen = []
    threads = [threading.Thread(target=lambda: seen.append(load_grid(ref))) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len({id(g) for g in seen}) == 1
    g = seen[0]
    assert g.occupied.sum() == 8 and g.occupied.flags.writeable  # writable: the kernels' one signature
    assert np.allclose(g.origin_mm, [0, 1, 2]) and g.clearance_mm == 1.0
    # another artifact is another grid
    other = load_grid(_grid_ref(tmp_path, "b" * 20, False))
    assert other is not g and not other.occupied.any()
