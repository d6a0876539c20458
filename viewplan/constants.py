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
#: the origin is in a sealed void of the part (a closed inner cavity): no path from the
#: outside air reaches it; decided after ``inside``, before occlusion; code 9, after the robot's
REASON_ENCLOSED = 9
REASON_NAMES = {
    REASON_VALID: "valid",
    REASON_COLLISION: "camera sphere collides",
    REASON_INSIDE: "origin inside the part",
    REASON_OCCLUDED: "seed face occluded",
    REASON_ENCLOSED: "origin in a sealed void",
}
#: why the robot cannot take a candidate (reach stage; `viewplan.robot.reach`):
#: codes continue the ones above, in the order the reach stage checks them last to first
REASON_UNREACHABLE = 4
REASON_JOINT_LIMITS = 5
REASON_SINGULAR = 6
REASON_ARM_COLLIDES = 7
REASON_TOOL_COLLIDES = 8
#: code -> slug of the reach stage's reasons (0 = at least one configuration survives).
#: Kept apart from REASON_NAMES so that a plan without a robot reports only the camera's reasons.
ROBOT_REASON_NAMES = {
    REASON_VALID: "valid",
    REASON_UNREACHABLE: "unreachable",
    REASON_JOINT_LIMITS: "joint_limits",
    REASON_SINGULAR: "singular",
    REASON_ARM_COLLIDES: "arm_collides",
    REASON_TOOL_COLLIDES: "tool_collides",
}
#: every candidate reason code -> words (candidate stage and reach stage)
ALL_REASON_NAMES = {**REASON_NAMES, **{k: v for k, v in ROBOT_REASON_NAMES.items() if k != REASON_VALID}}


# --- mesh input (viewplan/geometry/mesh.py, viewplan/geometry/step.py, viewplan/geometry/refine.py) ---


@dataclass(frozen=True)
class MeshTolerances:
    #: vertices closer than this (mm) are welded into one when a mesh file is read
    merge_mm: float = 1e-5
    #: a coordinate larger than this in magnitude (in the file's unit) marks a corrupt file (no part is 10^9 km)
    coordinate_max: float = 1e12
    #: STEP: per-face tessellations are welded with this fraction of the linear tolerance
    step_weld_fraction: float = 0.01
    #: a body whose |volume| is below this fraction of its bounding-box volume is "zero volume"
    volume_rel_min: float = 1e-9
    #: a part smaller than this fraction of the scanning distance is implausibly small
    size_min_rel: float = 0.1
    #: a part larger than this multiple of the scanning distance is implausibly large
    size_max_rel: float = 1000.0
    #: the inch hint: extents that are all multiples of this (mm) read as millimetre drawing numbers
    round_mm: float = 0.5
    #: ... and extents that are all multiples of this (inch) read as inch drawing numbers
    round_in: float = 1.0 / 16.0
    #: ... each to within this fraction of the step
    round_tol_fraction: float = 1e-3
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


# --- diagnosis of uncovered faces (viewplan/diagnosis.py) ---

#: why a face is not covered (stored as uint8 codes per face in Zarr), in the order
#: of the criterion that excludes it: a later code means the face got further
DIAGNOSIS_COVERED = 0
DIAGNOSIS_FRUSTUM = 1
DIAGNOSIS_DOV = 2
DIAGNOSIS_GLANCE = 3
DIAGNOSIS_OCCLUDED = 4
DIAGNOSIS_COLLISION = 5
#: with a robot cell: measurable only from candidates the arm cannot take, by the
#: reach stage's reason of the candidate that got furthest (same order as its checks)
DIAGNOSIS_TOOL_COLLIDES = 6
DIAGNOSIS_UNREACHABLE = 7
DIAGNOSIS_JOINT_LIMITS = 8
DIAGNOSIS_SINGULAR = 9
DIAGNOSIS_ARM_COLLIDES = 10
#: measurable only from poses in a sealed void: a cavity's inner wall
DIAGNOSIS_ENCLOSED = 11
#: candidate reason (REASON_* 4..9) -> diagnosis code of a face only such candidates measure:
#: the robot's reasons, and a sealed void (a pose the camera could take but nothing can reach)
DIAGNOSIS_OF_ROBOT_REASON = {
    REASON_TOOL_COLLIDES: DIAGNOSIS_TOOL_COLLIDES,
    REASON_UNREACHABLE: DIAGNOSIS_UNREACHABLE,
    REASON_JOINT_LIMITS: DIAGNOSIS_JOINT_LIMITS,
    REASON_SINGULAR: DIAGNOSIS_SINGULAR,
    REASON_ARM_COLLIDES: DIAGNOSIS_ARM_COLLIDES,
    REASON_ENCLOSED: DIAGNOSIS_ENCLOSED,
}
#: code -> words used in summaries ("3.1 % of the surface is <name>")
DIAGNOSIS_NAMES = {
    DIAGNOSIS_COVERED: "covered",
    DIAGNOSIS_FRUSTUM: "outside every candidate's frustum",
    DIAGNOSIS_DOV: "outside every candidate's depth of view",
    DIAGNOSIS_GLANCE: "seen only at too steep a glance angle",
    DIAGNOSIS_OCCLUDED: "occluded from every candidate",
    DIAGNOSIS_COLLISION: "reachable only from poses that collide with the part",
    DIAGNOSIS_TOOL_COLLIDES: "measurable only from poses where the camera body hits the part, table or a keep-out box",
    DIAGNOSIS_UNREACHABLE: "measurable only from poses out of the arm's reach",
    DIAGNOSIS_JOINT_LIMITS: "measurable only from poses beyond the arm's joint limits",
    DIAGNOSIS_SINGULAR: "measurable only from poses where the arm is near a singularity",
    DIAGNOSIS_ARM_COLLIDES: "measurable only from poses where the arm collides",
    DIAGNOSIS_ENCLOSED: "measurable only from poses inside a sealed void (no way in from outside)",
}
#: code -> entity name under ``world/diagnosis`` (Rerun) and key in summaries
DIAGNOSIS_SLUGS = {
    DIAGNOSIS_COVERED: "covered",
    DIAGNOSIS_FRUSTUM: "outside_frustum",
    DIAGNOSIS_DOV: "outside_depth_of_view",
    DIAGNOSIS_GLANCE: "glance_too_steep",
    DIAGNOSIS_OCCLUDED: "occluded",
    DIAGNOSIS_COLLISION: "poses_collide",
    DIAGNOSIS_TOOL_COLLIDES: "tool_collides",
    DIAGNOSIS_UNREACHABLE: "unreachable",
    DIAGNOSIS_JOINT_LIMITS: "joint_limits",
    DIAGNOSIS_SINGULAR: "singular",
    DIAGNOSIS_ARM_COLLIDES: "arm_collides",
    DIAGNOSIS_ENCLOSED: "sealed_void",
}


@dataclass(frozen=True)
class DiagnosisSettings:
    #: valid candidates examined per uncovered face: this many nearest to its centroid
    #: and as many nearest to its own would-be camera origin
    neighbours: int = 32
    #: "what would help": depth of view widened by this much at each end (mm)
    dov_widen_mm: float = 3.0
    #: ... glance limit raised by this much (deg, capped at 90)
    glance_widen_deg: float = 10.0
    #: ... fields of view widened by this much (deg, capped below 180)
    fov_widen_deg: float = 20.0
    #: ... camera sphere radius scaled by these factors
    sphere_factors: tuple[float, ...] = (0.5,)
    #: summaries: the part's largest extent is cut into this many cells per axis to say where
    location_cells: int = 4


diagnosis_tol = DiagnosisSettings()
