"""Greedy selection by weighted PCA features (the study's Method 2, 3.2.2.2), weights searched by PSO.

The greedy picks, again and again, the viewpoint maximising ``W . F_j`` where
``F_j`` are the six features (`viewplan.selection.features`) of the surface viewpoint j would
still add, i.e. its measurable faces not yet covered.  After each pick only the
viewpoints that lost faces are re-evaluated.

Each viewpoint keeps running sums of its remaining faces' moments (area, first
and second moments, `viewplan.selection.features.moment_vectors`); covering a face
subtracts that face's moments from every viewpoint that measures it, so one run
costs about ``nnz`` updates in total rather than a recount per pick.  The sums are
kept in 64-bit fixed point (each moment component scaled by a power of two), so
the subtraction is exact and order independent: two viewpoints with the same
remaining faces have bit-identical features, and ties go to the lowest index as
in the greedy selection.  With weights (1, 0, 0, 0, 0, 0) the run is the greedy selection
(`viewplan.selection.greedy.select_greedy`): same picks, same order, provided no
two different face sets have areas equal to within float rounding (~1e-15
relative), where the two methods' different summation orders may break a
near-tie differently.

The PSO (nevergrad's ``PSO``, the library the study used) searches W in [0, 1]^6
minimising the number of viewpoints; the greedy selection's weights are the first particle
(``optimizer.suggest``), so the result is never worse than the greedy selection.

Glossary: f faces, p candidate viewpoints, k selected viewpoints, e evaluations.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numba
import numpy as np
import scipy.sparse as sp

from viewplan.selection.features import FEATURE_NAMES, N_FEATURES, N_MOMENTS, _features_into, moment_vectors
from viewplan.selection.greedy import SelectionResult, _check, as_measurable

__all__ = [
    "GREEDY_AREA_WEIGHTS",
    "WeightedGreedyProblem",
    "select_with_weights",
    "select_weighted",
]

#: The greedy selection as a particular case of the weighted selection
GREEDY_AREA_WEIGHTS: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 0.0, 0.0)

#: fixed-point headroom: |sum of a moment component over all faces| stays below 2**_FIXED_BITS
_FIXED_BITS = 61


@numba.njit(cache=True, nogil=True)
def _score(sums_row, inv_scale, weights, total_area, buf_m, buf_f):
    for c in range(sums_row.shape[0]):
        buf_m[c] = sums_row[c] * inv_scale[c]
    _features_into(buf_m, total_area, buf_f)
    s = 0.0
    for c in range(buf_f.shape[0]):
        s += weights[c] * buf_f[c]
    return s


@numba.njit(cache=True, nogil=True)
def _weighted_greedy_kernel(col_ptr, col_idx, row_ptr, row_idx, mom_q, positive, face_area, inv_scale, weights, total_area):
    """Greedy by W . F with incremental fixed-point moment sums.

    Returns (order (k,), area_added (k,), features at pick time (k, 6)).
    """
    f = mom_q.shape[0]
    nm = mom_q.shape[1]
    p = col_ptr.shape[0] - 1
    sums = np.zeros((p, nm), dtype=np.int64)
    live = np.zeros(p, dtype=np.int64)  # remaining faces with positive area
    for j in range(p):
        for t in range(col_ptr[j], col_ptr[j + 1]):
            face = col_idx[t]
            for c in range(nm):
                sums[j, c] += mom_q[face, c]
            if positive[face]:
                live[j] += 1
    buf_m = np.zeros(nm)
    buf_f = np.zeros(6)
    score = np.full(p, -np.inf)
    for j in range(p):
        if live[j] > 0:
            score[j] = _score(sums[j], inv_scale, weights, total_area, buf_m, buf_f)
    covered = np.zeros(f, dtype=np.bool_)
    stamp = np.full(p, -1, dtype=np.int64)
    dirty = np.empty(p, dtype=np.int64)
    order = np.empty(p, dtype=np.int64)
    added = np.empty(p, dtype=np.float64)
    feats = np.empty((p, 6), dtype=np.float64)
    k = 0
    while True:
        best = -1
        best_score = -np.inf
        for j in range(p):  # strict '>' keeps the lowest index among ties
            if live[j] > 0 and score[j] > best_score:
                best_score = score[j]
                best = j
        if best < 0:
            break
        _score(sums[best], inv_scale, weights, total_area, buf_m, buf_f)
        feats[k, :] = buf_f
        gain = 0.0
        ndirty = 0
        for t in range(col_ptr[best], col_ptr[best + 1]):
            face = col_idx[t]
            if covered[face]:
                continue
            covered[face] = True
            gain += face_area[face]
            for u in range(row_ptr[face], row_ptr[face + 1]):
                v = row_idx[u]
                for c in range(nm):
                    sums[v, c] -= mom_q[face, c]
                if positive[face]:
                    live[v] -= 1
                if stamp[v] != k:
                    stamp[v] = k
                    dirty[ndirty] = v
                    ndirty += 1
        for d in range(ndirty):
            v = dirty[d]
            if live[v] > 0:
                score[v] = _score(sums[v], inv_scale, weights, total_area, buf_m, buf_f)
            else:
                score[v] = -np.inf
        order[k] = best
        added[k] = gain
        k += 1
    return order[:k].copy(), added[:k].copy(), feats[:k].copy()


class WeightedGreedyProblem:
    """One instance prepared for many weighted-greedy runs (the PSO's evaluations).

    Parameters
    ----------
    measurable : (f, p) sparse bool
    face_area : (f,) float, mm^2
    triangles : (f, 3, 3) float, mm

    Notes
    -----
    `run` releases the GIL (numba ``nogil``), so runs can share a thread pool.
    """

    def __init__(
        self, measurable: sp.sparray, face_area: np.ndarray, triangles: np.ndarray, *, face_row: np.ndarray | None = None
    ) -> None:
        m = as_measurable(measurable)
        triangles = np.asarray(triangles, dtype=np.float64)
        if face_row is None:
            face_area = _check(m, face_area)
            face_row = np.arange(m.shape[0], dtype=np.int64)
        else:
            # rows are elements of merged faces (`viewplan.coverage.reduction`): faces carry the geometry
            face_row = np.asarray(face_row, dtype=np.int64)
            face_area = np.asarray(face_area, dtype=np.float64)
            if face_row.shape != face_area.shape or face_row.ndim != 1 or face_row.max(initial=-1) >= m.shape[0]:
                raise ValueError("face_row and face_area must be (f,), face_row < rows of the matrix")
        if triangles.shape != (face_row.size, 3, 3):
            raise ValueError(f"triangles must be (f, 3, 3) with f = {face_row.size}, got {triangles.shape}")
        self.shape = m.shape
        self.col_ptr = m.indptr.astype(np.int64)
        self.col_idx = m.indices.astype(np.int64)
        r = sp.csr_array(m)
        r.sort_indices()
        self.row_ptr = r.indptr.astype(np.int64)
        self.row_idx = r.indices.astype(np.int64)
        row_seen = np.diff(self.row_ptr) > 0
        seen = (face_row >= 0) & row_seen[np.maximum(face_row, 0)]  # (f,) faces of measured rows
        self.total_area = float(face_area[seen].sum())
        # moments about the centroid of the measurable surface, in fixed point, per face, then summed per row
        mom = np.zeros((face_row.size, N_MOMENTS))
        if seen.any():
            w = face_area[seen]
            origin = (w @ triangles[seen].mean(axis=1)) / w.sum() if w.sum() > 0 else np.zeros(3)
            mom[seen] = moment_vectors(triangles[seen], w, origin=origin)
        magnitude = np.abs(mom).sum(axis=0)  # (10,) bound on any partial sum
        exponent = np.where(magnitude > 0, _FIXED_BITS - np.ceil(np.log2(np.maximum(magnitude, 1e-300))), 0)
        scale = np.ldexp(1.0, exponent.astype(np.int64))
        mom_q = np.rint(mom * scale).astype(np.int64)
        self.mom_q = np.zeros((m.shape[0], N_MOMENTS), dtype=np.int64)
        np.add.at(self.mom_q, face_row[seen], mom_q[seen])
        self.inv_scale = 1.0 / scale
        row_area = np.zeros(m.shape[0])
        np.add.at(row_area, face_row[seen], face_area[seen])
        self.face_area = row_area
        self.positive = row_area > 0

    def run(self, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One weighted greedy selection.

        Parameters
        ----------
        weights : (6,) float, >= 0

        Returns
        -------
        order : (k,) int64
            Selected viewpoints in pick order.
        area_added : (k,) float, mm^2
        features : (k, 6) float
            Features of each pick at the time it was picked.
        """
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if w.shape != (N_FEATURES,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError(f"weights must be ({N_FEATURES},) finite and non-negative, got {weights!r}")
        return _weighted_greedy_kernel(
            self.col_ptr,
            self.col_idx,
            self.row_ptr,
            self.row_idx,
            self.mom_q,
            self.positive,
            self.face_area,
            self.inv_scale,
            w,
            self.total_area if self.total_area > 0 else 1.0,
        )


def _result(problem: WeightedGreedyProblem, order, added, feats, weights) -> SelectionResult:
    missing = np.maximum(problem.total_area - np.cumsum(added), 0.0)
    trace = {"area_added": added, "missing_area": missing, "score": feats @ np.asarray(weights, dtype=np.float64)}
    for i, name in enumerate(FEATURE_NAMES):
        trace[f"feature_{name}"] = feats[:, i].copy()
    return SelectionResult(
        selected_index=np.asarray(order, dtype=np.int64),
        trace=trace,
        info={"count": int(order.size), "valid": True, "weights": [float(x) for x in weights]},
    )


def select_with_weights(
    measurable: sp.sparray,
    face_area: np.ndarray,
    *,
    triangles: np.ndarray,
    face_row: np.ndarray | None = None,
    weights: tuple[float, ...] | np.ndarray = GREEDY_AREA_WEIGHTS,
    seed: int | None = None,
    on_iteration: Callable[[int, dict], None] | None = None,
) -> SelectionResult:
    """Greedy selection maximising ``W . F`` (the weighted selection with fixed weights).

    Parameters
    ----------
    measurable : (f, p) sparse bool
    face_area : (f,) float, mm^2
    triangles : (f, 3, 3) float, mm
        Face vertices (for the PCA features).
    face_row : (f,) int, optional
        Row of each face when the rows are merged faces (`viewplan.coverage.reduction`;
        -1 for unmeasured faces); ``face_area`` is then per face.
    weights : (6,) float in [0, 1]
        Weights of `viewplan.selection.features.FEATURE_NAMES`; (1, 0, 0, 0, 0, 0) is the greedy selection.
    seed : ignored (deterministic); accepted for the common signature
    on_iteration : callable(step, values), optional
        Called after the run, once per pick, with ``{"viewpoint", "area_added", "missing_area"}``.

    Returns
    -------
    SelectionResult
        ``trace``: ``area_added`` (k,) mm^2, ``missing_area`` (k,) mm^2, ``score`` (k,),
        ``feature_<name>`` (k,) features of each pick when picked.
    """
    problem = WeightedGreedyProblem(measurable, face_area, triangles, face_row=face_row)
    w = np.asarray(weights, dtype=np.float64)
    t0 = time.perf_counter()
    order, added, feats = problem.run(w)
    res = _result(problem, order, added, feats, w)
    res.info["seconds"] = time.perf_counter() - t0
    if on_iteration is not None:
        for i in range(order.size):
            on_iteration(i, {"viewpoint": int(order[i]), "area_added": float(added[i]), "missing_area": float(res.trace["missing_area"][i])})
    return res


def select_weighted(
    measurable: sp.sparray,
    face_area: np.ndarray,
    *,
    triangles: np.ndarray,
    face_row: np.ndarray | None = None,
    evaluations: int = 500,
    workers: int = 2,
    seed: int | None = None,
    on_iteration: Callable[[int, dict], None] | None = None,
) -> SelectionResult:
    """PSO over the feature weights of the weighted greedy, objective = number of viewpoints.

    The swarm is nevergrad's ``PSO`` (SPSO-2011 style, population max(40, workers))
    on ``Array(6)`` bounded to [0, 1].  The first particle is the greedy selection's weights
    (1, 0, 0, 0, 0, 0) via ``optimizer.suggest``.  Candidates are asked in batches
    of ``workers``, evaluated in a thread pool (the greedy releases the GIL) and told
    in asking order, so the run depends on ``seed`` only, not on thread timing.
    The best result is the lowest count, earliest evaluation on ties.

    Parameters
    ----------
    measurable : (f, p) sparse bool
    face_area : (f,) float, mm^2
    triangles : (f, 3, 3) float, mm
    face_row : (f,) int, optional
        Row of each face when the rows are merged faces (see `select_with_weights`).
    evaluations : int
        Budget of weighted-greedy runs (the study: 500).
    workers : int
        Parallel evaluations (threads); also nevergrad's ``num_workers``.
    seed : int, optional
        Seeds nevergrad (its ``parametrization.random_state``, a numpy
        ``RandomState`` seeded from ``np.random.default_rng(seed)``).
    on_iteration : callable(evaluation, values), optional
        Called after each evaluation, in order, with ``{"cost", "best_cost", "weights"}``.

    Returns
    -------
    SelectionResult
        The best run's selection.  ``trace``: ``cost`` (e,) viewpoint count per
        evaluation, ``best_cost`` (e,), ``weight_<name>`` (e,) the evaluated
        weights, and the best run's ``area_added``, ``missing_area``, ``score`` and
        ``feature_<name>`` (k,).  ``info``: ``count``, ``valid``, ``weights``,
        ``evaluations``, ``greedy_area_count`` (the first evaluation: the greedy selection),
        ``seconds``.
    """
    import nevergrad as ng

    if evaluations < 1:
        raise ValueError(f"evaluations must be >= 1, got {evaluations}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    t0 = time.perf_counter()
    problem = WeightedGreedyProblem(measurable, face_area, triangles, face_row=face_row)
    ng_seed = int(np.random.default_rng(seed).integers(0, 2**32 - 1))
    param = ng.p.Array(init=np.full(N_FEATURES, 0.5), lower=0.0, upper=1.0)
    param.random_state = np.random.RandomState(ng_seed)
    optimizer = ng.optimizers.PSO(parametrization=param, budget=evaluations, num_workers=workers)
    optimizer.suggest(np.asarray(GREEDY_AREA_WEIGHTS, dtype=np.float64))

    costs: list[int] = []
    best_costs: list[int] = []
    tried: list[np.ndarray] = []
    best = None  # (count, weights, order, added, feats)
    with ThreadPoolExecutor(max_workers=workers) as pool:
        while len(costs) < evaluations:
            batch = [optimizer.ask() for _ in range(min(workers, evaluations - len(costs)))]
            weights = [np.clip(np.asarray(c.value, dtype=np.float64), 0.0, 1.0) for c in batch]
            runs = list(pool.map(problem.run, weights))
            for cand, w, (order, added, feats) in zip(batch, weights, runs):
                count = int(order.size)
                optimizer.tell(cand, float(count))
                if best is None or count < best[0]:
                    best = (count, w, order, added, feats)
                costs.append(count)
                best_costs.append(best[0])
                tried.append(w)
                if on_iteration is not None:
                    on_iteration(len(costs) - 1, {"cost": count, "best_cost": best[0], "weights": w.tolist()})
    assert best is not None
    count, w, order, added, feats = best
    res = _result(problem, order, added, feats, w)
    res.trace["cost"] = np.asarray(costs, dtype=np.int64)
    res.trace["best_cost"] = np.asarray(best_costs, dtype=np.int64)
    tried_arr = np.asarray(tried)
    for i, name in enumerate(FEATURE_NAMES):
        res.trace[f"weight_{name}"] = tried_arr[:, i].copy()
    res.info.update(
        evaluations=len(costs),
        greedy_area_count=int(costs[0]),
        seconds=time.perf_counter() - t0,
        seed=seed,
    )
    return res
