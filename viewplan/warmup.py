"""Compile ahead: the numba kernels of a default plan, compiled before the plan reaches them.

A fresh install has an empty numba cache, and the first plan compiles its kernels
as it meets them (30 kernels with their callees: tens of
seconds of silence, most of it in the first stages).  `warm_kernels` compiles them
in pipeline order (the exact cover's local search last, see `DEFAULT_PLAN_KERNELS`)
for the argument types the stages pass,
so that the command line can do it in a background thread while its Prefect
server starts.  A plan estimated small leaves out `COVER_SEARCH_KERNELS`, which only
a set cover its reductions leave open calls.

Nothing is run: ``Dispatcher.compile(types)`` loads a kernel from numba's on-disk
cache (every kernel here has ``cache=True``; the cache is ``NUMBA_CACHE_DIR``, else
``__pycache__`` beside the module) or compiles it and saves it there, so that
processes started later (the distance rows' workers, Dask workers, the next run)
load it in milliseconds.  No result can change.  A kernel the plan calls while it
is being warmed waits for numba's compiler lock and then finds it compiled; one
it calls first it compiles itself, and warming then finds it done: no kernel is
compiled twice in one process (a worker process started before its kernel was
saved compiles its own).  The signatures are given as tuples of numba types, as a call
gives them, since numba's cache index is keyed by the signature as passed.

What a first run compiles is kept small by how the kernels are written (``python -m
bench.compile`` measures it kernel by kernel, and lists what a plan compiled):

* one signature per kernel: callers pass C-contiguous, writable arrays (trimesh's cached
  arrays are read-only, and a read-only array is another signature), and a callee gets
  ``np.int64(0)`` rather than a literal ``0`` (numba types a literal argument as its own
  type and compiles the callee once more for it);
* no array assigned to a slice (``out[:k] = buf[:k]``): numba compiles an error message
  with the shapes formatted into it for that, seconds in a fresh process; rows are
  copied element by element, and 3-vector arithmetic is written per coordinate (the same
  operations as numpy's array expressions, so the same values);
* no ``np.sort`` inside a kernel (its quicksort is seconds to compile): `reduction`'s
  integer rows use a heap sort, which gives the same array.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

__all__ = ["DEFAULT_PLAN_KERNELS", "COVER_SEARCH_KERNELS", "COVER_SEARCH_MIN_CANDIDATES", "ROBOT_KERNELS", "URDF_KERNELS", "NUMERIC_IK_KERNELS", "WarmReport", "kernel_signature", "load_kernels", "plan_kernels",
           "warm_kernels"]

_C1F, _C2F, _C3F = "float64[::1]", "float64[:, ::1]", "float64[:, :, ::1]"
_C1I, _C2I = "int64[::1]", "int64[:, ::1]"
_C1B, _C3B, _C3U = "boolean[::1]", "boolean[:, :, ::1]", "uint8[:, :, ::1]"

#: (module, kernel, argument types) of every kernel a default plan calls from Python, in
#: the order of its stages; their callees (``_los``, ``_reverse``, ...) compile with them
DEFAULT_PLAN_KERNELS: tuple[tuple[str, str, str], ...] = (
    # samples: the dense points tied to space (candidates and coverage samples alike), sorted by node and priority
    ("viewplan.coverage.lattice", "_band",
     f"{_C3F}, {_C2F}, float64, uint64, int64, {_C1F}, float64, float64, {_C1F}, int64, int64"),
    ("viewplan._sort", "radix_order", "uint64[::1]"),
    ("viewplan.coverage.lattice", "_project", f"uint64[::1], {_C1I}, {_C3F}, float64, uint64"),
    # samples: candidate points (sample_candidate_points, thin_faces)
    ("viewplan.coverage.candidate_points", "_cell_keys", f"{_C2F}, {_C1F}, float64, {_C1I}"),
    ("viewplan.coverage.candidate_points", "_max_turn",
     f"{_C2F}, {_C2F}, {_C1I}, {_C1I}, {_C1I}, float64, float64, float64, float64, {_C1F}"),
    ("viewplan.coverage.candidate_points", "_poisson_thin", f"{_C2F}, {_C1F}, {_C1I}, {_C1F}, float64, {_C1I}"),
    ("viewplan.coverage.lattice", "_cell_priority", f"{_C2F}, float64, uint64"),
    # coverage samples: the hashed grid, the Poisson-disk thinning and the owners
    ("viewplan.coverage.samples", "_gather_keys", f"{_C2F}, {_C2F}, {_C1I}, {_C1F}, {_C1I}, float64"),
    ("viewplan.coverage.samples", "_cell_table", f"{_C1I}, int64, int64"),
    ("viewplan.coverage.samples", "_neighbour_lists", f"{_C1I}, {_C1I}, {_C2I}"),
    ("viewplan.coverage.samples", "_thin_and_assign",
     f"{_C2F}, {_C2F}, float64, {_C1F}, {_C2I}, {_C1I}, {_C1I}, int32[::1], uint8[::1]"),
    # occupancy grid (beside the coverage samples): the grid points nearest the surface lattice
    ("viewplan.geometry.grid", "_mark_lattice", f"{_C3F}, {_C1I}, int64, int64, {_C1F}, {_C1F}, {_C3B}"),
    # visibility chunks: candidate (pose, face) pairs before the ray casts
    ("viewplan.coverage.visibility", "_candidates",
     f"{_C2F}, {_C3F}, {_C2F}, {_C2F}, {_C1F}, {_C1I}, {_C2F}, {_C1F}, {_C1I}, {_C2F}, {_C1F}, int64"),
    # visibility: the element merge of the measurability matrix
    ("viewplan.coverage.reduction", "_accumulate",
     f"{_C1I}, {_C1I}, int64, uint64, uint64[::1], uint64[::1], {_C1I}"),
    ("viewplan.coverage.reduction", "_reduced_rows",
     f"{_C1I}, {_C1I}, {_C1I}, {_C1I}, {_C1I}, int64, {_C1I}, int32[::1], int64"),
    # diagnosis: the criteria of the faces nobody covers
    ("viewplan.coverage.visibility", "_codes_kernel", f"{_C2F}, {_C3F}, {_C2F}, {_C2F}, {_C1F}"),
    # lower bound and exact cover: the set-cover reductions
    ("viewplan.selection.exact", "_first_rows", f"{_C1I}, {_C1I}"),
    ("viewplan.selection.exact", "_rarest_lengths", f"{_C1I}, {_C1I}, {_C1I}"),
    ("viewplan.selection.exact", "_superset_rows_part",
     f"{_C1I}, {_C1I}, {_C1I}, {_C1I}, {_C1I}, {_C1B}, int64, int64, {_C1B}, {_C1I}, {_C1I}"),
    ("viewplan.selection.exact", "_dominated_columns", f"{_C1I}, {_C1I}, {_C1I}, {_C1I}"),
    # lower bound: the Lagrangian (smoothed dual ascent, its exact value)
    ("viewplan.selection.lagrangian", "_climb", f"{_C1F}, {_C1F}, float64, int64, int64, {_C1I}, {_C1I}, {_C1I}"),
    ("viewplan.selection.lagrangian", "_dual_value", f"{_C1F}, {_C1I}, {_C1I}"),
    # distance rows: straight legs and detours through the occupancy grid
    ("viewplan.ordering.distances", "_los_batch", f"{_C3U}, {_C1F}, {_C1F}, float64, {_C2F}, {_C2F}"),
    ("viewplan.ordering.distances", "_detour_paths",
     f"float32[:, :, ::1], int64, {_C1F}, {_C3U}, {_C1F}, {_C1F}, float64, {_C1F}, {_C1F}, {_C2F}, {_C2F}, "
     f"{_C2I}, int64, int64, int64, float64"),
    # tour: ant colony, 2-opt / Or-opt local search
    ("viewplan.ordering.tour", "_construct", f"{_C2F}, {_C2F}, {_C2I}, {_C1I}, {_C2F}"),
    ("viewplan.ordering.tour", "_lengths", f"{_C2F}, {_C2I}, boolean"),
    ("viewplan.ordering.tour", "_iterated_local_search", f"{_C1I}, {_C2F}, {_C2I}, float64, {_C1I}, {_C2I}"),
    ("viewplan.ordering.tour", "_deposit", f"{_C2F}, {_C2I}, {_C1F}, float64, boolean"),
    # masks
    ("viewplan.masks", "_cover", f"{_C3F}, int64, int64, float64"),
    ("viewplan.masks", "_rays_into", f"{_C2F}, {_C1I}, {_C2F}, {_C1F}, float32[:, ::1], int64"),
    # the stops' views
    ("viewplan.views", "_colour_into", f"{_C2F}, boolean[:, ::1], boolean[:, ::1], {_C2F}, float64, uint8[:, :, ::1]"),
    # coverage curve: the partial covers' Lagrangian bounds
    ("viewplan.selection.partial", "_subgradient_products", f"{_C1I}, {_C1I}, {_C1F}, {_C1F}, {_C1F}"),
    ("viewplan.selection.partial", "_knapsack_into", f"{_C1F}, {_C1I}, {_C1F}, float64, {_C1F}"),
    # exact cover: the row-weighting local search, last although its stage runs before the distance
    # rows: it runs only where the heuristic cover is above the bound (not on the demo part), and the
    # kernels after it in stage order are needed by every plan
    ("viewplan.selection.localsearch", "_neighbour_lists", f"{_C1I}, int32[::1], {_C1I}, int32[::1], {_C1I}"),
    ("viewplan.selection.localsearch", "_rwls",
     f"{_C1I}, int32[::1], {_C1I}, int32[::1], {_C1I}, int32[::1], {_C1I}, int64, int64, int64, int64, {_C1I}"),
)

#: the kernels of `DEFAULT_PLAN_KERNELS` that only a set cover the reductions leave open calls: the lower
#: bound's Lagrangian and the exact cover's local search (9.5 CPU s of compiling on an empty cache).  The
#: demo part's cover is solved by the reductions alone and calls none of them; the bunny's calls all four.
#: The command line leaves them out of the warm-up of a plan estimated below `COVER_SEARCH_MIN_CANDIDATES`.
COVER_SEARCH_KERNELS: tuple[tuple[str, str, str], ...] = tuple(
    k for k in DEFAULT_PLAN_KERNELS if (k[0], k[1]) in {
        ("viewplan.selection.lagrangian", "_climb"), ("viewplan.selection.lagrangian", "_dual_value"),
        ("viewplan.selection.localsearch", "_neighbour_lists"), ("viewplan.selection.localsearch", "_rwls")})
#: the estimated candidates (`viewplan.estimate.PlanEstimate.candidates`, an upper estimate) from which the
#: warm-up includes `COVER_SEARCH_KERNELS`: the demo part is estimated at about 3,000, the bunny at 9,800
COVER_SEARCH_MIN_CANDIDATES = 5_000

#: the kernels a plan with an arm (``robot.model`` other than ``"none"``) adds: the forward
#: kinematics of the reach stage (about 6 s to compile with an empty cache; the bunny's first
#: UR5e plan after an install spent 10.4 s in reach, against 1.8 s warm) and the stop-to-stop
#: leg times of the joint-space tour.  `plan_kernels` puts each where its stage runs.
ROBOT_KERNELS: tuple[tuple[str, str, str], ...] = (
    ("viewplan.robot.kinematics", "_dh_chain", f"{_C2F}, {_C1F}, {_C1F}, {_C1F}, {_C1F}, float64[:, :, :, ::1]"),
    ("viewplan.robot.ordering", "_min_pair_times", f"{_C3F}, boolean[:, ::1], {_C1F}, {_C1F}, {_C2F}"),
)

#: the kernels an arm read from its URDF adds, in the reach stage: its links' mesh self-collision
#: (`viewplan.robot.self_collision`), and for an arm with neither UR nor OPW geometry (a ``chain``
#: model, such as the Panda) the numerical IK (`viewplan.robot.numeric_ik`, its callees with it)
URDF_KERNELS: tuple[tuple[str, str, str], ...] = (
    ("viewplan.robot.self_collision", "_posed_near_edges",
     f"{_C2F}, {_C2I}, {_C3F}, {_C2F}, {_C1F}, {_C1F}, {_C3F}, boolean[:, ::1]"),
)
NUMERIC_IK_KERNELS: tuple[tuple[str, str, str], ...] = (
    ("viewplan.robot.numeric_ik", "_ik_kernel",
     f"{_C3F}, {_C2F}, {_C1I}, {_C1I}, {_C3F}, {_C2F}, {_C1F}, {_C1F}, {_C1F}, int64, float64, float64, float64, "
     f"float64, float64, int64, float64, {_C3F}, boolean[:, ::1]"),
)

#: the kernel of the default list after which each of the arm's kernels runs in a plan with an arm:
#: reach after the visibility chunks (before their merge), the joint-space tour after the Cartesian tour
_ROBOT_AFTER = {"_dh_chain": "_candidates", "_ik_kernel": "_candidates", "_posed_near_edges": "_candidates",
                "_min_pair_times": "_deposit"}


def plan_kernels(*, robot: bool = False, urdf: bool = False, numeric_ik: bool = False,
                 cover_search: bool = True) -> tuple[tuple[str, str, str], ...]:
    """The kernels of a plan in the order its stages call them; with ``robot`` the arm's inserted,
    with ``urdf`` (an arm from its URDF) `URDF_KERNELS` too, with ``numeric_ik`` `NUMERIC_IK_KERNELS`;
    without ``cover_search``, none of `COVER_SEARCH_KERNELS` (a stage that calls one compiles it then).

    In stage order, because a stage that calls a kernel the warm-up has not reached yet waits
    for numba's compiler lock while the warm-up compiles the kernels before it: with the arm's
    kernels at the end, the bunny's first UR5e reach after an install took 14.2 s.
    """
    default = DEFAULT_PLAN_KERNELS if cover_search else tuple(
        k for k in DEFAULT_PLAN_KERNELS if k not in COVER_SEARCH_KERNELS)
    if not robot:
        return default
    arm = ROBOT_KERNELS[:1] + (NUMERIC_IK_KERNELS if numeric_ik else ()) + (URDF_KERNELS if urdf else ()) + ROBOT_KERNELS[1:]
    after: dict[str, list[tuple[str, str, str]]] = {}
    for module, name, types in arm:
        after.setdefault(_ROBOT_AFTER[name], []).append((module, name, types))
    out: list[tuple[str, str, str]] = []
    for entry in default:
        out.append(entry)
        out.extend(after.get(entry[1], ()))
    return tuple(out)


@dataclass(frozen=True)
class WarmReport:
    """What `warm_kernels` did: kernels loaded from numba's cache, compiled, and its time (s)."""

    loaded: int
    compiled: int
    seconds: float


