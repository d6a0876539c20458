"""Task: the run folder's plain files for robot cells and image pipelines, from the artifacts.

Not cached: it rewrites ``toolpath.json``, ``toolpath.csv``, ``masks/*.png``,
``masks/intrinsics.json`` and, with a robot, per setup k (1-based, in setup order)
``setup_<k>/robot_program.json``, ``setup_<k>/robot_program.csv``, ``setup_<k>/program.script``
(UR arms) and ``setup_<k>/setup_sheet.png`` (when the ``robot_tour`` artifact holds a
non-empty ``setup_sheet_png``) from the Zarr artifacts on every run (skipping files that are
already identical), so a deleted or edited export comes back.  The first setup's
``robot_program.json``, ``robot_program.csv`` and ``program.script`` are also written at the
top of the run folder, where a single-setup plan has always put them (backward compatible);
A further setup's (k >= 2) Cartesian tool path and masks (`tasks.setup_outputs`) go into its
``setup_<k>/`` as ``toolpath.json``, ``toolpath.csv`` and ``masks/`` (the first setup's are the
run folder's).  ``setup_<k>/`` folders of setups a later plan no longer has lose those files.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from PIL import Image
from prefect import task

from tasks import store
from tasks._files import encoded
from tasks.programs import part_name_of, remove_unchosen, resolved_formats, write_setup_programs
from tasks.report import atomic_write_bytes, atomic_write_text
from viewplan.robot.config import RobotConfig

__all__ = ["export_files_task", "mask_png_name", "setup_dir_name", "SETUP_FILES", "SETUP_PATH_FILES", "TOP_LEVEL_ROBOT_FILES"]

#: the files of one setup, in ``setup_<k>/``
SETUP_FILES = ("robot_program.json", "robot_program.csv", "program.script", "setup_sheet.png")
#: a further setup's tool path files in ``setup_<k>/`` (the first setup's are at the run folder's top)
SETUP_PATH_FILES = ("toolpath.json", "toolpath.csv")
#: the first setup's files also written at the run folder's top (where a plan of one setup keeps them)
TOP_LEVEL_ROBOT_FILES = ("robot_program.json", "robot_program.csv", "program.script")


def mask_png_name(stop: int, viewpoint_id: int) -> str:
    """File name of one mask: stop number in tour order, then the viewpoint (candidate) id."""
    return f"stop{stop:04d}_vp{viewpoint_id:06d}.png"


def setup_dir_name(setup: int) -> str:
    """Folder of one setup's files in the run folder (``setup`` 1-based)."""
    return f"setup_{int(setup)}"


def _robot_files(robot_tour: Mapping[str, Any]) -> dict[str, bytes]:
    """File name -> bytes of one setup's ``robot_tour`` artifact (no script for non-UR arms,
    no sheet when the artifact has no or an empty ``setup_sheet_png``)."""
    a = store.read_artifact(robot_tour, ["program_json", "program_csv", "program_script"])
    files = {"robot_program.json": a["program_json"].tobytes(), "robot_program.csv": a["program_csv"].tobytes()}
    if a["program_script"].size:
        files["program.script"] = a["program_script"].tobytes()
    if "setup_sheet_png" in store.array_names(robot_tour):  # artifacts written before setup sheets have none
        png = store.read_artifact(robot_tour, ["setup_sheet_png"])["setup_sheet_png"]
        if png.size:
            files["setup_sheet.png"] = png.tobytes()
    return files


def _remove_stale_setups(run: Path, count: int) -> None:
    """Our files in ``setup_<k>/`` for k > count (a setup an earlier plan had); the folder if then empty."""
    for folder in run.glob("setup_*"):
        suffix = folder.name[len("setup_"):]
        if folder.is_dir() and suffix.isdigit() and int(suffix) > count:
            for name in SETUP_FILES + SETUP_PATH_FILES:
                (folder / name).unlink(missing_ok=True)
            _remove_masks(folder / "masks", None)
            remove_unchosen(folder, ())
            if not any(folder.iterdir()):
                folder.rmdir()


def _programs_of(files: dict[str, bytes], folder: Path, programs: Mapping[str, Any]) -> tuple[dict[str, bytes], dict]:
    """The chosen formats written from the setup's ``robot_program.json``; the files left to copy, and the paths."""
    config = RobotConfig(**programs["robot"])
    formats = resolved_formats(config)
    doc = json.loads(files["robot_program.json"].decode())
    paths = write_setup_programs(folder, doc, formats, config, part_name_of(programs.get("part_path")))
    remove_unchosen(folder, formats)
    return {k: v for k, v in files.items() if k == "setup_sheet.png"}, paths


