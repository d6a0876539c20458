"""The one validated configuration of a plan: camera, mesh input, every stage.

All lengths are millimetres, all angles degrees (converted to radians inside the
core).  Every model forbids unknown keys, so a typo in a TOML file is an error
naming the key rather than a silently ignored default.  The defaults are the
study's bunny settings (chapter 4.1 and 4.4 of the reference study).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

__all__ = [
    "CameraConfig",
    "MeshConfig",
    "SamplingConfig",
    "VisibilityConfig",
    "GreedyConfig",
    "PsoConfig",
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
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class CameraConfig(_Strict):
    """Camera and scanning parameters (study 3.2.1, 4.1)."""

    scan_distance_mm: float = Field(20.0, gt=0, description="offset of the camera from its seed face along the normal")
    fov_h_deg: float = Field(120.0, gt=0, lt=180, description="horizontal angular field of view")
    fov_v_deg: float = Field(120.0, gt=0, lt=180, description="vertical angular field of view")
    dov_min_mm: float = Field(18.0, ge=0, description="near end of the depth of view")
    dov_max_mm: float = Field(22.0, gt=0, description="far end of the depth of view")
    dov_mode: Literal["axial", "radial"] = Field(
        "axial",
        description="'axial': depth measured along the optical axis (the study's text); "
        "'radial': Euclidean distance from the camera origin",
    )
    glance_max_deg: float = Field(60.0, gt=0, le=90, description="largest angle between face normal and the ray to the camera")
    sphere_radius_mm: float = Field(4.0, ge=0, description="radius of the camera's collision sphere")

    @model_validator(mode="after")
    def _consistent(self) -> "CameraConfig":
        if self.dov_min_mm > self.dov_max_mm:
            raise ValueError(
                f"camera.dov_min_mm ({self.dov_min_mm}) must not exceed camera.dov_max_mm ({self.dov_max_mm})"
            )
        if self.sphere_radius_mm >= self.scan_distance_mm:
            raise ValueError(
                f"camera.sphere_radius_mm ({self.sphere_radius_mm}) must be smaller than "
                f"camera.scan_distance_mm ({self.scan_distance_mm}): every pose would collide with its own seed face"
            )
        return self


class MeshConfig(_Strict):
    """How the part file is read and cleaned."""

    @model_validator(mode="after")
    def _positive_edge(self) -> "MeshConfig":
        if isinstance(self.max_edge_mm, float) and not self.max_edge_mm > 0:
            raise ValueError(f"mesh.max_edge_mm must be positive, 'auto' or 'off', got {self.max_edge_mm}")
        return self

    units: Literal["mm", "m", "cm", "in"] = Field("mm", description="units of the file's coordinates")
    repair: bool = Field(False, description="fill holes of an open mesh instead of refusing it")
    max_edge_mm: float | Literal["auto", "off"] = Field(
        "auto",
        description="refine faces until no edge is longer than this (mm); 'auto' derives it from the camera, 'off' keeps the mesh",
    )
    step_linear_tol_mm: float = Field(0.05, gt=0, description="STEP tessellation: chordal deviation")
    step_angular_tol_deg: float = Field(5.0, gt=0, lt=90, description="STEP tessellation: angular deviation")


class SamplingConfig(_Strict):
    """Surface sampling and seed faces (study 3.2.1 steps 1-2)."""

    seed_fraction: float = Field(0.10, gt=0, le=1.0, description="sampled points as a fraction of the face count")


class VisibilityConfig(_Strict):
    """Chunking of the visibility stage."""

    chunk_viewpoints: int = Field(1024, ge=1, le=100_000, description="viewpoints per visibility chunk (one mapped task each)")


class GreedyConfig(_Strict):
    """Method 1 has no parameters; kept for symmetry and future options."""


class PsoConfig(_Strict):
    """Method 2: PSO over the six feature weights (study 3.2.2.2)."""

    evaluations: int = Field(500, ge=1, le=100_000)
    workers: int = Field(2, ge=1, le=64)


class AnnealingConfig(_Strict):
    """Method 3: simulated annealing (study 3.2.2.3)."""

    temperature0: float = Field(10.0, gt=0)
    swaps0: float = Field(4.0, ge=1)
    decay: float = Field(5e-5, ge=0)
    iterations: int = Field(1_000_000, ge=1)
    n0_step: int = Field(0, ge=0, description="decrement of n0 between trials; 0 picks one automatically")
    max_trials: int = Field(12, ge=1)


class ExactConfig(_Strict):
    """Exact set cover by integer programming."""

    time_limit_s: float = Field(120.0, gt=0, description="wall-clock limit of the MIP solve (result may depend on time)")
    node_limit: int | None = Field(None, ge=1, description="deterministic branch-and-bound node limit")
    mip_rel_gap: float = Field(0.0, ge=0, le=1)


class SelectionConfig(_Strict):
    """Viewpoint selection (study 3.2.2)."""

    method: Literal["best", "greedy", "pso", "sa", "exact"] = Field(
        "best", description="which selection feeds the tour; 'best' = smallest valid one among best_of"
    )
    best_of: tuple[Literal["greedy", "pso", "sa", "exact"], ...] = Field(
        ("greedy", "sa", "exact"), min_length=1, description="methods computed when method = 'best'"
    )
    greedy: GreedyConfig = GreedyConfig()
    pso: PsoConfig = PsoConfig()
    sa: AnnealingConfig = AnnealingConfig()
    exact: ExactConfig = ExactConfig()


class GridConfig(_Strict):
    """Occupancy grid (study 3.2.3.1)."""

    points_per_axis: int = Field(200, ge=8, le=1000)
    clearance_mm: float | None = Field(
        None, ge=0, description="free points closer than this to the surface count as occupied (None: camera sphere radius)"
    )


class DistanceConfig(_Strict):
    """Collision-free distance matrix."""

    chunk_sources: int = Field(32, ge=1, le=10_000, description="source viewpoints per distance-matrix chunk")


class TourConfig(_Strict):
    """Ant colony optimisation and local-search polish (study 3.2.3.2)."""

    ants: int = Field(40, ge=1)
    iterations: int = Field(200, ge=1)
    alpha: float = Field(1.0, ge=0)
    beta: float = Field(10.0, ge=0)
    rho: float = Field(0.5, gt=0, le=1)
    q: float = Field(10.0, gt=0)
    polish: bool = True
    closed: bool = Field(True, description="closed tour (back to the start) or open path")
    home_mm: tuple[float, float, float] | None = Field(None, description="fixed start position (robot home), part frame")


class MaskConfig(_Strict):
    """Per-viewpoint binary masks (study 3.2.4)."""

    width_px: int = Field(512, ge=8, le=8192)
    height_px: int = Field(512, ge=8, le=8192)
    sigma_px: float = Field(1.0, ge=0, description="Gaussian smoothing before the Otsu threshold")
    chunk_stops: int = Field(64, ge=1, le=10_000, description="masks per mapped task")


class ExecutionConfig(_Strict):
    """Where mapped chunk tasks run; does not change any result (not part of any cache key)."""

    dask_address: str | None = Field(
        None, pattern=r"^(tcp|tls|inproc|ucx)://.+", description="existing Dask scheduler, e.g. tcp://127.0.0.1:8786"
    )
    local_workers: int = Field(2, ge=1, le=256, description="threads of the local task runner")


class PlanConfig(_Strict):
    """Everything a plan depends on besides the part itself."""

    seed: int = Field(0, ge=0, le=2**32 - 1, description="random seed of every stochastic stage")
    camera: CameraConfig = CameraConfig()
    mesh: MeshConfig = MeshConfig()
    sampling: SamplingConfig = SamplingConfig()
    visibility: VisibilityConfig = VisibilityConfig()
    selection: SelectionConfig = SelectionConfig()
    grid: GridConfig = GridConfig()
    distances: DistanceConfig = DistanceConfig()
    tour: TourConfig = TourConfig()
    masks: MaskConfig = MaskConfig()
    execution: ExecutionConfig = ExecutionConfig()

    @property
    def clearance_mm(self) -> float:
        """Grid clearance in mm, resolved against the camera sphere radius."""
        c = self.grid.clearance_mm
        return self.camera.sphere_radius_mm if c is None else c

    def resolved_max_edge_mm(self) -> float | None:
        """The refinement edge length in mm (None: no refinement)."""
        v = self.mesh.max_edge_mm
        if v == "off":
            return None
        if v == "auto":
            from viewplan.refine import default_max_edge_for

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


class ConfigError(ValueError):
    """A configuration file or value that cannot be used; the message names the field."""


def _format_validation(err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(root)"
        msg = e["msg"].removeprefix("Value error, ")
        lines.append(f"{loc}: {msg}")
    return "invalid configuration: " + "; ".join(lines)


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
            raise ConfigError(f"configuration file not found: {p}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"configuration file {p} is not valid TOML: {exc}") from None
    for key, value in overrides.items():
        if isinstance(value, dict):
            data[key] = {**data.get(key, {}), **value}
        else:
            data[key] = value
    try:
        return PlanConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_validation(err)) from None


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int,)):
        return str(v)
    if isinstance(v, float):
        if math.isfinite(v):
            return repr(v)
        raise ValueError("TOML cannot hold non-finite floats")
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(config: PlanConfig, *, comments: bool = True) -> str:
    """Render a configuration as TOML text that `load_config` reads back identically.

    Fields whose value is None are written as comments (TOML has no null).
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
                if value is None:
                    out.append(f"# {name} = (unset){note}")
                else:
                    out.append(f"{name} = {_toml_value(value)}{note}")
        for name, _field, value in subs:
            emit(value, f"{prefix}.{name}" if prefix else name, out)

    out: list[str] = ["# viewplan configuration (lengths in mm, angles in degrees)"]
    emit(config, "", out)
    return "\n".join(out) + "\n"
