"""Tasks: part setups - the part turned over between programs, and each setup's own tour.

``setups`` runs after the first setup's robot tour (its real time per stop prices a
viewpoint): what the plan without the arm measures and the first setup's reachable
viewpoints do not is the residual; `viewplan.robot.setups.candidate_setups` offers the
part in its other stable resting poses and turned about the table's normal; the valid
candidates that measure some residual unit are reached in each offered setup's cell
(`viewplan.robot.reach.compute_reach`, the same checks as the first setup's); and
`viewplan.robot.setups.select_across_setups` picks the setups to open and their
viewpoints (measured area first, then viewpoints x seconds per stop + ``setup_cost_s``
per setup).  ``setup_tour`` plans setup k's joint-space tour and program with the first
setup's machinery (`tasks.robot`), in that setup's cell.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from tasks import store
from tasks._cell import cell_for
from tasks._io import Stopwatch, load_mesh, load_scene
from tasks._prefect import current_key, run_logger, stage_task
from tasks.coverage_samples import read_units
from tasks.robot import finish_tour, rolls_of
from tasks.visibility import chunk_stream, measure_poses
from viewplan.constants import REASON_VALID
from viewplan.robot.config import RobotConfig, part_placement, resolve_model
from viewplan.robot.reach import compute_reach
from viewplan.robot.setups import candidate_setups, select_across_setups

__all__ = ["setups_task", "setup_tour_task", "setup_robot", "placement_task", "placed_robot"]


def setup_robot(robot: dict, rpy_deg) -> dict:
    """The ``[robot]`` section of a setup: the part resting rotated by ``rpy_deg`` (deg), the rest unchanged."""
    return {**robot, "part_rpy_deg": tuple(float(a) for a in rpy_deg)}


def _residual_rows(chunks: list[dict], residual: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Rows (valid-viewpoint order) that measure a residual unit, and every unit each of them measures."""
    rows, full = [], []
    start = 0
    for indptr, indices in chunk_stream(chunks)():
        for i in range(indptr.size - 1):
            seg = np.asarray(indices[indptr[i] : indptr[i + 1]], np.int64)
            if residual[seg].any():
                rows.append(start + i)
                full.append(seg)
        start += indptr.size - 1
    return np.asarray(rows, np.int64), full


def _residual_matrix(unit_lists: list[np.ndarray], residual: np.ndarray) -> sp.csc_matrix:
    """(r, c) bool: the residual units (r of them, in unit order) each of ``unit_lists`` (c) measures."""
    pos = np.full(residual.size, -1, np.int64)
    pos[residual] = np.arange(int(residual.sum()))
    cols = [pos[u][pos[u] >= 0] for u in unit_lists]
    indptr = np.r_[0, np.cumsum([c.size for c in cols])].astype(np.int64)
    data = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    return sp.csc_matrix((np.ones(data.size, bool), data, indptr), shape=(int(residual.sum()), len(cols)))


def _no_arm_seen(chunks: list[dict], units: int) -> np.ndarray:
    """(u,) bool: units some valid viewpoint measures (the plan without the arm)."""
    seen = np.zeros(units, bool)
    for _, indices in chunk_stream(chunks)():
        seen[indices] = True
    return seen


def _offer(reach, rows: np.ndarray, candidate: np.ndarray, pose: np.ndarray, units: list[np.ndarray],
           alternative: bool) -> dict:
    """The viewpoints one setup can take: those of ``reach`` (a `ReachResult` of the ``pose`` (r, 4, 4)) that
    are reachable, with their rows (-1 for an arm alternative), candidate ids, configurations and units."""
    keep = np.flatnonzero(reach.reachable)
    return {"row": rows[keep], "candidate": candidate[keep], "pose": pose[keep], "q": reach.q[keep],
            "reason": reach.reason[keep], "units": [units[i] for i in keep],
            "alternative": np.full(keep.size, alternative, bool)}


def _joined(a: dict, b: dict) -> dict:
    """Two offers of one setup, ``a``'s viewpoints first."""
    return {k: (a[k] + b[k] if k == "units" else np.concatenate([a[k], b[k]])) for k in a}


