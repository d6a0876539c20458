"""Tolerances and magic numbers, in one place (lengths in mm)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerances:
    #: faces with less area than this (mm^2) are degenerate
    face_area_min: float = 1e-12
    #: a ray hit closer than this (mm) to its target counts as reaching it
    ray_hit_eps: float = 1e-4
    #: relative slack on the target distance when testing occlusion
    occlusion_rel: float = 1e-6
    #: |p . q| above 1 - this is the antiparallel case of the Kundu rotation
    antiparallel: float = 1e-9
    #: offset of ray origins along their direction to avoid self-hits (mm)
    ray_offset: float = 1e-6


tol = Tolerances()

#: why a candidate pose was dropped (stored as uint8 codes in Zarr)
REASON_VALID = 0
REASON_COLLISION = 1
REASON_INSIDE = 2
REASON_OCCLUDED = 3
REASON_NAMES = {
    REASON_VALID: "valid",
    REASON_COLLISION: "camera sphere collides",
    REASON_INSIDE: "origin inside the part",
    REASON_OCCLUDED: "seed face occluded",
}


# --- mesh input (viewplan/mesh.py, viewplan/step.py, viewplan/refine.py) ---


@dataclass(frozen=True)
class MeshTolerances:
    #: vertices closer than this (mm) are welded into one when a mesh file is read
    merge_mm: float = 1e-5
    #: STEP: per-face tessellations are welded with this fraction of the linear tolerance
    step_weld_fraction: float = 0.01
    #: a body whose |volume| is below this fraction of its bounding-box volume is "zero volume"
    volume_rel_min: float = 1e-9
    #: a part smaller than this fraction of the scanning distance is implausibly small
    size_min_rel: float = 0.1
    #: a part larger than this multiple of the scanning distance is implausibly large
    size_max_rel: float = 1000.0
    #: hole loops with more vertices than this are fan-filled instead of ear-clipped
    earclip_max_vertices: int = 5000
    #: default refinement: this fraction of the depth-of-view width ...
    max_edge_dov_fraction: float = 0.6
    #: ... but no more than this fraction of the smaller footprint side at the scanning distance
    max_edge_footprint_fraction: float = 0.035
    #: refinement stops after this many bisection passes (each halves the long edges)
    refine_max_passes: int = 40
    #: refinement flips an edge only between faces whose unit normals' dot product exceeds this
    flip_cos_coplanar: float = 1.0 - 1e-9
    #: Delaunay flip passes before each bisection pass, at most
    flip_max_passes: int = 4
    #: ... and stops early once a pass flips fewer than this fraction of the faces
    flip_min_fraction: float = 1e-3


mesh_tol = MeshTolerances()

#: scale factors from a file's length unit to millimetres
UNIT_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}
#: words used in messages for the units above
UNIT_NAMES = {"mm": "millimetres", "cm": "centimetres", "m": "metres", "in": "inches"}
