"""The run's Rerun recording, by stage family: each module logs what its stages produced.

Every ``log_<stage>(rec, ...)`` function reads its artifacts (references, never arrays
passed between tasks), logs them to an explicit `rerun.RecordingStream` under the
hierarchy of `rerun_blueprints.paths.Paths`, and returns nothing.  Bulk data goes as
columns (`rerun.send_columns`), styling is logged once as static.  Each family module
ends with ``LOGGERS``, stage -> ``logger(rec, ref, context)``: adding a stage's
recording touches its family's module only.  `tasks.segments` writes each stage's
entities to a segment of its own when the stage finishes, and assembles
``recording.rrd`` from them with the default blueprint of `rerun_blueprints.plan`.

    geometry    part (the mesh), grid (occupied cells)
    coverage    samples, seeds, validity and topup (candidates by reason), visibility
    selection   select_<method>: steps, coverage, traces, chosen poses
    ordering    tour (traces, matrix in tour order), toolpath (path, stops, camera per stop)
    masks       masks: the mask per stop under its camera
    diagnosis   diagnosis: uncovered faces by reason
    robot       reach (candidates by reach reason), robot_tour (the arm along the program)
    meta        the run's facts (``meta/summary``), read back by `viewplan audit`
    context     what a logger may read (`Context`: its inputs, else found by lineage)

Sizes (bunny, 45k faces): face sets added per selection step are centroid points, not
meshes; coverage and diagnosis meshes are logged once; masks are u8 segmentation
images, which the .rrd's compression shrinks about 30-fold; long solver traces are
decimated to a min/max envelope.
"""

from __future__ import annotations

from typing import Callable

from tasks.recording import coverage, diagnosis, geometry, masks, ordering, robot, selection

__all__ = ["SEGMENT_LOGGERS", "coverage", "diagnosis", "geometry", "masks", "ordering", "robot", "selection",
           "meta", "context"]

#: stage -> logger(rec, ref, context); stages not listed hold only their document
SEGMENT_LOGGERS: dict[str, Callable] = {
    **geometry.LOGGERS, **coverage.LOGGERS, **selection.LOGGERS, **ordering.LOGGERS,
    **masks.LOGGERS, **diagnosis.LOGGERS, **robot.LOGGERS,
}