def _setup_alternatives(part: dict, robot: dict, lost: np.ndarray, u: dict, rolls, alternatives: dict,
                        first_id: int) -> tuple[dict | None, dict]:
    """Arm alternatives in one setup's cell for the residual units ``lost`` (unit indices) its reachable
    candidates leave: `viewplan.robot.alternatives.arm_alternatives` on them thinned to the spacing, the
    poses the arm takes reached again for their configurations and cast for what they measure.

    Returns the offer of those poses (ids from ``first_id`` on; None when there are none) and the figures.
    """
    from viewplan.coverage.candidate_points import thin_points
    from viewplan.robot.alternatives import arm_alternatives, dov_standoffs

    cam, tilt = alternatives["camera"], alternatives["tilt"]
    seed = int(alternatives["seed"])
    idx = lost[thin_points(u["point"][lost], alternatives["spacing_mm"], seed=seed)] if lost.size else lost
    if idx.size == 0:
        return None, {"points": 0, "reached": 0}
    cell = cell_for(part, robot)
    alt = arm_alternatives(
        cell, load_scene(part), load_mesh(part), u["point"][idx], u["normal"][idx], u["face"][idx], rolls_deg=rolls,
        standoffs_mm=dov_standoffs(cam["scan_distance_mm"], cam["dov_min_mm"], cam["dov_max_mm"]),
        sphere_radius_mm=cam["sphere_radius_mm"], tilt_deg=float(tilt.get("tilt_deg", 0.0)),
        glance_max_deg=cam["glance_max_deg"], rings=int(tilt.get("rings", 1)), azimuths=int(tilt.get("azimuths", 1)),
        seed=seed,
    )
    pose = alt.poses[alt.reachable]
    figures = {"points": int(idx.size), "reached": int(alt.reached)}
    if pose.shape[0] == 0:
        return None, figures
    indptr, indices = measure_poses(part, pose, alternatives["criteria"], alternatives.get("units"))
    units = [indices[indptr[i] : indptr[i + 1]] for i in range(pose.shape[0])]
    n = pose.shape[0]
    reach = compute_reach(cell, pose, rolls)
    return _offer(reach, np.full(n, -1, np.int64), first_id + np.arange(n, dtype=np.int64), pose, units, True), figures


def _offers(part: dict, robot: dict, offered, rows: np.ndarray, row_units: list[np.ndarray], candidate: np.ndarray,
            pose: np.ndarray, rolls) -> tuple[list[dict], dict]:
    """Per offered setup after the first, its offer: the residual-measuring candidates its arm reaches; and
    the configuration columns (``config_roll_deg``, ``config_turn_deg``, ``config_branch``, (c,) each;
    empty without offers)."""
    offers, configs = [], {}
    for s in offered[1:]:
        reach = compute_reach(cell_for(part, setup_robot(robot, s.part_rpy_deg)), pose, rolls)
        configs = {"config_roll_deg": reach.config_roll_deg, "config_turn_deg": reach.config_turn_deg,
                   "config_branch": reach.config_branch}
        offers.append(_offer(reach, rows, candidate, pose, row_units, False))
    return offers, configs


def _add_alternatives(part: dict, robot: dict, offered, offers: list[dict], picks, residual: np.ndarray, u: dict,
                      rolls, alternatives: dict, first_id: int) -> list[dict]:
    """The offers of setups ``picks`` (offered indices >= 1) joined by the arm alternatives made in each one's
    cell for the residual its reachable candidates leave (ids from ``first_id`` on); the figures per offered
    setup after the first (None where none were made)."""
    figures: list = [None] * len(offers)
    for k in picks:
        seen = np.zeros(residual.size, bool)
        for units in offers[k - 1]["units"]:
            seen[units] = True
        setup = setup_robot(robot, offered[k].part_rpy_deg)
        extra, figures[k - 1] = _setup_alternatives(part, setup, np.flatnonzero(residual & ~seen), u, rolls,
                                                    alternatives, first_id)
        if extra is not None:
            offers[k - 1] = _joined(offers[k - 1], extra)
            first_id += int(extra["candidate"].size)
    return figures


