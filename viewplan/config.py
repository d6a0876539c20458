"""The one validated configuration of a plan: camera, mesh input, every stage.

All lengths are millimetres, all angles degrees (converted to radians inside the
core).  Every model forbids unknown keys, so a typo in a TOML file is an error
naming the key rather than a silently ignored default.  The defaults are the
study's bunny settings (chapter 4.1 and 4.4 of the reference study).
"""

from __future__ import annotations

import json
import math
import tomllib
import typing
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator

from viewplan._strict import MAX_COUNT, MAX_LENGTH_MM, MAX_SECONDS, MAX_WORK, Coordinate, StrictSettings
from viewplan.errors import InputError
from viewplan.robot.config import RobotConfig

__all__ = [
    "CameraConfig",
    "MeshConfig",
    "SamplingConfig",
    "VisibilityConfig",
    "GreedyConfig",
    "WeightedConfig",
    "AnnealingConfig",
    "ExactConfig",
    "SelectionConfig",
    "GridConfig",
    "DistanceConfig",
    "TourConfig",
    "MaskConfig",
    "ExecutionConfig",
    "PlanConfig",
    "ConfigError",
    "load_config",
    "dump_toml",
    "toml_value",
    "allowed_range",
    "changed_settings",
]


class CameraConfig(StrictSettings):
    """Camera and scanning parameters (study 3.2.1, 4.1)."""

    scan_distance_mm: float = Field(
        20.0,
        gt=0,
        le=MAX_LENGTH_MM,
        description="offset of the camera from its seed face along the normal (mm), inside the depth of view",
    )
    fov_h_deg: float = Field(120.0, gt=0, lt=180, description="horizontal angular field of view (deg, 0-180)")
    fov_v_deg: float = Field(120.0, gt=0, lt=180, description="vertical angular field of view (deg, 0-180)")
    dov_min_mm: float = Field(18.0, ge=0, le=MAX_LENGTH_MM, description="near end of the depth of view (mm)")
    dov_max_mm: float = Field(22.0, gt=0, le=MAX_LENGTH_MM,
                              description="far end of the depth of view (mm), beyond dov_min_mm")
    dov_mode: Literal["axial", "radial"] = Field(
        "axial",
        description="'axial': depth measured along the optical axis (the study's text); "
        "'radial': Euclidean distance from the camera origin (no unit: a choice)",
    )
    glance_max_deg: float = Field(
        60.0, gt=0, le=90, description="largest angle between face normal and the ray to the camera (deg, 0-90)"
    )
    sphere_radius_mm: float = Field(
        4.0, ge=0, le=MAX_LENGTH_MM, description="radius of the camera's collision sphere (mm), below scan_distance_mm"
    )

    @model_validator(mode="after")
    def _consistent(self) -> "CameraConfig":
        if self.dov_min_mm >= self.dov_max_mm:
            raise ValueError(
                f"camera.dov_min_mm ({self.dov_min_mm}) must be below camera.dov_max_mm ({self.dov_max_mm}): "
                "a depth of view of zero or negative width measures nothing"
            )
        if not self.dov_min_mm <= self.scan_distance_mm <= self.dov_max_mm:
            raise ValueError(
                f"camera.scan_distance_mm ({self.scan_distance_mm}) lies outside the depth of view "
                f"[camera.dov_min_mm, camera.dov_max_mm] = [{self.dov_min_mm}, {self.dov_max_mm}] mm: "
                "every seed face would be out of focus; move it inside"
            )
        if self.sphere_radius_mm >= self.scan_distance_mm:
            raise ValueError(
                f"camera.sphere_radius_mm ({self.sphere_radius_mm}) must be smaller than "
                f"camera.scan_distance_mm ({self.scan_distance_mm}): every pose would collide with its own seed face"
            )
        return self


class MeshConfig(StrictSettings):
    """How the part file is read and cleaned."""

    @model_validator(mode="after")
    def _positive_edge(self) -> "MeshConfig":
        if isinstance(self.max_edge_mm, float) and not 0 < self.max_edge_mm <= MAX_LENGTH_MM:
            raise ValueError(f"mesh.max_edge_mm must be a length > 0 and <= {MAX_LENGTH_MM} (mm), 'auto' or 'off', "
                             f"got {self.max_edge_mm}")
        return self

    units: Literal["mm", "m", "cm", "in"] = Field(
        "mm", description="length unit of the file's coordinates (mm, m, cm or in)"
    )
    repair: bool = Field(False, description="fill holes of an open mesh instead of refusing it (true/false)")
    max_edge_mm: float | Literal["auto", "off"] = Field(
        "off",
        description="refine faces until no edge is longer than this (mm); 'off' (default) keeps the mesh as read, "
        "'auto' derives the length from the camera (for coverage.unit 'faces': the study's per-face rule needs "
        "faces smaller than the footprint)",
    )
    step_linear_tol_mm: float = Field(0.05, gt=0, le=MAX_LENGTH_MM,
                                      description="STEP tessellation: largest chordal deviation (mm)")
    step_angular_tol_deg: float = Field(
        5.0, gt=0, lt=90, description="STEP tessellation: largest angular deviation (deg, 0-90)"
    )
    implausible_size: Literal["refuse", "warn"] = Field(
        "refuse",
        description="a part less than 0.1 or more than 1000 scan distances across (most likely a file in other "
        "units): 'refuse' names the likely --units, 'warn' plans it anyway (no unit: a choice)",
    )