def kernel_signature(types: str) -> tuple:
    """The tuple of numba types a call with these argument types gives, e.g. ``"float64[::1], int64"``."""
    from numba.core import sigutils

    args, _ = sigutils.normalize_signature(f"({types},)")
    return tuple(args)


def load_kernels(kernels: Sequence[tuple[str, str, str]] = DEFAULT_PLAN_KERNELS) -> list[tuple[Any, tuple]]:
    """Import the modules of ``kernels``; (numba dispatcher, argument types) pairs for `warm_kernels`.

    Done apart from the compiling, so that a caller can import in its own thread
    (two threads importing one package at once can see it half initialised).
    """
    from viewplan import _sort, masks, views
    from viewplan.coverage import candidate_points, lattice, reduction, samples, visibility
    from viewplan.geometry import grid
    from viewplan.ordering import distances, tour
    from viewplan.selection import exact, lagrangian, localsearch, partial

    modules = {m.__name__: m for m in (_sort, lattice, candidate_points, samples, grid, visibility, reduction, exact, lagrangian,
                                       localsearch, partial, distances, tour, masks, views)}
    if any(module.startswith("viewplan.robot.") for module, _, _ in kernels):
        from viewplan.robot import kinematics, numeric_ik, ordering, self_collision

        modules.update({m.__name__: m for m in (kinematics, ordering, numeric_ik, self_collision)})
    return [(getattr(modules[module], name), kernel_signature(types)) for module, name, types in kernels]


def warm_kernels(
    kernels: Sequence[tuple[Any, tuple]] | None = None, *, on_compile: Callable[[], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> WarmReport:
    """Load or compile ``kernels`` for their argument types, in order, without running them.

    Parameters
    ----------
    kernels : (dispatcher, argument types) pairs from `load_kernels` (default: those of
        `DEFAULT_PLAN_KERNELS`)
    on_compile : called once, when the first kernel turns out not to be in numba's cache
        (the command line prints what it is doing then)
    stop : asked before each kernel; True ends the warming there (a process about to exit
        must not leave LLVM compiling while the interpreter shuts down)

    Returns
    -------
    WarmReport
    """
    t0 = time.perf_counter()
    loaded = compiled = 0
    for dispatcher, signature in load_kernels() if kernels is None else kernels:
        if stop is not None and stop():
            break
        misses = sum(dispatcher.stats.cache_misses.values())
        dispatcher.compile(signature)
        if sum(dispatcher.stats.cache_misses.values()) > misses:
            compiled += 1
            if compiled == 1 and on_compile is not None:
                on_compile()
        else:
            loaded += 1
    return WarmReport(loaded, compiled, time.perf_counter() - t0)


