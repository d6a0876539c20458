"""The plan flow: part -> candidate viewpoints -> measurability -> selection -> recording.

Wiring only: every value comes from the configuration; every computation is a task.
"""

from __future__ import annotations

from typing import Callable

from prefect import flow, unmapped
from prefect.task_runners import ThreadPoolTaskRunner

from tasks.diagnosis import diagnose_task
from tasks.distances import assemble_distances_task, distance_chunks, distance_rows_task
from tasks.export import export_files_task
from tasks.grid import build_grid_task
from tasks.masks import assemble_masks_task, mask_chunks, render_masks_task
from tasks.coverage_samples import sample_coverage_task
from tasks.curve import coverage_curve_task, select_target_share_task
from tasks.part import load_part_task
from tasks.plots import plot_selection_task
from tasks.progress import gather
from tasks import segments
from tasks._prefect import add_stage_listener
from tasks.segments import record_run_task
from tasks.report import config_digest, discarded_if_refused, prepare_run, write_run_files
from tasks.report_html import publish_report_task, write_report_task
from tasks.robot import reach_task, reach_topup_task, robot_tour_task
from tasks.run_artifacts import publish_run_artifacts_task
from tasks.setup_outputs import setup_masks_task, setup_toolpath_task
from tasks.setups import placed_robot, placement_task, setup_robot, setup_tour_task, setups_task
from tasks.selection import choose_selection_task
from tasks.selection_greedy import select_greedy_task
from tasks.selection_exact import lower_bound_task, reduce_cover_task, select_exact_task
from tasks.selection_weighted import select_weighted_task
from tasks.selection_annealing import select_annealing_task
from tasks.toolpath import export_toolpath_task
from tasks.views import render_setup_views_task, render_views_task
from tasks.tour import order_tour_task
from tasks.viewpoints import check_validity_task, compute_poses_task, sample_surface_task, select_seeds_task
from tasks.visibility import assemble_visibility_task, cast_visibility_chunk_task, topup_candidates_task, visibility_chunks
from viewplan.config import PlanConfig
from viewplan.ordering.stops import stop_count
from viewplan.coverage.visibility import ViewCriteria

__all__ = ["plan_part", "plan_viewpoints", "robot_section", "plan_selection", "plan_ordering", "task_runner_for", "plan_part_for",
           "record_stages", "one_blas_thread"]


def record_stages() -> None:
    """Every stage this process runs writes its recording segment when it finishes or is found
    cached (`tasks.segments` as a stage listener; Dask workers get the same from their plugin)."""
    add_stage_listener(segments)


def one_blas_thread() -> None:
    """numpy's and scipy's BLAS (OpenBLAS) on one thread in this process.

    The plan runs its stages on workers of its own (two threads, or Dask's processes, whose nannies
    set the same), and Open3D spreads each cast over the cores: OpenBLAS's threads beside them spin
    between products and take the cores the other stages need (the outputs are the same bytes with
    one). One thread also makes a product's sums independent of the machine's cores.
    """
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")


def robot_section(config: PlanConfig, refs: dict) -> dict:
    """The ``[robot]`` section the cell is built from: the configuration's, at the searched placement if any."""
    return placed_robot(config.robot.model_dump(), refs.get("placement"))


def _cast_visibility(run_dir: str, part: dict, poses: dict, validity: dict, spans: list, criteria: dict, unit: dict,
                     what: str) -> list:
    """The visibility chunks of ``spans`` (one mapped task each) for the candidates of ``poses`` and
    ``validity``; their references, in order (none for no span)."""
    if not spans:
        return []
    return list(gather(cast_visibility_chunk_task.map(
        unmapped(run_dir), unmapped(part), unmapped(poses), unmapped(validity), spans, unmapped(criteria),
        **{k: unmapped(v) for k, v in unit.items()},
    ), what, run_dir=run_dir, stage="visibility_chunk", spans=spans, unit="viewpoints"))