def _choose(covers_of, offers: list[dict], residual: np.ndarray, area: np.ndarray, config: RobotConfig,
            robot_tour: dict | None):
    """`select_across_setups` over setup 0 (nothing left to measure) and the offers; None without offers."""
    if not offers:
        return None
    total = float(area.sum())
    w = area[residual]
    gain = min(0.999, config.setup_min_gain_fraction * total / float(w.sum())) if w.sum() > 0 else 0.0
    covers = [sp.csc_matrix((int(residual.sum()), 0), dtype=bool)] + [covers_of(o) for o in offers]
    return select_across_setups(
        covers, w, setup_cost=config.setup_cost_s, viewpoint_cost=_seconds_per_stop(robot_tour, config.dwell_s),
        max_setups=config.max_setups, min_gain_fraction=gain,
    )


def _pick(offer: dict, columns) -> dict:
    """The viewpoints ``columns`` of an offer."""
    cols = np.asarray(columns, np.int64)
    return {k: ([v[i] for i in cols] if k == "units" else v[cols]) for k, v in offer.items()}


def _per_setup_arrays(offers: list[dict], chosen, picks: np.ndarray, c: int, d: int) -> dict:
    """The opened extra setups' viewpoints, joined (``picks`` offered indices, >= 1; ``c`` configurations of ``d`` joints)."""
    parts = [_pick(offers[k - 1], chosen[k]) for k in picks]
    counts = [p["candidate"].size for p in parts]
    units = [x for p in parts for x in p["units"]]
    join = lambda key, empty: np.concatenate([p[key] for p in parts]) if parts else empty  # noqa: E731
    return {
        "viewpoint_candidate": join("candidate", np.zeros(0, np.int64)).astype(np.int64),
        "viewpoint_row": join("row", np.zeros(0, np.int64)).astype(np.int64),
        "viewpoint_alternative": join("alternative", np.zeros(0, bool)).astype(bool),
        "viewpoint_pose": join("pose", np.zeros((0, 4, 4))).reshape(-1, 4, 4),
        "viewpoint_unit_indptr": np.r_[0, np.cumsum([x.size for x in units])].astype(np.int64),
        "viewpoint_unit": np.concatenate(units).astype(np.int64) if units else np.zeros(0, np.int64),
        "q": join("q", np.zeros((0, c, d))).reshape(-1, c, d),
        "reason": join("reason", np.zeros((0, c), np.uint8)).astype(np.uint8).reshape(-1, c),
        "setup_indptr": np.r_[0, np.cumsum(counts)].astype(np.int64),
    }


def _seconds_per_stop(robot_tour: dict | None, dwell_s: float) -> float:
    """The first setup's real cycle time per stop, s (the price of a viewpoint in the setup choice)."""
    if robot_tour is None:
        return dwell_s
    t = store.read_attrs(robot_tour)["attrs"]
    return float(t["cycle_time_s"]) / max(1, int(t["stops"]))


