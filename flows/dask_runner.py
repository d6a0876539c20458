"""The Dask task runner of a plan: prefect-dask's, with every worker recording the stages it runs.

A stage's recording segment is written by the process that ran the stage (`tasks.segments`,
a stage listener of `tasks._prefect`). The flow's process adds the listener itself
(`flows.plan.record_stages`); a worker process gets it from `StageRecordingPlugin`, which
this runner registers with the cluster once its client connects, so workers started
before or after the plan (``dask worker tcp://...``) write their segments alike.
"""

from __future__ import annotations

from distributed import WorkerPlugin
from prefect_dask import DaskTaskRunner

from tasks import segments
from tasks._prefect import add_stage_listener

__all__ = ["StageRecordingPlugin", "RecordingDaskTaskRunner"]


class StageRecordingPlugin(WorkerPlugin):
    """On every worker: `tasks.segments` listens to the stages the worker runs."""

    name = "viewplan-stage-recording"

    def setup(self, worker) -> None:  # noqa: D401 - Dask's hook
        add_stage_listener(segments)


class RecordingDaskTaskRunner(DaskTaskRunner):
    """prefect-dask's runner; its client registers `StageRecordingPlugin` when it first connects."""

    @property
    def client(self):
        client = super().client
        if not getattr(self, "_recording_plugin", False):
            client.register_plugin(StageRecordingPlugin(), name=StageRecordingPlugin.name)
            self._recording_plugin = True
        return client