#: the artifacts every later stage reads the candidates from: the first round's three, then the one
#: artifact (the top-up's, the arm alternatives') that holds all candidates so far
CANDIDATE_KEYS = ("seeds", "poses", "validity")


def unit_check(config: PlanConfig) -> dict:
    """What the part stage needs for the inch hint: the footprint, and whether the user stated the units
    (given in the file or on the command line: ``mesh.units`` among the fields set)."""
    return {"footprint_mm": config.footprint_mm(), "units_given": "units" in config.mesh.model_fields_set}


def plan_viewpoints(run: dict, config: PlanConfig, after_part: Callable[[dict], None] | None = None) -> dict:
    """Wire the viewpoint-generation and selection stages; returns the artifact refs by stage.

    ``after_part`` is called with the ``part`` artifact once the coverage samples are submitted: a
    stage that needs the part only is submitted there and runs on the other worker beside them.
    """
    run_dir = run["run_dir"]
    cam = config.camera
    mesh = {**config.mesh.model_dump(), "max_edge_mm_resolved": config.resolved_max_edge_mm(),
            **unit_check(config)}
    part = load_part_task(run_dir, run["part_path"], run["file_hash"], mesh, cam.scan_distance_mm)
    sampling = config.sampling
    per_chunk = config.visibility.chunk_viewpoints
    # what a viewpoint measures: coverage samples (default), or the faces by their centroids (the study);
    # they depend on the part alone, so they are made beside the candidates (each on one core)
    spacing = config.sample_spacing_mm()
    pending = (sample_coverage_task.submit(run_dir, part, spacing, config.curved_sample_spacing_mm(),
                                           config.coverage.turn_deg, config.seed) if spacing is not None else None)
    if after_part is not None:
        after_part(part)
    samples = sample_surface_task(run_dir, part, sampling.rule, sampling.seed_fraction, config.candidate_spacing(), config.seed)
    seeds = select_seeds_task(run_dir, part, samples, sampling.rule)
    poses = compute_poses_task(run_dir, part, seeds, cam.scan_distance_mm)
    validity = check_validity_task(run_dir, part, seeds, poses, cam.sphere_radius_mm)
    units = pending.result() if pending is not None else None
    unit = {"units": units} if units is not None else {}
    first: dict = {"coverage_samples": units} if units is not None else {}
    criteria = ViewCriteria.from_camera(cam).__dict__
    candidates = dict(zip(CANDIDATE_KEYS, (seeds, poses, validity)))
    chunks = _cast_visibility(run_dir, part, poses, validity, visibility_chunks(validity["meta"]["valid"], per_chunk),
                              criteria, unit, "visibility chunks")
    if sampling.topup:
        # every point no candidate measures gets its own candidate (tilted where its normal pose is invalid);
        # the combined artifact stands for all three
        tilt = ({"tilt_deg": sampling.tilt_deg, "glance_max_deg": cam.glance_max_deg, "rings": sampling.tilt_rings,
                 "azimuths": sampling.tilt_azimuths} if sampling.tilt_deg > 0 else None)
        topup = topup_candidates_task(
            run_dir, part, seeds, poses, validity, chunks, config.topup_spacing_mm(), cam.scan_distance_mm,
            cam.sphere_radius_mm, config.seed, tilt=tilt, **unit,
        )
        spans = visibility_chunks(topup["meta"]["valid"], per_chunk, start=validity["meta"]["valid"])
        chunks += _cast_visibility(run_dir, part, topup, topup, spans, criteria, unit, "top-up visibility chunks")
        first = {**first, "seeds_first": seeds, "poses_first": poses, "validity_first": validity, "topup": topup}
        candidates = dict.fromkeys(CANDIDATE_KEYS, topup)
    robot: dict = {}
    if config.robot.model != "none":
        robot["reach"], candidates, chunks = _plan_reach(run_dir, part, config, candidates, chunks, first, criteria, unit)
    visibility = assemble_visibility_task(run_dir, part, candidates["validity"], chunks, **robot, **unit)
    greedy = select_greedy_task(run_dir, part, visibility)
    # needed only at the end: runs beside the selection
    diagnosis = diagnose_task.submit(
        run_dir, part, *(candidates[k] for k in CANDIDATE_KEYS), visibility, cam.model_dump(),
        **({**robot, "robot": robot_section(config, first)} if robot else {}),
    )
    # first-round artifacts under their own names, then what stands for all candidates downstream
    return {
        "part": part, "samples": samples, **first, "visibility_chunk": list(chunks), **candidates, **robot,
        "visibility": visibility, "select_greedy": greedy, "diagnosis": diagnosis,
    }