@stage_task("setups")
def setups_task(
    run_dir: str, part: dict, poses: dict, validity: dict, chunks: list[dict], visibility: dict, robot_tour: dict,
    robot: dict, fov_deg: list[float], units: dict | None = None, alternatives: dict | None = None,
) -> dict:
    """Which further setups to open and their viewpoints (see the module).

    ``alternatives`` (None: none): ``camera`` (the ``[camera]`` section), ``criteria`` (the
    visibility's `ViewCriteria` fields), ``tilt`` (``tilt_deg``, ``rings``, ``azimuths``),
    ``spacing_mm`` and ``seed``: the setups are chosen, then each setup opened gets arm
    alternatives (`viewplan.robot.alternatives`) made in its own cell for the residual its
    reachable candidates leave, numbered after the candidates (ids from the ``poses``
    artifact's row count on), and the setups are chosen again with them (the area never
    shrinks: the choice measures the most area first).

    Arrays: ``offered_rpy_deg`` (m, 3) deg and ``offered_probability`` (m,) of the offered setups
    (0 = as given); ``opened`` (o,) int64 their indices in opening order (0 first);
    ``area_added_mm2`` (o,); per extra opened setup (o - 1, in ``opened`` order),
    ``setup_indptr`` (o,) into its n viewpoints: ``viewpoint_candidate`` (n,) int64 (candidate
    index, or an alternative's id), ``viewpoint_row`` (n,) (valid-viewpoint row; -1 for an
    alternative), ``viewpoint_alternative`` (n,) bool, ``viewpoint_pose`` (n, 4, 4) mm (part
    frame), ``viewpoint_unit_indptr`` (n + 1,) into ``viewpoint_unit`` (what each measures:
    faces, or coverage samples), ``q`` (n, c, d) rad and ``reason`` (n, c) uint8 of its
    configurations (`tasks.robot.reach_task`'s layout, ``config_*`` (c,) alike);
    ``covered_face`` (o, f) bool, the faces each opened setup's viewpoints measure.  Attributes
    ``tool_limited_any_setup_area_mm2`` and ``_fraction``: the tool-limited bound of any setup
    over every pose generated, the setups' alternatives included (`_any_setup_bound`).
    """
    config = RobotConfig(**robot)
    mesh = load_mesh(part)
    u = read_units(part, units, mesh)
    area = np.asarray(u["area"], np.float64)
    total = float(area.sum())
    vis = store.read_artifact(visibility, ["measurable_unit"])
    valid_index = store.read_artifact(validity, ["valid_index"])["valid_index"]
    all_poses = store.read_artifact(poses, ["poses"])["poses"]
    alt = None if alternatives is None else {**alternatives, "units": units}
    with Stopwatch() as sw:
        residual = _no_arm_seen(chunks, area.size) & ~np.asarray(vis["measurable_unit"], bool)
        offered = candidate_setups(mesh.vertices, mesh.faces, max_candidates=config.setup_candidates,
                                   given_rpy_deg=config.part_rpy_deg)
        rows, row_units = _residual_rows(chunks, residual)
        rolls = rolls_of(config, *fov_deg)
        offers, configs, alt_figures = [], {}, []
        if config.max_setups > 1 and rows.size:
            offers, configs = _offers(part, robot, offered, rows, row_units, valid_index[rows],
                                      all_poses[valid_index[rows]].reshape(-1, 4, 4), rolls)
        covers_of = lambda o: _residual_matrix(o["units"], residual)  # noqa: E731
        choice = _choose(covers_of, offers, residual, area, config, robot_tour)
        if alt is not None and choice is not None and choice.setup_index.size > 1:
            # alternatives for the setups the choice opens, then the choice again with them
            alt_figures = _add_alternatives(part, robot, offered, offers, choice.setup_index[1:], residual, u, rolls,
                                            alt, int(all_poses.shape[0]))
            choice = _choose(covers_of, offers, residual, area, config, robot_tour)
    opened = np.asarray(choice.setup_index if choice is not None else [0], np.int64)
    added = np.r_[float(store.read_attrs(visibility)["attrs"]["measurable_area_mm2"]),
                  choice.area_added[1:] if choice is not None else []]
    c = configs["config_roll_deg"].size if configs else 0
    arrays = _per_setup_arrays(offers, choice.columns if choice else (), opened[1:], c, resolve_model(config).dof)
    covered = _covered_faces(visibility, arrays, np.asarray(u["face"], np.int64), len(mesh.faces))
    summary = _setups_summary(offered, opened, added, arrays, total, offers, alt_figures, sw.seconds)
    bound_mm2 = float(area[_any_setup_bound(visibility, offers, area.size)].sum())
    summary.update({"tool_limited_any_setup_area_mm2": bound_mm2,
                    "tool_limited_any_setup_area_fraction": bound_mm2 / total if total else 0.0})
    run_logger().info(
        "setups: %d opened of %d offered (%s); measured %.1f %% of the area (first setup %.1f %%); %d arm alternatives "
        "made in the setups first opened; %.2f s", opened.size, len(offered), ", ".join(offered[k].label for k in opened),
        100 * added.sum() / total, 100 * added[0] / total, sum(int(o["alternative"].sum()) for o in offers), sw.seconds,
    )
    ref = store.write_artifact(
        run_dir, "setups", current_key(),
        {"offered_rpy_deg": np.asarray([s.part_rpy_deg for s in offered], float).reshape(-1, 3),
         "offered_probability": np.asarray([s.probability for s in offered], float), "opened": opened,
         "area_added_mm2": added, "covered_face": covered, **arrays, **configs},
        inputs={"chunks": "".join(c["hash"] for c in chunks)},
        attrs={**summary, **sw.attrs()},
    )
    ref["meta"] = {"setups": int(opened.size),
                   "part_rpy_deg": [list(offered[int(k)].part_rpy_deg) for k in opened]}
    return ref