def _export_robot(run: Path, refs: Sequence[Mapping[str, Any]], programs: Mapping[str, Any] | None = None) -> list[dict]:
    """Write every setup's files (and the first setup's at the top); returns their paths per setup."""
    setups = []
    for k, ref in enumerate(refs, start=1):
        files = _robot_files(ref)
        folder = run / setup_dir_name(k)
        paths: dict = {}
        if programs is not None:
            files, paths = _programs_of(files, folder, programs)
            for name in TOP_LEVEL_ROBOT_FILES:
                if (folder / name).is_file():
                    files[name] = (folder / name).read_bytes()
        for name in SETUP_FILES:
            if name in files:
                atomic_write_bytes(folder / name, files[name], skip_unchanged=True)
            else:  # e.g. a sheet of an earlier plan that this artifact has not: never leave a stale one
                (folder / name).unlink(missing_ok=True)
        if k == 1:
            for name in TOP_LEVEL_ROBOT_FILES:
                if name in files:
                    atomic_write_bytes(run / name, files[name], skip_unchanged=True)
                elif programs is not None:  # a format this plan does not write: no stale copy at the top
                    (run / name).unlink(missing_ok=True)
        setups.append({
            "setup": k,
            "dir": str(folder),
            "robot_program": str(folder / "robot_program.json"),
            "robot_program_csv": str(folder / "robot_program.csv"),
            "robot_script": str(folder / "program.script") if "program.script" in files else None,
            "setup_sheet": str(folder / "setup_sheet.png") if "setup_sheet.png" in files else None,
            "programs": paths,
        })
    _remove_stale_setups(run, len(refs))
    return setups


def _remove_masks(folder: Path, wanted: set[str] | None) -> None:
    """Our mask files in ``folder`` but those named in ``wanted``; None: every one, the intrinsics and
    the folder if then empty."""
    if not folder.is_dir():
        return
    for old in folder.glob("stop*_vp*.png"):
        if wanted is None or old.name not in wanted:
            old.unlink()
    if wanted is None:
        (folder / "intrinsics.json").unlink(missing_ok=True)
        _manifest_of(folder).unlink(missing_ok=True)
        if not any(folder.iterdir()):
            folder.rmdir()


#: beside a masks folder (not in it: the folder holds the masks alone): the artifact its files were
#: written from, and the folder's files' names, sizes and times (`tasks.store.stat_signature`)
MASKS_MANIFEST = ".masks.json"


def _manifest_of(folder: Path) -> Path:
    return folder.parent / MASKS_MANIFEST


def _masks_written(folder: Path, masks: Mapping[str, Any]) -> list[str] | None:
    """The file names when `MASKS_MANIFEST` says the folder holds this artifact's files, untouched since."""
    try:
        saved = json.loads(_manifest_of(folder).read_text(encoding="utf-8"))
        names = list(saved["files"])
        if saved["hash"] != masks["hash"] or store.stat_signature(folder) != saved["stat"]:
            return None
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return names


def _mask_png(mask: np.ndarray) -> bytes:
    """One mask's PNG: (h, w) bool -> 8-bit grey, 255 where measurable."""
    buf = io.BytesIO()
    Image.fromarray((mask.astype(np.uint8) * 255)).save(buf, format="PNG", optimize=False)
    return buf.getvalue()


def _write_masks(folder: Path, masks: Mapping[str, Any]) -> list[str]:
    """One PNG per mask of a ``masks`` (or ``setup_masks``) artifact and ``intrinsics.json``; the file names.

    Skipped when the folder holds the files of this very artifact, each as it was written (a fully
    cached rerun: the same files, the PNGs not encoded again); else every file is written (an
    unchanged one keeps its time) and the manifest after them.
    """
    done = _masks_written(folder, masks)
    if done is not None:
        return done
    _manifest_of(folder).unlink(missing_ok=True)
    a = store.read_artifact(masks, ["masks", "viewpoint_id", "stop"])
    attrs = store.read_attrs(masks)["attrs"]
    names = []
    for png, vid, stop in zip(encoded(_mask_png, a["masks"]), a["viewpoint_id"], a["stop"]):
        name = mask_png_name(int(stop), int(vid))
        atomic_write_bytes(folder / name, png, skip_unchanged=True)
        names.append(name)
    _remove_masks(folder, set(names))
    atomic_write_text(
        folder / "intrinsics.json",
        json.dumps({"intrinsics": attrs["intrinsics"], "files": names,
                    "convention": "pinhole; +Z optical axis, +X right (columns), +Y down (rows); pixel = 1 measurable"},
                   indent=2) + "\n",
    )
    atomic_write_text(_manifest_of(folder), json.dumps(
        {"hash": masks["hash"], "files": names, "stat": store.stat_signature(folder)}) + "\n")
    return names