def _plan_reach(run_dir: str, part: dict, config: PlanConfig, candidates: dict, chunks: list, first: dict,
                criteria: dict, unit: dict) -> tuple[dict, dict, list]:
    """The arm's stages: the placement search, the reach of every candidate and the arm's alternatives.

    Returns the ``reach`` artifact, the candidates' artifacts (the alternatives' where they were made)
    and every visibility chunk; adds ``placement``, ``reach_first`` and ``reach_topup`` to ``first``.
    """
    cam, sampling = config.camera, config.sampling
    section = config.robot.model_dump()
    if config.robot.placement == "search":
        # the part's place on the table, searched before anything is reached
        first["placement"] = placement_task(run_dir, part, candidates["poses"], candidates["validity"], chunks, section,
                                            [cam.fov_h_deg, cam.fov_v_deg], **unit)
        section = placed_robot(section, first["placement"])
    # the arm's reach of every valid candidate; selection then sees reachable ones only
    reach = reach_task(run_dir, part, candidates["poses"], candidates["validity"], section, cam.fov_h_deg, cam.fov_v_deg)
    if config.robot.alternatives == "tilted":
        # what the plan without the arm measures and no reachable candidate does gets poses the arm takes
        alt = reach_topup_task(
            run_dir, part, *(candidates[k] for k in CANDIDATE_KEYS), chunks, reach, section, cam.model_dump(),
            {"tilt_deg": sampling.tilt_deg, "rings": sampling.tilt_rings, "azimuths": sampling.tilt_azimuths},
            config.robot.alternative_spacing_fraction * config.footprint_mm(), config.seed, **unit,
        )
        spans = visibility_chunks(alt["meta"]["valid"], config.visibility.chunk_viewpoints, start=alt["meta"]["valid_initial"])
        chunks = chunks + _cast_visibility(run_dir, part, alt, alt, spans, criteria, unit, "arm alternatives' visibility chunks")
        first.update({"reach_first": reach, "reach_topup": alt})
        reach = reach_task(run_dir, part, alt, alt, section, cam.fov_h_deg, cam.fov_v_deg, previous=reach)
        candidates = dict.fromkeys(CANDIDATE_KEYS, alt)
    return reach, candidates, chunks


