"""Task: the run folder's plain files for robot cells and image pipelines, from the artifacts.

Not cached: it rewrites ``toolpath.json``, ``toolpath.csv``, ``masks/*.png``,
``masks/intrinsics.json`` and, with a robot, ``robot_program.json``, ``robot_program.csv``
and ``program.script`` from the Zarr artifacts on every run (skipping files that are
already identical), so a deleted or edited export comes back.
"""

from __future__ import annotations

import io
import json
import uuid
from pathlib import Path

import numpy as np
from PIL import Image
from prefect import task

from tasks import store
from tasks.report import atomic_write_text

__all__ = ["export_files_task", "mask_png_name"]


def mask_png_name(stop: int, viewpoint_id: int) -> str:
    """File name of one mask: stop number in tour order, then the viewpoint (candidate) id."""
    return f"stop{stop:04d}_vp{viewpoint_id:06d}.png"


def _write_bytes(path: Path, data: bytes) -> None:
    if path.is_file() and path.read_bytes() == data:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    # a name of its own: two plans exporting into one run folder at once must not share a half-written file
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        tmp.write_bytes(data)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


@task(name="export_files", cache_policy=None, persist_result=False)
def export_files_task(run_dir: str, toolpath: dict | None, masks: dict | None, robot_tour: dict | None = None) -> dict:
    """Write the exports; returns their paths.

    With ``robot_tour`` (`tasks.robot.robot_tour_task`): ``robot_program.json``,
    ``robot_program.csv`` and, for UR arms, ``program.script``.
    """
    out: dict = {}
    run = Path(run_dir)
    if robot_tour is not None:
        a = store.read_artifact(robot_tour, ["program_json", "program_csv", "program_script"])
        _write_bytes(run / "robot_program.json", a["program_json"].tobytes())
        _write_bytes(run / "robot_program.csv", a["program_csv"].tobytes())
        if a["program_script"].size:
            _write_bytes(run / "program.script", a["program_script"].tobytes())
        # their paths go into summary.json's ``robot`` object (tasks.report.build_summary)
    if toolpath is not None:
        a = store.read_artifact(toolpath, ["toolpath_json", "toolpath_csv"])
        _write_bytes(run / "toolpath.json", a["toolpath_json"].tobytes())
        _write_bytes(run / "toolpath.csv", a["toolpath_csv"].tobytes())
        out["toolpath"] = str(run / "toolpath.json")
        out["toolpath_csv"] = str(run / "toolpath.csv")
    if masks is not None:
        a = store.read_artifact(masks, ["masks", "viewpoint_id", "stop"])
        attrs = store.read_attrs(masks)["attrs"]
        folder = run / "masks"
        names = []
        for m, vid, stop in zip(a["masks"], a["viewpoint_id"], a["stop"]):
            buf = io.BytesIO()
            Image.fromarray((m.astype(np.uint8) * 255)).save(buf, format="PNG", optimize=False)
            name = mask_png_name(int(stop), int(vid))
            _write_bytes(folder / name, buf.getvalue())
            names.append(name)
        wanted = set(names)
        for old in folder.glob("stop*_vp*.png"):
            if old.name not in wanted:
                old.unlink()
        atomic_write_text(
            folder / "intrinsics.json",
            json.dumps({"intrinsics": attrs["intrinsics"], "files": names,
                        "convention": "pinhole; +Z optical axis, +X right (columns), +Y down (rows); pixel = 1 measurable"},
                       indent=2) + "\n",
        )
        out["masks_dir"] = str(folder)
        out["masks"] = len(names)
    return out