def _write_toolpath(folder: Path, toolpath: Mapping[str, Any]) -> None:
    """``toolpath.json`` and ``toolpath.csv`` of a ``toolpath`` (or ``setup_toolpath``) artifact."""
    a = store.read_artifact(toolpath, ["toolpath_json", "toolpath_csv"])
    atomic_write_bytes(folder / "toolpath.json", a["toolpath_json"].tobytes(), skip_unchanged=True)
    atomic_write_bytes(folder / "toolpath.csv", a["toolpath_csv"].tobytes(), skip_unchanged=True)


def _export_setup_paths(run: Path, setups: list[dict], outputs: Sequence[Mapping[str, Any]]) -> None:
    """Each further setup's ``toolpath.json``, ``toolpath.csv`` and ``masks/`` in its ``setup_<k>/``; their
    paths added to its entry of ``setups`` (the first setup's entry names the run folder's)."""
    by_setup = {int(store.read_attrs(o["toolpath"])["attrs"]["setup"]): o for o in outputs}
    for entry in setups:
        folder = Path(entry["dir"])
        o = by_setup.get(int(entry["setup"]))
        if o is None:  # the first setup (its files are at the top), or one without outputs: no stale copies
            for name in SETUP_PATH_FILES:
                (folder / name).unlink(missing_ok=True)
            _remove_masks(folder / "masks", None)
            entry.update({"toolpath": None, "toolpath_csv": None, "masks_dir": None, "masks": 0}
                         if int(entry["setup"]) > 1 else {})
            continue
        _write_toolpath(folder, o["toolpath"])
        names = _write_masks(folder / "masks", o["masks"])
        entry.update({"toolpath": str(folder / "toolpath.json"), "toolpath_csv": str(folder / "toolpath.csv"),
                      "masks_dir": str(folder / "masks"), "masks": len(names)})


@task(name="export_files", cache_policy=None, persist_result=False)
def export_files_task(run_dir: str, toolpath: dict | None, masks: dict | None,
                      robot_tour: dict | list[dict] | None = None, programs: dict | None = None,
                      setup_outputs: list[dict] | None = None) -> dict:
    """Write the exports; returns their paths.

    Parameters
    ----------
    run_dir : the run folder
    toolpath, masks : the ``toolpath`` and ``masks`` artifacts, or None
    robot_tour : one ``robot_tour`` artifact (`tasks.robot.robot_tour_task`), or a list of
        them, one per setup in setup order, or None: per setup k ``setup_<k>/`` with
        ``robot_program.json``, ``robot_program.csv``, for UR arms ``program.script`` and,
        when the artifact holds one, ``setup_sheet.png``; the first setup's program files
        also at the top of the run folder (where a plan of one setup keeps them)
    programs : None, or ``robot`` (the ``[robot]`` section) and ``part_path``: the setups'
        programs in ``robot.program_formats`` (:mod:`tasks.programs`) written from their
        ``robot_program.json``; None keeps the artifacts' JSON, CSV and URScript as stored
    setup_outputs : None, or per further setup its ``toolpath`` and ``masks`` (the
        ``setup_toolpath`` and ``setup_masks`` artifacts of `tasks.setup_outputs`): written
        in its ``setup_<k>/`` as ``toolpath.json``, ``toolpath.csv`` and ``masks/``

    Returns
    -------
    dict : ``toolpath``, ``toolpath_csv``, ``masks_dir``, ``masks`` (count) and, with a robot,
        ``robot_setup_files``: per setup its ``setup``, ``dir``, ``robot_program``,
        ``robot_program_csv``, ``robot_script`` and ``setup_sheet`` paths (None when absent)
        and, for a further setup, ``toolpath``, ``toolpath_csv``, ``masks_dir`` and ``masks``
    """
    out: dict = {}
    run = Path(run_dir)
    if robot_tour is not None:
        refs = [robot_tour] if isinstance(robot_tour, Mapping) else list(robot_tour)
        if refs:
            # the top-level paths go into summary.json's ``robot`` object (tasks.report.build_summary)
            out["robot_setup_files"] = _export_robot(run, refs, programs)
            _export_setup_paths(run, out["robot_setup_files"], setup_outputs or [])
    if toolpath is not None:
        _write_toolpath(run, toolpath)
        out["toolpath"] = str(run / "toolpath.json")
        out["toolpath_csv"] = str(run / "toolpath.csv")
    if masks is not None:
        out["masks_dir"], out["masks"] = str(run / "masks"), len(_write_masks(run / "masks", masks))
    return out