def _any_setup_bound(visibility: dict, offers: list[dict], units: int) -> np.ndarray:
    """(u,) bool: the tool-limited bound of any setup over every pose this plan generated.

    The units measured by a valid viewpoint whose camera body clears the part (the visibility's
    ``part_free_measurable_unit``: candidates, top-up and the first setup's arm alternatives), by the
    first setup's reachable viewpoints, and by every viewpoint an offered setup's arm takes (its
    reachable candidates and the arm alternatives made in its cell: a pose the arm takes has a free
    camera body).  What the setups measure is a subset of the last two, so never above the bound.
    """
    names = store.array_names(visibility)
    vis = store.read_artifact(visibility, ["measurable_unit"] + (["part_free_measurable_unit"]
                                                                 if "part_free_measurable_unit" in names else []))
    bound = np.asarray(vis["measurable_unit"], bool).copy()
    if "part_free_measurable_unit" in vis:
        bound |= np.asarray(vis["part_free_measurable_unit"], bool)
    for offer in offers:
        for measured in offer["units"]:
            bound[measured] = True
    if bound.size != units:
        raise RuntimeError(f"visibility holds {bound.size} units, the part {units}")
    return bound


def _covered_faces(visibility: dict, arrays: dict, unit_face: np.ndarray, faces: int) -> np.ndarray:
    """(o, f) bool: the faces the first setup's reachable viewpoints measure, then those each extra setup's
    viewpoints measure (a face is measured where one of its units is)."""
    indptr, uptr, units = arrays["setup_indptr"], arrays["viewpoint_unit_indptr"], arrays["viewpoint_unit"]
    out = np.zeros((indptr.size, faces), bool)
    out[0] = store.read_artifact(visibility, ["measurable_face"])["measurable_face"]
    for i in range(1, indptr.size):
        out[i, unit_face[units[uptr[indptr[i - 1]] : uptr[indptr[i]]]]] = True
    return out


def _setups_summary(offered, opened, added, arrays, total, offers, alt_figures, seconds) -> dict:
    """The ``setups`` figures: every offered setup with its reach and alternatives, the opened ones with their area."""
    indptr = arrays["setup_indptr"]
    alt = arrays["viewpoint_alternative"]

    def offer_of(i: int) -> dict:
        if not 0 < i <= len(offers):
            return {"reachable_candidates": None, "alternatives": None}
        o = offers[i - 1]
        fig = alt_figures[i - 1] if i - 1 < len(alt_figures) else None
        return {"reachable_candidates": int((~o["alternative"]).sum()),
                "alternatives": None if fig is None else {**fig, "kept": int(o["alternative"].sum())}}

    return {
        "offered": [{"label": s.label, "part_rpy_deg": list(s.part_rpy_deg), "probability": s.probability, **offer_of(i)}
                    for i, s in enumerate(offered)],
        "opened": [{"offered": int(k), "label": offered[k].label, "part_rpy_deg": list(offered[k].part_rpy_deg),
                    "area_added_mm2": float(added[i]), "area_added_fraction": float(added[i] / total) if total else 0.0,
                    "viewpoints": None if i == 0 else int(indptr[i] - indptr[i - 1]),
                    "arm_alternatives": None if i == 0 else int(alt[indptr[i - 1] : indptr[i]].sum())}
                   for i, k in enumerate(opened)],
        "measured_area_fraction": float(added.sum() / total) if total else 0.0,
        "setups_seconds": float(seconds),
    }