def plan_selection(run_dir: str, refs: dict, config: PlanConfig) -> dict:
    """Wire the selection methods the configuration asks for, the lower bound and the choice.

    ``selection.method = "best"`` computes ``selection.best_of`` (the greedy selection always runs, in
    `plan_viewpoints`: the annealing starts from it) and the LP lower bound; a method name computes
    that one.  Returns the new refs: ``select_<method>``, ``lower_bound`` (with "best"),
    ``selection`` (its ``meta`` has the chosen ``method`` and ``count``).
    """
    sel = config.selection
    wanted = set(sel.best_of) if sel.method == "best" else {sel.method}
    part, vis, greedy = refs["part"], refs["visibility"], refs["select_greedy"]
    out: dict = {}
    if "weighted" in wanted:
        units = {"units": refs["coverage_samples"]} if refs.get("coverage_samples") is not None else {}
        out["select_weighted"] = select_weighted_task(run_dir, part, vis, sel.weighted.model_dump(), config.seed, **units)
    if "annealing" in wanted:
        out["select_annealing"] = select_annealing_task(run_dir, part, vis, greedy, sel.annealing.model_dump(), config.seed)
    memory_gb = config.execution.memory_gb
    # the bound and the exact cover are independent: side by side, each on one core
    bound = exact = None
    if "exact" in wanted or sel.method == "best":
        reduction = reduce_cover_task(run_dir, vis, memory_gb)  # once, for both
        out["cover_reduction"] = reduction
        bound = lower_bound_task.submit(run_dir, vis, reduction, sel.exact.model_dump(), memory_gb)
    if "exact" in wanted:
        warm = [greedy] + [out[k] for k in ("select_annealing", "select_weighted") if k in out]
        exact = select_exact_task.submit(run_dir, part, vis, out["cover_reduction"], warm, sel.exact.model_dump(), None,
                                         memory_gb, config.seed)
    # the bound chooses nothing: it finishes beside the ordering (`plan_part` resolves it)
    if bound is not None:
        out["lower_bound"] = bound
    if exact is not None:
        out["select_exact"] = exact.result()
    computed = {"select_greedy": greedy, **out}
    pool = [computed[f"select_{m}"] for m in ("greedy", "weighted", "annealing", "exact") if m in wanted or m == sel.method]
    out["selection"] = choose_selection_task(
        run_dir, vis, pool, sel.method, None, sel.exact.model_dump(), config.seed
    )
    if sel.target_area_fraction < 1.0:
        # a partial cover of the target share feeds the tour instead of the full cover
        out["selection_full"] = out["selection"]
        out["selection"] = select_target_share_task(run_dir, vis, out["selection"], pool, sel.target_area_fraction)
    return out


def submit_grid(run_dir: str, part: dict, config: PlanConfig):
    """The occupancy grid depends on the part only: submitted early, it builds beside the selection."""
    return build_grid_task.submit(run_dir, part, config.grid.points_per_axis, config.camera.scan_distance_mm,
                                  config.clearance_mm)


def setup_alternatives(config: PlanConfig) -> dict | None:
    """What the setups stage needs to make arm alternatives in each offered setup (``robot.alternatives``)."""
    if config.robot.alternatives != "tilted":
        return None
    cam, sampling = config.camera, config.sampling
    return {"camera": cam.model_dump(), "criteria": ViewCriteria.from_camera(cam).__dict__,
            "tilt": {"tilt_deg": sampling.tilt_deg, "rings": sampling.tilt_rings, "azimuths": sampling.tilt_azimuths},
            "spacing_mm": config.robot.alternative_spacing_fraction * config.footprint_mm(), "seed": config.seed}


def _plan_further_setups(run_dir: str, part: dict, visibility: dict, setups: dict, grid: dict, config: PlanConfig,
                         refs: dict) -> dict:
    """Each further setup's program, then its Cartesian tool path, masks and views in that program's order."""
    cam = config.camera
    rpy = setups["meta"]["part_rpy_deg"]
    tours = [setup_tour_task(run_dir, part, setups, i, setup_robot(robot_section(config, refs), rpy[i]))
             for i in range(1, len(rpy))]
    paths = [setup_toolpath_task.submit(run_dir, part, grid, setups, t, config.tour.closed) for t in tours]
    masks, views = [], []
    for t in tours:  # each setup's views beside the next setup's masks
        masks.append(setup_masks_task(run_dir, part, visibility, setups, t, config.masks.model_dump(), cam.fov_h_deg,
                                      cam.fov_v_deg))
        views.append(render_setup_views_task.submit(run_dir, part, setups, t, masks[-1]))
    return {"setup_tour": tours, "setup_toolpath": [p.result() for p in paths], "setup_masks": masks,
            "setup_views": [v.result() for v in views]}


