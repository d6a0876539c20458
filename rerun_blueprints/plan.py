"""The default layout of a viewplan recording: pure functions returning blueprint objects.

One tab per stage of the plan: candidates, one per selection method, the
occupancy grid, the tour (3D path, the moving camera's mask, the distance
matrix, the solver's trace), the robot cell (the arm along its program on the
``robot_time`` timeline, reach per candidate, joint angles, candidates per reach
reason), the further setups (each one's arm, tool path and moving camera with
what it sees, on its own timelines) and the diagnosis of uncovered faces.  Tabs whose entities a run did not
log (a plan without a robot) simply stay empty.

``python -m rerun_blueprints [PATH]`` writes the layout as ``plan.rbl``
(open a recording with it: ``rerun recording.rrd rerun_blueprints/plan.rbl``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import rerun.blueprint as rrb

from rerun_blueprints.paths import METHODS, Paths, Timelines

__all__ = [
    "APP_ID",
    "DEFAULT_RBL",
    "candidates_view",
    "selection_tab",
    "grid_view",
    "tour_tab",
    "robot_tab",
    "diagnosis_tab",
    "plan_blueprint",
    "save_plan_blueprint",
]

#: application id of viewplan recordings (a blueprint applies to recordings of its app id)
APP_ID = "viewplan"
#: the committed blueprint file
DEFAULT_RBL = Path(__file__).with_name("plan.rbl")

_TITLES = {"greedy": "greedy", "weighted": "weighted (PSO)", "annealing": "annealing", "exact": "exact (set cover)"}


def _title(method: str) -> str:
    return _TITLES.get(method, method)


def candidates_view() -> rrb.Spatial3DView:
    """The part, its surface samples and seeds, and every candidate pose by validity."""
    return rrb.Spatial3DView(
        name="Candidates",
        origin=Paths.WORLD,
        contents=[f"+ {Paths.PART}", f"+ {Paths.SAMPLES}", f"+ {Paths.SEEDS}", f"+ {Paths.CANDIDATES}/**"],
    )


def selection_tab(method: str) -> rrb.Container:
    """One selection method: its poses and faces added so far, coverage by times seen, traces.

    The left view accumulates everything up to the time cursor on the
    ``selection_step`` timeline, so scrubbing shows the coverage growing.
    """
    growing = rrb.Spatial3DView(
        name=f"{_title(method)}: steps so far",
        origin=Paths.WORLD,
        contents=[f"+ {Paths.PART}", f"+ {Paths.selected(method)}/**"],
        time_ranges=rrb.VisibleTimeRange(
            Timelines.SELECTION_STEP,
            start=rrb.TimeRangeBoundary.infinite(),
            end=rrb.TimeRangeBoundary.cursor_relative(seq=0),
        ),
    )
    coverage = rrb.Spatial3DView(
        name=f"{_title(method)}: times seen",
        origin=Paths.WORLD,
        contents=[f"+ {Paths.coverage(method)}", f"+ {Paths.selected_poses(method)}"],
        time_ranges=rrb.VisibleTimeRange(
            Timelines.SELECTION_STEP,
            start=rrb.TimeRangeBoundary.infinite(),
            end=rrb.TimeRangeBoundary.infinite(),
        ),
    )
    traces = rrb.TimeSeriesView(
        name=f"{_title(method)}: traces",
        origin=Paths.plots(method),
        contents=["+ $origin/**", f"- {Paths.times_seen(method)}"],
    )
    histogram = rrb.BarChartView(name=f"{_title(method)}: faces per times seen", origin=Paths.times_seen(method))
    return rrb.Horizontal(
        growing,
        coverage,
        rrb.Vertical(traces, histogram),
        column_shares=[2, 2, 1.5],
        name=_title(method),
    )


def grid_view() -> rrb.Spatial3DView:
    """The occupancy grid (boundary of the occupied cells) around the part."""
    return rrb.Spatial3DView(
        name="Occupancy grid", origin=Paths.WORLD, contents=[f"+ {Paths.PART}", f"+ {Paths.GRID}/**"]
    )


def tour_tab() -> rrb.Container:
    """The tour: 3D path and moving camera, that stop's mask, the distance matrix, the trace."""
    world = rrb.Spatial3DView(
        name="Tour",
        origin=Paths.WORLD,
        contents=[f"+ {Paths.PART}", f"+ {Paths.TOUR}/**", f"+ {Paths.CAMERA}/**"],
    )
    mask = rrb.Spatial2DView(name="Mask at this stop", origin=Paths.CAMERA_IMAGE)
    matrix = rrb.Spatial2DView(name="Distance matrix (tour order)", origin=Paths.DISTANCE_MATRIX)
    trace = rrb.TimeSeriesView(name="Tour length", origin=Paths.TOUR_PLOTS)
    return rrb.Horizontal(
        world,
        rrb.Vertical(mask, rrb.Horizontal(matrix, trace)),
        column_shares=[3, 2],
        name="Tour",
    )