class SamplingConfig(StrictSettings):
    """Candidate positions on the surface (study 3.2.1 steps 1-2).

    ``rule = "surface"`` (default) sets the candidates per unit area from the camera's
    footprint and the surface's curvature (`viewplan.coverage.candidate_points`), so their number follows
    the area to cover, not the face count; ``rule = "faces"`` is the study's rule (samples
    as a fraction of the face count, one candidate per sampled face).
    """

    rule: Literal["surface", "faces"] = Field(
        "surface",
        description="'surface': spacing from the camera footprint and curvature; 'faces': the study's rule "
        "(seed_fraction of the face count)",
    )
    seed_fraction: float = Field(
        0.10, gt=0, le=1.0, description="rule 'faces': sampled points as a fraction of the face count (dimensionless)"
    )
    flat_spacing_fraction: float = Field(
        0.25, gt=0, le=2.0,
        description="rule 'surface': candidate spacing on flat surface as a fraction of the camera footprint side "
        "(dimensionless; the footprint is 69.3 mm for the study's camera)",
    )
    curved_spacing_fraction: float = Field(
        0.035, gt=0, le=2.0,
        description="rule 'surface': spacing where the normal turns fast, as a fraction of the footprint side "
        "(dimensionless)",
    )
    turn_full_deg: float = Field(
        45.0, gt=0, le=180,
        description="rule 'surface': normal turn (deg) within half the flat spacing at which the curved spacing applies",
    )
    crease_deg: float = Field(
        50.0, gt=0, le=180,
        description="rule 'surface': normals further apart than this (deg) are a crease (a sharp edge whose sides "
        "are each seen from their own side, or a thin wall's far side), not a turn: they do not densify",
    )
    min_candidates: int = Field(
        3000, ge=0, le=10_000_000,
        description="rule 'surface': at least this many candidate points on any part (count; 0: no floor); where "
        "the spacings give fewer (a part a few footprints across), blue noise at one spacing fills the part up to it",
    )
    topup: bool = Field(
        True,
        description="after visibility, give every face no candidate measures a candidate of its own (its study-rule "
        "pose, thinned to the curved spacing) and cast those too",
    )

    tilt_deg: float = Field(
        50.0, ge=0, lt=90,
        description="top-up: where a point's normal pose is invalid (its camera collides, its point is occluded), "
        "try poses aimed at the same point from directions up to this far from the normal (deg, within "
        "camera.glance_max_deg; 0: normal poses only)",
    )
    tilt_rings: int = Field(3, ge=1, le=8, description="top-up tilt: cone angles tried, evenly up to tilt_deg (count)")
    tilt_azimuths: int = Field(
        12, ge=1, le=36, description="top-up tilt: azimuths tried per cone angle, at a seeded phase per point (count)"
    )

    @model_validator(mode="after")
    def _ordered(self) -> "SamplingConfig":
        if self.curved_spacing_fraction > self.flat_spacing_fraction:
            raise ValueError(
                f"sampling.curved_spacing_fraction ({self.curved_spacing_fraction}) must not exceed "
                f"sampling.flat_spacing_fraction ({self.flat_spacing_fraction})"
            )
        return self


