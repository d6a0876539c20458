"""How big a plan will be, from the part as read and the configuration, before building any of it.

A part 18 m across is under the implausible-size limit of 1,000 scan distances, yet
refining it to the default 2.4 mm edges alone would take over a billion faces: the
``part`` stage grows for minutes until the machine runs out of memory.  The command
line therefore estimates, from the cleaned mesh *as read* (face areas and longest
edges, the area, the face count) and the configuration, the refined faces, the
coverage elements, the candidates, the rays and measurable pairs of the visibility
stage and the plan's peak resident memory, and refuses, in one line naming the
figures and the remedy, a plan above ``execution.memory_gb`` or ``execution.max_rays``
(`check_plan_size`).  Nothing here builds a refined face, a sample or a ray: the cost
is a few vectorised passes over the faces as read.

Every formula is an upper-side estimate calibrated on measured runs (2026-12-18, AMD
EPYC, 2 cores; the table is in each constant's comment and in `CALIBRATION`):

refined faces
    per face as read with longest edge ``e`` and area ``a``, for the limit ``L``
    (`viewplan.config.PlanConfig.resolved_max_edge_mm`): 1 if ``e <= L`` (refinement
    leaves it), else ``max(2, 7.0 a / L^2, 2.8 e / L)`` (area term: well-shaped
    pieces after longest-edge bisection; length term: a sliver on a curved surface,
    which no coplanar flip can repair, is cut along its length).  Fitted on 14 runs
    of `viewplan.geometry.refine.refine_mesh` (7 parts, limits 0.3-2.4 mm): 0.85-1.34
    of the measured count (NIST CTC-01 from STEP: 15,066 -> 1,790,482 measured,
    1.52 M estimated; the bunny to 0.85 mm: 464,048 measured, 555 k estimated).
coverage elements
    the refined faces (``coverage`` by faces: one element a face before the merge).
candidates
    rule ``faces``: ``seed_fraction`` of the refined faces; rule ``surface``: one per
    square of the curved spacing (`_CANDIDATES_PER_CURVED_CELL`), the spacing raised as
    `viewplan.coverage.candidate_points` raises it for its dense-sample cap, plus the top-up.
    Measured per square of the curved spacing: demo part 0.88, bunny 0.41, NIST
    CTC-01 1.17 (valid candidates, top-up included).
rays
    each candidate casts one ray per face centroid that passes its frustum, depth of
    view and glance tests: at most the faces in ``_SEEN_FOOTPRINT_FRACTION`` of the
    camera's footprint square (the flat plate CTC-01 measured 0.45; the demo part
    0.11, the bunny 0.13), at most every face.
measurable pairs
    at most the rays (measured 0.996-0.999 of them).
peak memory
    ``_BASE_GIB`` (interpreter, numba, Open3D, Prefect, Rerun) + the occupancy grid
    (``points_per_axis^3`` voxels, `_GRID_BYTES_PER_VOXEL`) + `_BYTES_PER_FACE` per
    refined face (mesh, Open3D scene, face blocks, set signatures, per-face diagnosis
    and recording arrays) + the ray batches in flight (``local_workers`` chunks of at
    most `viewplan.coverage.visibility.RAY_BATCH` rays, `_BYTES_PER_RAY` each) +
    `_BYTES_PER_PAIR` per measurable pair (chunk results and the element matrix after
    the merge).  The exact cover and the lower bound are left out: they estimate their
    own model and step aside above ``execution.memory_gb``.

Glossary: f faces as read.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from viewplan.errors import InputError

__all__ = [
    "PlanEstimate",
    "PlanTooLargeError",
    "CALIBRATION",
    "estimate_refined_faces",
    "estimate_candidates",
    "estimate_plan",
    "estimate_plan_for_mesh",
    "check_plan_size",
]

#: refinement, area term: pieces per L^2 of a face's area (well-shaped pieces after bisection)
_REFINE_AREA_PER_L2 = 7.0
#: refinement, length term: pieces per L of a face's longest edge (slivers on curved surface)
_REFINE_PIECES_PER_L = 2.8
#: rule 'surface': candidates per square of the curved spacing (measured 0.41-1.17, top-up included)
_CANDIDATES_PER_CURVED_CELL = 1.0
#: share of the footprint square whose faces a candidate tests with a ray (flat plate: 0.45)
_SEEN_FOOTPRINT_FRACTION = 0.45
#: what every plan holds whatever the part (the demo part's whole plan peaks at 0.64 GiB)
_BASE_GIB = 0.45
#: occupancy grid, its sight lines' room (one byte, about ten while it is made) and two distance
#: fields in flight, bytes per grid point
_GRID_BYTES_PER_VOXEL = 26
#: per refined face over the whole plan (4.7 M-face part: about 8.6 GB peak, 0.6 GB of it the recording)
_BYTES_PER_FACE = 1300
#: per ray of a batch in flight (Open3D's inputs and outputs, candidate indices, the sort key)
_BYTES_PER_RAY = 100
#: a coverage sample while the plan holds it (points, normals, areas, blocks, face weights, element index)
_BYTES_PER_SAMPLE = 400
#: a dense point while the samples are made (`viewplan.coverage.samples`: points, faces, owners, the tree query)
_BYTES_PER_DENSE_POINT = 120
#: per measurable pair (int32 chunk results, streamed; the element matrix after the merge, an eighth of them)
_BYTES_PER_PAIR = 0.5

#: the measured runs the constants are calibrated on (default settings unless ``config`` says)
CALIBRATION: tuple[dict[str, Any], ...] = (
    {"part": "demo part (viewplan demo)", "faces": 336, "refined": 5_774, "candidates": 504,
     "rays": 402_060, "pairs": 400_405, "peak_gib": 0.672},
    {"part": "bunny_45k.ply", "faces": 45_596, "refined": 45_596, "candidates": 4_067,
     "rays": 1_948_286, "pairs": 1_946_235, "peak_gib": 0.984},
    {"part": "nist_ctc_01_asme1_rd.stp", "faces": 15_066, "refined": 1_790_482, "candidates": 160_961,
     "pairs": 776_494_527},
)


class PlanTooLargeError(InputError):
    """A plan whose estimated memory or work exceeds the configured budget; the message has the figures."""


@dataclass(frozen=True)
class PlanEstimate:
    """What a plan will build, estimated before building any of it.

    Attributes
    ----------
    faces : int, faces as read (cleaned)
    area_mm2 : float, surface area
    max_edge_mm : float or None, the refinement limit (None: no refinement)
    refined_faces : int, faces after refinement
    elements : int, coverage units before the merge (coverage samples, or refined faces for unit 'faces')
    candidates : int, candidate poses (top-up included)
    rays : int, rays the visibility stage casts
    pairs : int, measurable (viewpoint, element) pairs, at most ``rays``
    peak_gib : float, peak resident memory of the plan without the exact cover and the bound, GiB
    memory_gb : float, the budget (`execution.memory_gb`), GiB
    max_rays : int or None, the work limit (`execution.max_rays`)
    """

    faces: int
    area_mm2: float
    max_edge_mm: float | None
    refined_faces: int
    elements: int
    candidates: int
    rays: int
    pairs: int
    peak_gib: float
    memory_gb: float
    max_rays: int | None

    def as_dict(self) -> dict[str, Any]:
        """JSON-serialisable fields."""
        return asdict(self)

    def figures(self) -> str:
        """The estimate in words: faces, candidates, rays, memory."""
        refine = (f"{self.faces:,} faces refined to {self.max_edge_mm:g} mm -> ~{_count(self.refined_faces)} faces"
                  if self.max_edge_mm is not None and self.refined_faces > self.faces
                  else f"{self.faces:,} faces")
        units = f", ~{_count(self.elements)} coverage samples" if self.elements != self.refined_faces else ""
        return (f"{refine}{units}, ~{_count(self.candidates)} candidates, ~{_count(self.rays)} rays, "
                f"~{_count(self.pairs)} measurable pairs, peak ~{self.peak_gib:,.1f} GiB")

    def describe(self) -> str:
        """One console line for a plan within its budget."""
        limits = f"execution.memory_gb = {self.memory_gb:g}"
        if self.max_rays is not None:
            limits += f", execution.max_rays = {_count(self.max_rays)}"
        return (f"estimate: {self.figures()} (the size guard's upper estimates, not the expected counts; "
                f"within {limits})")

    def refusal(self) -> str | None:
        """One line refusing a plan over its budget, with the figures and the remedy; None within it."""
        over = []
        if self.peak_gib > self.memory_gb:
            over.append(f"more than execution.memory_gb = {self.memory_gb:g}")
        if self.max_rays is not None and self.rays > self.max_rays:
            over.append(f"more rays than execution.max_rays = {_count(self.max_rays)}")
        if not over:
            return None
        remedy = ("a coarser mesh.max_edge_mm (or 'off'), " if self.max_edge_mm is not None
                  and self.refined_faces > self.faces else "")
        return (f"plan too large for its budget: {self.figures()}, {' and '.join(over)}; use "
                f"{remedy}a coarser coverage.sample_spacing_mm, a coarser candidate spacing (sampling.flat_spacing_fraction, "
                "sampling.curved_spacing_fraction), a larger footprint (camera.scan_distance_mm, fov), "
                "the right --units, or raise execution.memory_gb / execution.max_rays if the machine has them")


def _count(n: float) -> str:
    """1,234 / 12.3 k / 4.5 M / 1.2 G."""
    n = float(n)
    for scale, unit in ((1e9, " G"), (1e6, " M"), (1e3, " k")):
        if n >= 10 * scale:
            return f"{n / scale:,.1f}{unit}" if n < 100 * scale else f"{n / scale:,.0f}{unit}"
    return f"{n:,.0f}"


def estimate_refined_faces(face_area: np.ndarray, longest_edge: np.ndarray, max_edge_mm: float | None) -> int:
    """Faces after `viewplan.geometry.refine.refine_mesh` to ``max_edge_mm``, estimated per face.

    Parameters
    ----------
    face_area : (f,) float, mm^2
    longest_edge : (f,) float, mm
    max_edge_mm : float or None
        The limit L; None: no refinement (the face count).

    Returns
    -------
    int
        ``sum(1 if e <= L else max(2, 7.0 a / L^2, 2.8 e / L))``, rounded up.
    """
    face_area = np.asarray(face_area, dtype=np.float64)
    longest_edge = np.asarray(longest_edge, dtype=np.float64)
    if face_area.ndim != 1 or face_area.shape != longest_edge.shape:
        raise ValueError(f"face_area and longest_edge must be (f,), got {face_area.shape} and {longest_edge.shape}")
    if max_edge_mm is None:
        return int(face_area.size)
    if not max_edge_mm > 0:
        raise ValueError(f"max_edge_mm must be positive, got {max_edge_mm}")
    L = float(max_edge_mm)
    split = longest_edge > L  # (f,) faces the refinement cuts
    pieces = np.maximum(_REFINE_AREA_PER_L2 * face_area / L**2, _REFINE_PIECES_PER_L * longest_edge / L)
    pieces = np.where(split, np.maximum(pieces, 2.0), 1.0)  # (f,)
    return int(math.ceil(float(pieces.sum())))


def estimate_candidates(config: Any, area_mm2: float, refined_faces: int) -> int:
    """Candidate poses of a plan (top-up included), estimated from the area and the sampling rule.

    Parameters
    ----------
    config : viewplan.config.PlanConfig
    area_mm2 : float
    refined_faces : int

    Returns
    -------
    int
    """
    from viewplan.coverage.candidate_points import _DENSE_MAX, _DENSE_PER_CELL

    s = config.sampling
    if s.rule == "faces":
        return max(1, int(math.ceil(s.seed_fraction * refined_faces)))
    spacing = config.candidate_spacing()
    # the sampler raises the curved spacing where its dense sample would exceed its cap
    curved = max(float(spacing["curved_mm"]), math.sqrt(_DENSE_PER_CELL * area_mm2 / _DENSE_MAX))
    return max(1, int(s.min_candidates), int(math.ceil(_CANDIDATES_PER_CURVED_CELL * area_mm2 / curved**2)))


def estimate_plan(
    config: Any, *, area_mm2: float, face_area: np.ndarray, longest_edge: np.ndarray
) -> PlanEstimate:
    """Estimate a plan's size from the part as read and its configuration.

    Parameters
    ----------
    config : viewplan.config.PlanConfig
    area_mm2 : float, the part's surface area
    face_area : (f,) float, mm^2, faces as read (cleaned, before refinement)
    longest_edge : (f,) float, mm

    Returns
    -------
    PlanEstimate
    """
    from viewplan.coverage.visibility import RAY_BATCH

    from viewplan.coverage.samples import DENSE_MAX, DENSE_PER_SAMPLE, estimate_sample_count

    faces = int(np.asarray(face_area).size)
    max_edge = config.resolved_max_edge_mm()
    refined = estimate_refined_faces(face_area, longest_edge, max_edge)
    candidates = estimate_candidates(config, area_mm2, refined)
    spacing = config.sample_spacing_mm()
    # samples: at most the curved spacing's count (all of the surface turning), the memory's worst case
    units = refined if spacing is None else estimate_sample_count(area_mm2, config.curved_sample_spacing_mm())
    dense = 0 if spacing is None else min(DENSE_MAX, DENSE_PER_SAMPLE * units)
    mean_unit_mm2 = area_mm2 / max(units, 1)
    fp = config.footprint_mm()
    per_view = min(float(units), _SEEN_FOOTPRINT_FRACTION * fp * fp / max(mean_unit_mm2, 1e-300))
    rays = int(math.ceil(candidates * per_view))
    pairs = rays
    ex = config.execution
    chunk_rays = min(float(RAY_BATCH), min(config.visibility.chunk_viewpoints, candidates) * per_view)
    peak_bytes = (
        _BASE_GIB * (1 << 30)
        + _GRID_BYTES_PER_VOXEL * float(config.grid.points_per_axis) ** 3
        + _BYTES_PER_FACE * float(refined)
        + _BYTES_PER_SAMPLE * float(units if spacing is not None else 0)
        + _BYTES_PER_DENSE_POINT * float(dense)
        + _BYTES_PER_RAY * chunk_rays * min(ex.local_workers, max(1, math.ceil(candidates / config.visibility.chunk_viewpoints)))
        + _BYTES_PER_PAIR * float(pairs)
    )
    return PlanEstimate(
        faces=faces, area_mm2=float(area_mm2), max_edge_mm=max_edge, refined_faces=refined, elements=units,
        candidates=candidates, rays=rays, pairs=pairs, peak_gib=peak_bytes / (1 << 30),
        memory_gb=float(ex.memory_gb), max_rays=getattr(ex, "max_rays", None),
    )


def estimate_plan_for_mesh(mesh: Any, config: Any) -> PlanEstimate:
    """`estimate_plan` of a cleaned ``trimesh.Trimesh`` (mm) as read, before refinement."""
    tri = np.asarray(mesh.triangles, dtype=np.float64)  # (f, 3, 3)
    edges = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)  # (f, 3)
    return estimate_plan(config, area_mm2=float(mesh.area), face_area=np.asarray(mesh.area_faces),
                         longest_edge=edges.max(axis=1))


def check_plan_size(mesh: Any, config: Any) -> PlanEstimate:
    """The plan's estimate, or a refusal if it exceeds ``execution.memory_gb`` or ``execution.max_rays``.

    Raises
    ------
    PlanTooLargeError
        One line with the estimate and the remedy.
    """
    estimate = estimate_plan_for_mesh(mesh, config)
    why = estimate.refusal()
    if why is not None:
        raise PlanTooLargeError(why)
    return estimate
