"""The plan flow: part -> candidate viewpoints -> measurability -> selection -> recording.

Wiring only: every value comes from the configuration; every computation is a task.
"""

from __future__ import annotations

from prefect import flow, unmapped
from prefect.task_runners import ThreadPoolTaskRunner

from tasks.part import load_part_task
from tasks.recording import record_run_task
from tasks.report import prepare_run, write_run_files
from tasks.selection import select_greedy_task
from tasks.viewpoints import check_validity_task, compute_poses_task, sample_surface_task, select_seeds_task
from tasks.visibility import assemble_visibility_task, cast_visibility_chunk_task, visibility_chunks
from viewplan.config import PlanConfig
from viewplan.visibility import ViewCriteria

__all__ = ["plan_part", "plan_viewpoints", "task_runner_for", "plan_part_for"]


def plan_viewpoints(run: dict, config: PlanConfig) -> dict:
    """Wire the viewpoint-generation and selection stages; returns the artifact refs by stage."""
    run_dir = run["run_dir"]
    cam = config.camera
    mesh = {**config.mesh.model_dump(), "max_edge_mm_resolved": config.resolved_max_edge_mm()}
    part = load_part_task(run_dir, run["part_path"], run["file_hash"], mesh, cam.scan_distance_mm)
    samples = sample_surface_task(run_dir, part, config.sampling.seed_fraction, config.seed)
    seeds = select_seeds_task(run_dir, samples)
    poses = compute_poses_task(run_dir, part, seeds, cam.scan_distance_mm)
    validity = check_validity_task(run_dir, part, seeds, poses, cam.sphere_radius_mm)
    spans = visibility_chunks(validity["meta"]["valid"], config.visibility.chunk_viewpoints)
    criteria = ViewCriteria.from_camera(cam).__dict__
    chunks = cast_visibility_chunk_task.map(
        unmapped(run_dir), unmapped(part), unmapped(poses), unmapped(validity), spans, unmapped(criteria)
    ).result()
    visibility = assemble_visibility_task(run_dir, part, validity, chunks)
    greedy = select_greedy_task(run_dir, part, visibility)
    return {
        "part": part, "samples": samples, "seeds": seeds, "poses": poses, "validity": validity,
        "visibility_chunk": list(chunks), "visibility": visibility, "select_greedy": greedy,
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
    run = prepare_run(part, out_dir)
    refs = plan_viewpoints(run, config)
    recording = record_run_task(run["run_dir"], refs)
    return write_run_files(run, config, refs, recording)


def task_runner_for(config: PlanConfig):
    """The task runner the configuration asks for: an existing Dask cluster, or local threads."""
    address = config.execution.dask_address
    if address:
        from prefect_dask import DaskTaskRunner

        return DaskTaskRunner(address=address)
    return ThreadPoolTaskRunner(max_workers=config.execution.local_workers)


def plan_part_for(config: PlanConfig):
    """`plan_part` bound to the configuration's task runner."""
    return plan_part.with_options(task_runner=task_runner_for(config))