class CoverageConfig(StrictSettings):
    """What a viewpoint measures: samples of the surface (default) or faces by their centroid (the study).

    ``unit = "samples"`` samples the surface at ``sample_spacing_mm`` (blue noise, seeded,
    `viewplan.coverage.samples`), independent of the tessellation; each sample stands for the
    area around it and is measured with the same frustum, depth, glance and occlusion tests as
    a centroid.  ``unit = "faces"`` is the study's rule: a face is measured when its centroid is.
    """

    unit: Literal["samples", "faces"] = Field(
        "samples",
        description="'samples': the surface sampled at sample_spacing_mm (plans alike at any tessellation); "
        "'faces': the study's rule, a face is measured when its centroid is",
    )
    sample_spacing_mm: float | Literal["auto"] = Field(
        "auto",
        description="unit 'samples': least distance between two samples where the surface is flat (mm); 'auto' is "
        "spacing_fraction of the camera footprint (0.866 mm for the study's camera)",
    )
    spacing_fraction: float = Field(
        0.0125, gt=0, le=1.0,
        description="unit 'samples', spacing 'auto': the flat spacing as a fraction of the camera footprint side "
        "(dimensionless)",
    )
    curved_ratio: float = Field(
        0.5, gt=0, le=1.0,
        description="unit 'samples': the spacing where the surface turns (normals turn_deg apart within twice the "
        "flat spacing), as a fraction of the flat spacing (dimensionless; 1: one spacing everywhere)",
    )
    turn_deg: float = Field(
        3.0, ge=0, le=180,
        description="unit 'samples': normal turn within twice the flat spacing above which the curved spacing "
        "applies (deg)",
    )

    @model_validator(mode="after")
    def _positive_spacing(self) -> "CoverageConfig":
        v = self.sample_spacing_mm
        if not isinstance(v, str) and not (math.isfinite(v) and 0 < v <= MAX_LENGTH_MM):
            raise ValueError(f"coverage.sample_spacing_mm must be a length > 0 and <= {MAX_LENGTH_MM} (mm) or 'auto', "
                             f"got {v}")
        return self


class VisibilityConfig(StrictSettings):
    """Chunking of the visibility stage."""

    chunk_viewpoints: int = Field(
        1024, ge=1, le=100_000, description="viewpoints per visibility chunk, one mapped task each (count)"
    )


class GreedyConfig(StrictSettings):
    """The greedy selection by area added (the study's Method 1) has no parameters."""


class WeightedConfig(StrictSettings):
    """The weighted selection: greedy on PSO-weighted PCA features (the study's Method 2, 3.2.2.2)."""

    evaluations: int = Field(500, ge=1, le=100_000, description="cost evaluations of the PSO budget (count)")
    workers: int = Field(
        2, ge=1, le=64,
        description="candidates asked and evaluated at once, in threads "
        "(count; part of the search: the result depends on it)",
    )


class AnnealingConfig(StrictSettings):
    """The annealing selection: simulated annealing (the study's Method 3, 3.2.2.3)."""

    temperature0: float = Field(
        10.0, gt=0,
        le=1e12, description="initial temperature of the schedule "
        "(in cost units: missing area as a fraction of the measurable area)",
    )
    swaps0: float = Field(4.0, ge=1, le=1e6, description="initial number of viewpoints swapped per move (count)")
    decay: float = Field(
        5e-5, ge=0, le=1.0, description="exponential decay of temperature and swaps per iteration (1/iteration)"
    )
    iterations: int = Field(1_000_000, ge=1, le=MAX_COUNT, description="iterations of each trial (count)")
    n0: int | None = Field(
        None, ge=1, le=10_000_000,
        description="size of the first trial (viewpoints; unset: the greedy selection's count minus the step)"
    )
    n0_step: int = Field(0, ge=0, le=10_000_000,
                         description="decrement of n0 between trials (viewpoints); 0 picks one automatically")
    max_trials: int = Field(12, ge=1, le=100_000, description="trials of different sizes at most (count)")
    workers: int = Field(
        2, ge=1, le=64, description="trials run at once in threads (count; the result does not depend on it)"
    )
    trace_points: int = Field(1000, ge=2, le=1_000_000, description="trace samples kept per trial (count)")