@stage_task("robot_tour")
def setup_tour_task(run_dir: str, part: dict, setups: dict, index: int, robot: dict) -> dict:
    """The joint-space tour and program of extra setup ``index`` (1: the second opened setup), in its cell.

    ``robot`` is that setup's ``[robot]`` section (`setup_robot` of the ``setups`` artifact's
    ``meta["part_rpy_deg"][index]``).  The same artifact layout as `tasks.robot.robot_tour_task`
    (``setup`` attribute ``index + 1``); its stops are ordered by the joint-space search alone
    (no Cartesian tour).
    """
    a = store.read_artifact(setups, ["opened", "offered_rpy_deg", "setup_indptr", "viewpoint_candidate", "q", "reason",
                                     "config_roll_deg", "config_turn_deg", "covered_face", "area_added_mm2"])
    rpy = a["offered_rpy_deg"][int(a["opened"][index])]
    if not np.allclose(rpy, RobotConfig(**robot).part_rpy_deg):
        raise ValueError(f"setup {index + 1} rests at rpy {rpy.tolist()} deg, the [robot] section given says "
                         f"{list(RobotConfig(**robot).part_rpy_deg)}")
    lo, hi = int(a["setup_indptr"][index - 1]), int(a["setup_indptr"][index])
    cell = cell_for(part, robot)
    ids = np.asarray(a["viewpoint_candidate"][lo:hi], np.int64)
    valid = a["reason"][lo:hi] == REASON_VALID
    q = a["q"][lo:hi]
    if cell.turntable is not None:  # the table's angle is the last axis, as in the first setup's tour
        turn = np.broadcast_to(np.radians(a["config_turn_deg"])[None, :, None], q.shape[:2] + (1,))
        q = np.concatenate([q, turn], axis=2)
    configs = np.where(valid[..., None], q, 0.0)
    r = {"config_roll_deg": a["config_roll_deg"], "config_turn_deg": a["config_turn_deg"]}
    # the sheet: the part turned over from where it lay in the previous setup, what this one adds
    before = setup_robot(robot, a["offered_rpy_deg"][int(a["opened"][index - 1])])
    previous = part_placement(RobotConfig(**before), np.asarray(cell.part_vertices_mm, float))
    covered = np.asarray(a["covered_face"], bool)
    added = covered[index] & ~covered[:index].any(axis=0)
    return finish_tour(run_dir, cell, RobotConfig(**robot), ids, r, configs, valid, np.arange(ids.size),
                       setup_index=index + 1, covered_faces=covered[index], previous_T_base_part=previous,
                       added_faces=added, added_area_mm2=float(a["area_added_mm2"][index]))


def _default_anchor_mm(config: RobotConfig, vertices: np.ndarray) -> np.ndarray:
    """(3,) mm: where the default placement puts the part's anchor (its bounding box's bottom centre)."""
    from viewplan.robot.config import part_placement, pose_from_xyz_rpy

    T = part_placement(config, vertices)
    rv = vertices @ pose_from_xyz_rpy((0, 0, 0), config.part_rpy_deg)[:3, :3].T
    lo, hi = rv.min(axis=0), rv.max(axis=0)
    return T[:3, 3] + np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])


class _PlacementScore:
    """``evaluate(position_mm, yaw_deg) -> (measured area mm^2, cycle time estimate s)`` of one part's candidates:
    the arm's reach of every valid candidate at that placement, the area its reachable ones measure, and
    The greedy selection's count on them times the seconds per stop."""

    def __init__(self, part: dict, robot: dict, poses: np.ndarray, rows: sp.csr_matrix, area: np.ndarray,
                 rolls, seconds_per_stop: float) -> None:
        self.part, self.robot, self.poses, self.rows, self.area = part, robot, poses, rows, area
        self.rolls, self.seconds_per_stop = rolls, seconds_per_stop

    def __call__(self, position_mm, yaw_deg: float) -> tuple[float, float]:
        from viewplan.selection.greedy import select_greedy

        rpy = RobotConfig(**self.robot).part_rpy_deg
        placed = {**self.robot, "part_position_mm": tuple(float(x) for x in position_mm),
                  "part_rpy_deg": (rpy[0], rpy[1], float(yaw_deg)), "part_anchor": "bbox_bottom_center"}
        reach = compute_reach(cell_for(self.part, placed), self.poses, self.rolls)
        sub = self.rows[reach.reachable]  # (r, u) units per reachable viewpoint
        seen = np.zeros(self.area.size, bool)
        seen[sub.indices] = True
        if not seen.any():
            return 0.0, float("inf")
        count = select_greedy(sp.csc_array(sub.T.astype(bool)), self.area).selected_index.size
        return float(self.area[seen].sum()), float(count * self.seconds_per_stop)


def _rows_matrix(chunks: list[dict], units: int) -> sp.csr_matrix:
    """(p, u) bool: the units each valid viewpoint measures, from the chunks."""
    ptrs, idx = [], []
    for indptr, indices in chunk_stream(chunks)():
        ptrs.append(np.diff(indptr))
        idx.append(indices)
    counts = np.concatenate(ptrs) if ptrs else np.zeros(0, np.int64)
    indices = np.concatenate(idx) if idx else np.zeros(0, np.int64)
    return sp.csr_matrix((np.ones(indices.size, bool), indices, np.r_[0, np.cumsum(counts)]), shape=(counts.size, units))