def plan_ordering(run: dict, config: PlanConfig, refs: dict, grid: dict | None = None,
                  after_tour: Callable[[dict], None] | None = None) -> dict:
    """Wire grid (unless given), distance matrix, tour, tool path and masks for the chosen selection.

    ``after_tour`` is called with ``{"tour", "distances", "robot_tour"}`` (the last None without an
    arm) once the mask chunks are submitted: a stage that needs only these is submitted there and
    runs beside the last chunks, the stops' views and the plan's outputs.
    """
    run_dir = run["run_dir"]
    cam = config.camera
    part, poses, visibility, selection = refs["part"], refs["poses"], refs["visibility"], refs["selection"]
    home = list(config.tour.home_mm) if config.tour.home_mm is not None else None
    stops = stop_count(selection["meta"]["count"], home is not None)
    if grid is None:
        grid = submit_grid(run_dir, part, config).result()
    row_spans = distance_chunks(stops, config.distances.chunk_sources)
    rows = gather(distance_rows_task.map(
        unmapped(run_dir), unmapped(part), unmapped(grid), unmapped(poses), unmapped(visibility), unmapped(selection),
        unmapped(home), row_spans,
    ), "distance rows", run_dir=run_dir, stage="distance_rows", spans=row_spans, unit="rows")
    distances = assemble_distances_task(run_dir, rows)
    tour_params = config.tour.model_dump(exclude={"home_mm"})
    tour = order_tour_task(run_dir, distances, tour_params, home is not None, config.seed)
    robot: dict = {}
    if refs.get("reach") is not None:
        # joint-space tour of the cell (seeded by the Cartesian order); masks and tool path take its rolls
        robot["robot_tour"] = robot_tour_task(
            run_dir, part, visibility, selection, tour, refs["reach"], robot_section(config, refs)
        )
    if robot and config.robot.max_setups > 1:
        # further setups (the part turned over) for what the first one leaves; each its own tour and program
        units = {"units": refs["coverage_samples"]} if refs.get("coverage_samples") is not None else {}
        setups = setups_task(run_dir, part, poses, refs["validity"], refs["visibility_chunk"], visibility,
                             robot["robot_tour"], robot_section(config, refs), [cam.fov_h_deg, cam.fov_v_deg],
                             **units, alternatives=setup_alternatives(config))
        extra = {"setups": setups, **_plan_further_setups(run_dir, part, visibility, setups, grid, config, refs)}
    else:
        extra = {}
    # the tool path, then the masks (both follow the tour, not each other): side by side, the path would
    # hold one of the two workers for the first part of the masks' run only, and the masks' line would
    # measure its rate on one worker for a run that ends on two
    toolpath = export_toolpath_task(
        run_dir, part, grid, poses, visibility, selection, distances, tour, home, config.tour.closed, **robot
    )
    mask_params = config.masks.model_dump()
    mask_spans = mask_chunks(selection["meta"]["count"], config.masks.chunk_stops)
    mask_futures = render_masks_task.map(
        unmapped(run_dir), unmapped(part), unmapped(poses), unmapped(visibility), unmapped(selection), unmapped(tour),
        unmapped(mask_params), unmapped(cam.fov_h_deg), unmapped(cam.fov_v_deg), mask_spans,
        **{k: unmapped(v) for k, v in robot.items()},
    )
    if after_tour is not None:
        # submitted after the mask chunks: the task runner starts them first (in order), so that the masks
        # keep both workers for most of their run and the stage submitted here fills in at their end
        after_tour({"tour": tour, "distances": distances, "robot_tour": robot.get("robot_tour")})
    chunks = gather(mask_futures, "masks", run_dir=run_dir, stage="mask_chunk", spans=mask_spans, unit="stops")
    masks = assemble_masks_task(run_dir, visibility, selection, tour, chunks, mask_params, cam.fov_h_deg, cam.fov_v_deg)
    # what the camera sees at every stop, its mask tinted
    views = render_views_task(run_dir, part, poses, visibility, selection, tour, masks, **robot)
    return {
        "grid": grid, "distance_rows": list(rows), "distances": distances, "tour": tour, "toolpath": toolpath,
        "mask_chunk": list(chunks), "masks": masks, "stop_views": views, **robot, **extra,
    }