def robot_tab() -> rrb.Container:
    """The robot cell: the arm's capsules, table and base with the part, reach, joints, reasons.

    The cell view shows ``world/robot/**`` but the reach arrows (their own view); the arm
    moves on the ``robot_time`` timeline (s), as do the joint angles.
    """
    cell = rrb.Spatial3DView(
        name="Robot cell",
        origin=Paths.WORLD,
        contents=[f"+ {Paths.PART}", f"+ {Paths.ROBOT}/**", f"- {Paths.ROBOT_REACH}", f"+ {Paths.TOUR_STOPS}"],
    )
    reach = rrb.Spatial3DView(name="Reach per candidate", origin=Paths.WORLD,
                              contents=[f"+ {Paths.PART}", f"+ {Paths.ROBOT_REACH}"])
    joints = rrb.TimeSeriesView(name="Joint angles (deg)", origin=Paths.ROBOT_JOINTS)
    reasons = rrb.BarChartView(name="Candidates per reach reason", origin=Paths.ROBOT_REACH_PLOT)
    return rrb.Horizontal(
        cell,
        rrb.Vertical(reach, rrb.Horizontal(joints, reasons)),
        column_shares=[3, 2],
        name="Robot",
    )


def diagnosis_tab() -> rrb.Container:
    """Uncovered faces, one colour layer per reason, and the area per reason."""
    return rrb.Horizontal(
        rrb.Spatial3DView(name="Why faces are not covered", origin=Paths.WORLD, contents=[f"+ {Paths.DIAGNOSIS}/**"]),
        rrb.BarChartView(name="Area per reason (mm^2)", origin=Paths.DIAGNOSIS_PLOT),
        column_shares=[3, 1],
        name="Diagnosis",
    )


def setups_view() -> rrb.View:
    """The further setups: each one's arm, tool path and moving camera with what it sees, about the part.

    Each setup k moves on its own timelines (``robot_time_setup_<k>`` for its arm, ``tour_step_setup_<k>``
    for its camera and views)."""
    return rrb.Spatial3DView(name="Further setups", origin=Paths.WORLD,
                             contents=[f"+ {Paths.PART}", f"+ {Paths.SETUPS}/**"])


def plan_blueprint(methods: Iterable[str] = METHODS, *, active: str | None = None) -> rrb.Blueprint:
    """The recording's default layout.

    Parameters
    ----------
    methods : selection methods to give a tab each, in this order
    active : name (or method) of the tab shown first (default: the first method's)

    Returns
    -------
    rerun.blueprint.Blueprint
    """
    methods = list(methods)
    tabs: list[rrb.Container | rrb.View] = [candidates_view()]
    tabs += [selection_tab(m) for m in methods]
    tabs += [grid_view(), tour_tab(), robot_tab(), setups_view(), diagnosis_tab()]
    names = [t.name for t in tabs]
    if active is None:
        index = 1 if methods else 0
    elif active in names or _title(active) in names:
        index = names.index(active if active in names else _title(active))
    else:
        raise ValueError(f"no tab named {active!r}; tabs: {names}")
    # rerun matches a container tab by index only (by name for views)
    return rrb.Blueprint(
        rrb.Tabs(*tabs, active_tab=index),
        collapse_panels=False,
    )


def save_plan_blueprint(path: str | Path = DEFAULT_RBL, *, app_id: str = APP_ID) -> Path:
    """Write `plan_blueprint` with every method as a ``.rbl`` file; returns its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    plan_blueprint().save(app_id, path)
    return path