@stage_task("placement")
def placement_task(
    run_dir: str, part: dict, poses: dict, validity: dict, chunks: list[dict], robot: dict, fov_deg: list[float],
    units: dict | None = None,
) -> dict:
    """Where to put the part on the table (``robot.placement = "search"``): `viewplan.robot.setups.search_placement`.

    Over a rectangle of ``robot.placement_range_mm`` about the default placement (in front of
    the arm) and the yaws ``robot.placement_yaws_deg``, at most ``robot.placement_evaluations``
    placements (a work limit, deterministic): the most area the reachable candidates measure,
    then the least cycle time estimate (the greedy selection's count on them x (dwell + 1 s)).  Arrays:
    ``trial_position_mm`` (e, 3), ``trial_yaw_deg``, ``trial_area_mm2``, ``trial_cycle_s`` (e,);
    attrs ``best`` and ``default`` (position, yaw, area, cycle).
    """
    from viewplan.robot.setups import search_placement

    config = RobotConfig(**robot)
    mesh = load_mesh(part)
    u = read_units(part, units, mesh)
    valid_index = store.read_artifact(validity, ["valid_index"])["valid_index"]
    pose = store.read_artifact(poses, ["poses"])["poses"][valid_index]
    with Stopwatch() as sw:
        score = _PlacementScore(part, robot, pose, _rows_matrix(chunks, u["face"].size), np.asarray(u["area"], float),
                                rolls_of(config, *fov_deg), config.dwell_s + 1.0)
        anchor = _default_anchor_mm(config, np.asarray(mesh.vertices, float))
        half = config.placement_range_mm / 2
        result = search_placement(
            score, default_position_mm=anchor, default_yaw_deg=config.part_rpy_deg[2],
            x_range_mm=(anchor[0] - half, anchor[0] + half), y_range_mm=(anchor[1] - half, anchor[1] + half),
            step_mm=config.placement_step_mm, yaws_deg=config.placement_yaws_deg,
            max_evaluations=config.placement_evaluations,
        )
    trial = lambda t: {"position_mm": list(t.position_mm), "yaw_deg": t.yaw_deg, "area_mm2": t.area,  # noqa: E731
                       "cycle_time_s": t.cycle_time_s, "stage": t.stage}
    run_logger().info(
        "placement: %d placements tried; best at (%.0f, %.0f, %.0f) mm, yaw %.0f deg: %.1f mm^2 measurable, ~%.0f s; "
        "default %.1f mm^2, ~%.0f s; %.2f s", len(result.trials), *result.best.position_mm, result.best.yaw_deg,
        result.best.area, result.best.cycle_time_s, result.default.area, result.default.cycle_time_s, sw.seconds,
    )
    ref = store.write_artifact(
        run_dir, "placement", current_key(),
        {"trial_position_mm": np.asarray([t.position_mm for t in result.trials], float).reshape(-1, 3),
         "trial_yaw_deg": np.asarray([t.yaw_deg for t in result.trials], float),
         "trial_area_mm2": np.asarray([t.area for t in result.trials], float),
         "trial_cycle_s": np.asarray([t.cycle_time_s for t in result.trials], float)},
        inputs={"chunks": "".join(c["hash"] for c in chunks)},
        attrs={"best": trial(result.best), "default": trial(result.default), "trials": len(result.trials),
               "area_mm2": float(np.sum(u["area"])), **sw.attrs()},
    )
    rpy = config.part_rpy_deg
    ref["meta"] = {"part_position_mm": list(result.best.position_mm),
                   "part_rpy_deg": [rpy[0], rpy[1], float(result.best.yaw_deg)]}
    return ref


def placed_robot(robot: dict, placement: dict | None) -> dict:
    """The ``[robot]`` section with the searched placement (``placement`` the `placement_task` reference), if any."""
    if placement is None:
        return robot
    m = placement["meta"]
    return {**robot, "part_position_mm": tuple(m["part_position_mm"]), "part_rpy_deg": tuple(m["part_rpy_deg"]),
            "part_anchor": "bbox_bottom_center"}