@flow(name="plan_part", task_runner=ThreadPoolTaskRunner(max_workers=2), log_prints=True, persist_result=False)
def plan_part(part: str, config: PlanConfig = PlanConfig(), out_dir: str = "runs") -> dict:
    """Plan the inspection of one part file; returns the run summary.

    Parameters
    ----------
    part : path of the mesh or STEP file
    config : the plan's configuration (a form in the Prefect UI)
    out_dir : folder holding one run folder per part
    """
    record_stages()
    one_blas_thread()
    run = prepare_run(part, out_dir, config_digest(config))
    with discarded_if_refused(run):
        return _plan_prepared(run, config)


def _plan_prepared(run: dict, config: PlanConfig) -> dict:
    """The body of `plan_part` once its run folder is prepared."""
    # the occupancy grid needs the part only: on the second worker beside the coverage samples, which
    # run on one core (the candidates beside them take a second of the other)
    grids = []
    refs = plan_viewpoints(run, config, after_part=lambda part: grids.append(submit_grid(run["run_dir"], part, config)))
    grid = grids[0]
    refs.update(plan_selection(run["run_dir"], refs, config))
    refs["diagnosis"] = refs["diagnosis"].result()
    refs["tour_selection"] = refs["select_" + refs["selection"]["meta"]["method"]]
    methods = [refs[k] for k in ("select_greedy", "select_weighted", "select_annealing", "select_exact") if k in refs]
    curve = []

    def submit_curve(ordered: dict) -> None:
        # what 90 .. 100 % of the measurable area costs, from this plan's matrix, selections and tours:
        # it needs the tour only, so it runs beside the last mask chunks and the stops' views
        curve.append(coverage_curve_task.submit(
            run["run_dir"], refs["visibility"], refs["selection"], methods, ordered["tour"], ordered["distances"],
            ordered["robot_tour"], refs.get("lower_bound")))

    refs.update(plan_ordering(run, config, refs, grid=grid.result(), after_tour=submit_curve))
    # the selection's plots (the report's, needed at the end only) in the flow's thread once the views are
    # made, beside the curve's end: submitted with the selection they held one of the two workers for most
    # of the distance rows, and beside the curve and the views the three shared two cores
    plot_selection_task(run["run_dir"], refs["part"], refs["visibility"], methods, config.seed)
    # the plan's files need the tool path and the masks only: written while the curve ends
    tours = [refs["robot_tour"], *refs.get("setup_tour", [])] if refs.get("robot_tour") is not None else None
    programs = {"robot": config.robot.model_dump(), "part_path": run["part_path"]} if tours else None
    outputs = [{"toolpath": t, "masks": m} for t, m in zip(refs.get("setup_toolpath", []), refs.get("setup_masks", []))]
    exports = export_files_task(run["run_dir"], refs["toolpath"], refs["masks"], tours, programs, outputs)
    if "lower_bound" in refs:
        refs["lower_bound"] = refs["lower_bound"].result()
    refs["coverage_curve"] = curve[0].result()
    recording = record_run_task(run["run_dir"], refs)
    summary = write_run_files(run, config, refs, recording, exports)
    # one document for the customer and the auditor, linked from the Prefect run
    summary["report"] = write_report_task(run, config, summary, refs)
    publish_report_task(summary["report"])
    publish_run_artifacts_task(summary, refs)  # the summary and the methods compared, in the Prefect UI
    return summary


def task_runner_for(config: PlanConfig):
    """The task runner the configuration asks for: an existing Dask cluster, or local threads."""
    address = config.execution.dask_address
    if address:
        from flows.dask_runner import RecordingDaskTaskRunner

        return RecordingDaskTaskRunner(address=address)
    return ThreadPoolTaskRunner(max_workers=config.execution.local_workers)


def plan_part_for(config: PlanConfig):
    """`plan_part` bound to the configuration's task runner."""
    return plan_part.with_options(task_runner=task_runner_for(config))