class ExactConfig(StrictSettings):
    """Exact set cover by integer programming, and the lower bound.

    Every default limit is deterministic (iterations, nodes): the same instance gives
    the same cover and bound on any machine and under any load.  ``time_limit_s`` adds
    a wall-clock limit (off by default); a result it stops is recorded as time-limited.
    """

    node_limit: int | None = Field(
        500, ge=1, le=MAX_COUNT, description="branch-and-bound nodes of the MIP solve (count; 'none': no limit)"
    )
    lp_iteration_limit: int | None = Field(
        20_000, ge=1,
        le=MAX_COUNT,
        description="simplex iterations the MIP solve may spend, root LP included (count; 'none': no limit)",
    )
    local_search_steps: int = Field(
        200_000, ge=0,
        le=MAX_COUNT,
        description="steps of row-weighting local search from the best heuristic cover, at most (count; deterministic)",
    )
    local_search_stall: int = Field(
        50_000, ge=1,
        le=MAX_COUNT,
        description="the local search ends this many steps after its last improvement (count; deterministic)",
    )
    local_search_work: int = Field(
        10_000_000_000, ge=0,
        le=MAX_WORK,
        description="matrix entries the local search may visit in all (count; a deterministic work limit that "
        "ends the search first on parts whose viewpoints each see thousands of elements)",
    )
    mip_max_nnz: int | None = Field(
        200_000, ge=0,
        le=MAX_WORK,
        description="run the MIP only on reduced instances with at most this many nonzeros (count; 'none': always)",
    )
    lp_max_nnz: int | None = Field(
        5_000_000, ge=0,
        le=MAX_WORK,
        description="with bound = 'lp': solve the LP only on reduced instances with at most this many nonzeros, "
        "else the Lagrangian bound (count; 'none': always)",
    )
    lagrangian_work: int = Field(
        2_000_000_000, ge=1,
        le=MAX_WORK,
        description="nonzero visits the Lagrangian bound may spend in all (count; a deterministic work limit)",
    )
    ipm_iteration_limit: int = Field(
        400, ge=1, le=MAX_COUNT, description="interior-point iterations of the lower bound's LP (count)"
    )
    lp_row_generation_nnz: int = Field(
        1_000_000, ge=0,
        le=MAX_WORK,
        description="above this many nonzeros the bound's LP is solved on generated rows: the hardest rows "
        "first, then the rows its solution leaves uncovered, until none is (count); any subset's LP is a proven bound",
    )
    lp_rows_start: float = Field(
        0.3, gt=0, le=1, description="fraction of the rows (fewest columns first) of the first row-generation LP"
    )
    lp_max_rounds: int = Field(
        20, ge=1,
        le=100_000,
        description="LP solves the bound's row generation may spend in all (count; a deterministic work limit): "
        "each adds the rows the last left uncovered, until none is and the bound is the full LP's",
    )
    lp_rows_per_round: int | None = Field(
        None, ge=1,
        le=MAX_COUNT,
        description="rows a row-generation round adds at most, the most uncovered first (count; 'none': all)",
    )
    lp_full_fraction: float = Field(
        0.5, gt=0, le=1,
        description="a row-generation round that would have more than this fraction of the rows solves the full "
        "LP instead (fraction, 0-1; 1: only when every row is needed)",
    )
    bound: Literal["lagrangian", "lp"] = Field(
        "lagrangian",
        description="the proven lower bound: 'lagrangian' (smoothed dual ascent, seconds; within a few viewpoints "
        "of the LP's) or 'lp' (the LP relaxation by interior point, tighter, often minutes) (no unit: a choice)",
    )
    lagrangian_evaluations: int = Field(
        400, ge=5,
        le=MAX_COUNT,
        description="evaluations of the smoothed dual the Lagrangian bound may spend, each one pass over the "
        "nonzeros (count; a deterministic work limit)",
    )
    time_limit_s: float | None = Field(
        None, gt=0, le=MAX_SECONDS,
        description="optional wall-clock limit of each solve (s); the result may then depend on machine speed"
    )
    mip_rel_gap: float = Field(
        0.0, ge=0, le=1, description="relative optimality gap at which the MIP solve stops (fraction, 0-1)"
    )

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data: Any) -> Any:
        if isinstance(data, dict) and "lagrangian_iterations" in data:
            raise ValueError(
                "exact.lagrangian_iterations is now exact.lagrangian_evaluations (default 400): the Lagrangian "
                "bound's limit counts evaluations of its smoothed dual (each a pass over the nonzeros)"
            )
        if isinstance(data, dict) and "lp_row_rounds" in data:
            raise ValueError(
                "exact.lp_row_rounds was replaced by exact.lp_max_rounds, the LP solves in all (the first "
                "included; default 20): the bound's rows are now generated until none is left uncovered, and "
                "lp_row_rounds = n is lp_max_rounds = n + 1"
            )
        return data


#: former names of the selection methods -> their names (refused with the new name)
_RENAMED_METHODS = {"pso": "weighted", "sa": "annealing"}


