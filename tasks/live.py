"""The live Rerun viewer: one stream per process, viewer and run, fed segment by segment.

``viewplan plan --viewer`` sets `VIEWER_ENV`; every process that finishes a stage (the
flow's, a Dask worker's) sends that stage's segment, and a solver's progress its values,
to the viewer at that URL under the run's one recording id (`run_recording_id`).  No
stage logger lives here, so the progress lines of a stage can stream without making
the recording code an input of the stage's code version.
"""

from __future__ import annotations

import os
import socket
import threading
from pathlib import Path

import rerun as rr

from rerun_blueprints.paths import METHODS
from rerun_blueprints.plan import APP_ID, plan_blueprint

__all__ = ["VIEWER_ENV", "run_recording_id", "live_stream", "stream_segment", "live_viewer_url"]

#: gRPC URL of a live Rerun viewer (``rerun+http://127.0.0.1:9876/proxy``); set by ``viewplan plan --viewer``
VIEWER_ENV = "VIEWPLAN_VIEWER_URL"


def run_recording_id(run_dir: str | Path) -> str:
    """The recording id of a run folder: its name (``<stem>-<sha12 of the part>``).

    Derived from the folder alone, so every process writing or streaming a
    segment of the run (a Dask worker, the flow, the audit) agrees on it without
    being told, and the viewer shows one recording per part.
    """
    return f"viewplan-{Path(run_dir).name}"


_LIVE_LOCK = threading.Lock()
_LIVE: dict[tuple[str, str], rr.RecordingStream] = {}


def live_stream(url: str, run_dir: str | Path) -> rr.RecordingStream:
    """One stream per process, viewer and run, connected once; the blueprint and name go first."""
    rid = run_recording_id(run_dir)
    with _LIVE_LOCK:
        rec = _LIVE.get((url, rid))
        if rec is None:
            rec = rr.RecordingStream(APP_ID, recording_id=rid)
            rec.connect_grpc(url)
            rec.send_recording_name(Path(run_dir).name)
            rec.send_blueprint(plan_blueprint(METHODS), make_active=False, make_default=True)
            _LIVE[(url, rid)] = rec
        return rec


def stream_segment(path: str | Path, run_dir: str | Path, *, url: str | None = None) -> bool:
    """Send a segment's chunks to the live viewer at ``url`` (default ``$VIEWPLAN_VIEWER_URL``).

    Returns whether anything was sent (False without a viewer).
    """
    url = url or os.environ.get(VIEWER_ENV)
    if not url:
        return False
    from rerun.chunk import RrdReader

    rec = live_stream(url, Path(run_dir))
    rec.send_chunks(RrdReader(str(path)).stream())
    rec.flush()
    return True


def live_viewer_url(target: str | None) -> str:
    """The gRPC URL of the viewer ``viewplan plan --viewer [TARGET]`` streams to.

    ``TARGET`` is a URL (``rerun+http://host:port/proxy``) or a port on
    127.0.0.1; without one, a viewer listening on 127.0.0.1:9876 is used, and
    when none listens there one is spawned (`rerun.spawn`).
    """
    if target and "://" in target:
        return target
    port = int(target) if target else 9876
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    with socket.socket() as s:
        s.settimeout(0.5)
        listening = s.connect_ex(("127.0.0.1", port)) == 0
    if not listening:
        rr.spawn(port=port, connect=False, hide_welcome_screen=True)
    return url