class SelectionConfig(StrictSettings):
    """Viewpoint selection (study 3.2.2)."""

    method: Literal["best", "greedy", "weighted", "annealing", "exact"] = Field(
        "best",
        description="which selection feeds the tour; 'best' = the smallest full cover among best_of (no unit: a choice)",
    )
    best_of: tuple[Literal["greedy", "weighted", "annealing", "exact"], ...] = Field(
        ("greedy", "exact"),
        min_length=1,
        description="methods computed when method = 'best', each once (list of names); 'annealing' and "
        "'weighted' are left out by default: the exact stage's local search beats both on every "
        "reference part, in less time",
    )

    @model_validator(mode="before")
    @classmethod
    def _renamed_methods(cls, data: Any) -> Any:
        """Refuse the methods' former names in one line naming the current one."""
        if not isinstance(data, dict):
            return data
        for old, new in _RENAMED_METHODS.items():
            if old in data:
                raise ValueError(f"[selection.{old}] is now [selection.{new}] (the same settings)")
        best_of = data.get("best_of")
        named = [data.get("method"), *(best_of if isinstance(best_of, (list, tuple)) else [])]
        for old, new in _RENAMED_METHODS.items():
            if old in named:
                raise ValueError(f"the selection method {old!r} is now {new!r}")
        return data

    @field_validator("best_of")
    @classmethod
    def _distinct_methods(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        repeated = sorted({m for m in value if value.count(m) > 1})
        if repeated:
            raise ValueError(f"names {', '.join(repeated)} more than once; list each method once")
        return value
    target_area_fraction: float = Field(
        1.0,
        gt=0.0,
        le=1.0,
        description="share of the measurable area the selection must measure (fraction; 1 = all of it, a full "
        "cover; below 1 the fewest viewpoints measuring that share, a partial cover with its own proven bound)",
    )
    greedy: GreedyConfig = GreedyConfig()
    weighted: WeightedConfig = WeightedConfig()
    annealing: AnnealingConfig = AnnealingConfig()
    exact: ExactConfig = ExactConfig()


class GridConfig(StrictSettings):
    """Occupancy grid (study 3.2.3.1)."""

    points_per_axis: int = Field(
        200, ge=8, le=1000, description="grid points along each axis of the part's box (count)"
    )
    clearance_mm: float | None = Field(
        None,
        ge=0,
        le=MAX_LENGTH_MM,
        description="free points closer than this to the surface count as occupied (mm, below camera.scan_distance_mm; "
        "unset: the camera sphere radius)",
    )


class DistanceConfig(StrictSettings):
    """Collision-free distance matrix."""

    chunk_sources: int = Field(32, ge=1, le=10_000, description="source viewpoints per distance-matrix chunk (count)")


class TourConfig(StrictSettings):
    """Ant colony optimisation and local-search polish (study 3.2.3.2)."""

    ants: int = Field(40, ge=1, le=100_000, description="ants per iteration (count)")
    iterations: int = Field(200, ge=1, le=MAX_COUNT, description="colony iterations (count)")
    alpha: float = Field(1.0, ge=0, le=100.0,
                         description="weight of the pheromone in the choice (exponent, dimensionless)")
    beta: float = Field(
        10.0, ge=0, le=100.0, description="weight of the inverse distance in the choice (exponent, dimensionless)"
    )
    rho: float = Field(0.5, gt=0, le=1, description="pheromone evaporation per iteration (fraction, 0-1)")
    q: float = Field(10.0, gt=0, le=1e12, description="pheromone deposited per tour, divided by its length (mm)")
    polish: bool = Field(True, description="improve the best tour by local search (true/false)")
    closed: bool = Field(True, description="closed tour back to the start, or an open path (true/false)")
    home_mm: tuple[Coordinate, Coordinate, Coordinate] | None = Field(
        None, description="fixed start position (robot home) in the part frame (mm, [x, y, z]; unset: none)"
    )


class MaskConfig(StrictSettings):
    """Per-viewpoint binary masks (study 3.2.4)."""

    width_px: int = Field(512, ge=8, le=8192, description="mask width (pixels)")
    height_px: int = Field(512, ge=8, le=8192, description="mask height (pixels)")
    sigma_px: float = Field(1.0, ge=0, le=1000.0, description="Gaussian smoothing before the Otsu threshold (pixels)")
    chunk_stops: int = Field(32, ge=1, le=10_000, description="masks per mapped task (count)")


class ExecutionConfig(StrictSettings):
    """Where mapped chunk tasks run, and the memory a stage may use.

    ``dask_address`` and ``local_workers`` change no result (they are in no cache key);
    ``memory_gb`` can make a stage step aside, so the stages it guards key on it.
    """

    dask_address: str | None = Field(
        None, pattern=r"^(tcp|tls|inproc|ucx)://.+", description="existing Dask scheduler, e.g. tcp://127.0.0.1:8786"
    )
    local_workers: int = Field(2, ge=1, le=256, description="threads of the local task runner")
    memory_gb: float = Field(
        6.0, gt=0, le=4096,
        description="memory a stage may use (GiB; default suits an 8 GB machine): a stage whose estimate exceeds "
        "it steps aside with a reason instead of running out of memory; a plan whose estimated peak "
        "(viewplan.estimate) exceeds it is refused before it starts",
    )
    max_rays: int | None = Field(
        20_000_000_000, ge=1,
        le=MAX_WORK,
        description="a plan whose visibility stage is estimated to cast more rays than this is refused before it "
        "starts (count, a work limit: about 50 min of casting on 2 cores; unset: no limit)",
    )


class PlanConfig(StrictSettings):
    """Everything a plan depends on besides the part itself."""

    seed: int = Field(0, ge=0, le=2**32 - 1, description="random seed of every stochastic stage (integer, 0 to 2^32-1)")
    camera: CameraConfig = CameraConfig()
    mesh: MeshConfig = MeshConfig()
    sampling: SamplingConfig = SamplingConfig()
    coverage: CoverageConfig = CoverageConfig()
    visibility: VisibilityConfig = VisibilityConfig()
    selection: SelectionConfig = SelectionConfig()
    grid: GridConfig = GridConfig()
    distances: DistanceConfig = DistanceConfig()
    tour: TourConfig = TourConfig()
    masks: MaskConfig = MaskConfig()
    execution: ExecutionConfig = ExecutionConfig()
    robot: RobotConfig = RobotConfig()

    @model_validator(mode="after")
    def _tilt_within_glance(self) -> "PlanConfig":
        if self.sampling.tilt_deg > self.camera.glance_max_deg:
            raise ValueError(
                f"sampling.tilt_deg ({self.sampling.tilt_deg}) must not exceed camera.glance_max_deg "
                f"({self.camera.glance_max_deg}): a pose tilted further sees its own point beyond the glance limit"
            )
        return self

    @model_validator(mode="after")
    def _clearance_below_scan_distance(self) -> "PlanConfig":
        c = self.grid.clearance_mm
        if c is not None and c >= self.camera.scan_distance_mm:
            raise ValueError(
                f"grid.clearance_mm ({c}) must be below camera.scan_distance_mm ({self.camera.scan_distance_mm}): "
                "every viewpoint would lie inside the clearance and no leg could reach it"
            )
        return self

    @property
    def clearance_mm(self) -> float:
        """Grid clearance in mm, resolved against the camera sphere radius."""
        c = self.grid.clearance_mm
        return self.camera.sphere_radius_mm if c is None else c

    def footprint_mm(self) -> float:
        """Side of the square the camera measures on a plane facing it at the scanning distance, mm."""
        from viewplan.coverage.candidate_points import footprint_side_mm

        c = self.camera
        return footprint_side_mm(c.scan_distance_mm, c.fov_h_deg, c.fov_v_deg, c.glance_max_deg)

    def candidate_spacing(self) -> dict | None:
        """Rule 'surface': ``flat_mm``, ``curved_mm``, ``turn_full_deg`` from the footprint; rule 'faces': None."""
        s = self.sampling
        if s.rule == "faces":
            return None
        fp = self.footprint_mm()
        return {
            "flat_mm": s.flat_spacing_fraction * fp,
            "curved_mm": s.curved_spacing_fraction * fp,
            "turn_full_deg": s.turn_full_deg,
            "crease_deg": s.crease_deg,
            "min_count": s.min_candidates,
        }

    def sample_spacing_mm(self) -> float | None:
        """Coverage sample spacing in mm (None: coverage.unit 'faces')."""
        c = self.coverage
        if c.unit == "faces":
            return None
        if c.sample_spacing_mm == "auto":
            from viewplan.coverage.samples import coverage_spacing_mm

            return coverage_spacing_mm(self.footprint_mm(), c.spacing_fraction)
        return float(c.sample_spacing_mm)

    def curved_sample_spacing_mm(self) -> float | None:
        """Coverage sample spacing where the surface turns, mm (None: coverage.unit 'faces')."""
        flat = self.sample_spacing_mm()
        return None if flat is None else flat * self.coverage.curved_ratio

    def topup_spacing_mm(self) -> float:
        """Spacing of the top-up candidates, mm: with coverage samples the flat sample spacing (0.866 mm for the
        study's camera); with the faces rule half the curved candidate spacing (1.21 mm)."""
        faces = 0.5 * self.sampling.curved_spacing_fraction * self.footprint_mm()
        flat = self.sample_spacing_mm()
        return faces if flat is None else min(faces, flat)

    def resolved_max_edge_mm(self) -> float | None:
        """The refinement edge length in mm (None: no refinement)."""
        v = self.mesh.max_edge_mm
        if v == "off":
            return None
        if v == "auto":
            from viewplan.geometry.refine import default_max_edge_for

            return float(default_max_edge_for(self.camera))
        return float(v)

    def updated(self, **sections: dict[str, Any]) -> "PlanConfig":
        """Return a validated copy with some sections' fields overridden."""
        data = self.model_dump()
        for name, values in sections.items():
            if isinstance(values, dict):
                data[name] = {**data[name], **values}
            else:
                data[name] = values
        return PlanConfig.model_validate(data)


class ConfigError(InputError):
    """A configuration file or value that cannot be used; the message names the field."""


#: the remedy every configuration error ends with
_CONFIG_REMEDY = "every field, its unit and default: viewplan config --defaults"


def _field_path(loc: tuple) -> str:
    """A pydantic error location as the dotted TOML field (union-member tags such as ``float`` dropped)."""
    parts = []
    for p in loc:
        text = str(p)
        if isinstance(p, str) and ("[" in text or text in ("float", "int", "str", "bool", "none", "tuple", "list")):
            continue
        parts.append(text)
    return ".".join(parts) or "(root)"


def _field_info(loc: tuple) -> Any:
    """The pydantic field a validation error's location names (None: a section, a list item's own key)."""
    model: Any = PlanConfig
    info = None
    for part in loc:
        if isinstance(part, int) or not isinstance(part, str):
            continue
        fields = getattr(model, "model_fields", None) if isinstance(model, type) else None
        if fields is None or part not in fields:
            return None if part in ("float", "int", "str", "bool", "none", "tuple", "list") else info
        info = fields[part]
        model = next((t for t in _member_types(info.annotation) if isinstance(t, type) and issubclass(t, BaseModel)),
                     None)
    return info


def _member_types(annotation: Any) -> list[Any]:
    """The types an annotation admits, unions, optionals and tuples opened (``tuple[Box, ...]`` -> Box)."""
    args = typing.get_args(annotation)
    if not args:
        return [annotation]
    return [t for a in args for t in _member_types(a)]


_BOUND_WORDS = (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="), ("min_length", "at least"),
                ("max_length", "at most"))


def _kind(t: Any) -> list[str]:
    """Words for what one type admits (``float`` -> a finite number, a fixed tuple -> a list of n ...)."""
    origin, args = typing.get_origin(t), typing.get_args(t)
    if t is type(None):
        return ["unset"]
    if origin is typing.Annotated:  # an item type with its bounds (`viewplan._strict.Coordinate`)
        bounds = [f"{word} {getattr(m, name)}" for m in args[1:] for name, word in _BOUND_WORDS
                  if getattr(m, name, None) is not None]
        return [w + (" " + " and ".join(bounds) if bounds else "") for w in _kind(args[0])]
    if origin is Literal:
        return [repr(v) for v in args]
    if origin is tuple:
        items = " or ".join(dict.fromkeys(w for a in args if a is not Ellipsis for w in _kind(a)))
        return [f"a list, each item {items}" if Ellipsis in args else f"a list of {len(args)} values, each {items}"]
    if args:  # a union
        return [w for a in args for w in _kind(a)]
    if isinstance(t, type) and issubclass(t, BaseModel):
        return ["a table"]
    return [{bool: "true or false", int: "an integer", float: "a finite number", str: "text"}.get(t, str(t))]


def allowed_range(info: Any) -> str:
    """What a field accepts, in words: its kind (number, integer, one of ..., list) and its bounds."""
    kinds = " or ".join(dict.fromkeys(_kind(info.annotation)))
    bounds = [f"{word} {getattr(m, name)}" + (" items" if name.endswith("length") else "")
              for m in info.metadata for name, word in _BOUND_WORDS if hasattr(m, name)]
    return kinds + (", " + " and ".join(bounds) if bounds else "")


def _nearest_key(loc: tuple) -> str | None:
    """The valid key of the same section closest in spelling to the unknown key at ``loc``; None if none is close."""
    import difflib

    model: Any = PlanConfig
    for part in loc[:-1]:
        if not isinstance(part, str):
            continue
        info = model.model_fields.get(part) if isinstance(model, type) and issubclass(model, BaseModel) else None
        if info is None:
            return None
        model = next((t for t in _member_types(info.annotation) if isinstance(t, type) and issubclass(t, BaseModel)),
                     None)
    if not loc or not (isinstance(model, type) and issubclass(model, BaseModel)):
        return None
    close = difflib.get_close_matches(str(loc[-1]), list(model.model_fields), n=1, cutoff=0.6)
    return close[0] if close else None


def _format_validation(err: ValidationError) -> str:
    """One line naming every wrong field, what is wrong and what it accepts, then the remedy.

    An unknown key names the valid key of its section nearest in spelling
    (``did you mean `scan_distance_mm`?``)."""
    by_field: dict[str, list[str]] = {}
    ranges: dict[str, str] = {}
    for e in err.errors():
        msg = " ".join(e["msg"].removeprefix("Value error, ").split())
        if e["type"] == "extra_forbidden":
            near = _nearest_key(tuple(e["loc"]))
            msg = (f"unknown key; did you mean `{near}`?" if near else
                   "unknown key (not a setting of this section)" if len(e["loc"]) > 1 else "unknown section")
        loc = _field_path(e["loc"])
        msgs = by_field.setdefault(loc, [])
        if msg not in msgs:
            msgs.append(msg)
        info = _field_info(tuple(e["loc"])) if e["type"] not in ("extra_forbidden", "value_error") else None
        if info is not None and loc not in ranges:
            ranges[loc] = allowed_range(info)
    lines = [f"{loc}: {' or '.join(msgs)}" + (f" (allowed: {ranges[loc]})" if loc in ranges else "")
             for loc, msgs in by_field.items()]
    return "invalid configuration: " + "; ".join(lines) + f" ({_CONFIG_REMEDY})"


def load_config(path: str | Path | None = None, **overrides: Any) -> PlanConfig:
    """Read a TOML configuration (or the defaults) and validate it.

    Parameters
    ----------
    path : str or Path or None
        TOML file; None gives the study's defaults.
    **overrides : dict
        Section name -> field values applied on top of the file.

    Raises
    ------
    ConfigError
        Unreadable TOML, unknown keys or impossible values, naming the field.
    """
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"configuration file not found: {p} (check the path)") from None
        except OSError as exc:
            raise ConfigError(f"configuration file cannot be read: {p}: {exc.strerror or type(exc).__name__}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            msg = " ".join(str(exc).split())
            raise ConfigError(f"configuration file {p} is not valid TOML: {msg} ({_CONFIG_REMEDY})") from None
    for key, value in overrides.items():
        if isinstance(value, dict):
            data[key] = {**data.get(key, {}), **value}
        else:
            data[key] = value
    try:
        return PlanConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_validation(err)) from None


def toml_value(v: Any, *, non_finite: bool = False) -> str:
    """One value as TOML text (scalars, lists, inline tables from dicts or sections).

    A non-finite float raises ValueError: no setting may hold one, and a configuration written
    here must read back.  ``non_finite=True`` writes ``nan``, ``inf`` and ``-inf`` instead, for
    a file meant to be refused (the settings campaign of ``bench.fuzz``).
    """
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isfinite(v):
            return repr(v)
        if not non_finite:
            raise ValueError("TOML cannot hold non-finite floats")
        return "nan" if v != v else ("inf" if v > 0 else "-inf")
    if isinstance(v, str):
        # JSON's string escapes are TOML's (control characters included); DEL TOML wants escaped too
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x, non_finite=non_finite) for x in v) + "]"
    if isinstance(v, BaseModel):  # inline table, e.g. one robot.keep_out box
        v = {k: x for k, x in v.model_dump().items() if x is not None}
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x, non_finite=non_finite)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(config: PlanConfig, *, comments: bool = True) -> str:
    """Render a configuration as TOML text that `load_config` reads back identically.

    TOML has no null: a None whose default is None is written as a comment, any
    other None as ``"none"``, which the settings read back as None.
    """

    def emit(model: BaseModel, prefix: str, out: list[str]) -> None:
        scalars, subs = [], []
        for name, field in type(model).model_fields.items():
            value = getattr(model, name)
            (subs if isinstance(value, BaseModel) else scalars).append((name, field, value))
        if scalars or not subs:
            if prefix:
                out.append(f"\n[{prefix}]")
            for name, field, value in scalars:
                note = f"  # {field.description}" if comments and field.description else ""
                if value is None and field.default is not None:  # left out it would read as its default
                    out.append(f'{name} = "none"{note}')
                elif value is None:
                    out.append(f"# {name} = (unset){note}")
                else:
                    out.append(f"{name} = {toml_value(value)}{note}")
        for name, _field, value in subs:
            emit(value, f"{prefix}.{name}" if prefix else name, out)

    out: list[str] = ["# viewplan configuration (lengths in mm, angles in degrees)"]
    emit(config, "", out)
    return "\n".join(out) + "\n"


def changed_settings(config: PlanConfig) -> list[tuple[str, str]]:
    """The settings that differ from the defaults: (dotted key, value as TOML) in the file's order.

    A key whose defaults depend on another setting (a nested section replaced) is
    compared with the plain defaults; a None is written ``"none"``.
    """
    changed: list[tuple[str, str]] = []

    def walk(model: BaseModel, default: BaseModel | None, prefix: str) -> None:
        for name in type(model).model_fields:
            value = getattr(model, name)
            base = getattr(default, name, None) if default is not None else None
            key = f"{prefix}.{name}" if prefix else name
            if isinstance(value, BaseModel):
                walk(value, base if isinstance(base, BaseModel) else None, key)
            elif value != base:
                changed.append((key, '"none"' if value is None else toml_value(value)))

    walk(config, PlanConfig(), "")
    return changed
