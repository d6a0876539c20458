"""The controller programs of a run's setups, written from their ``robot_program.json``.

Per setup folder (``setup_<k>/``) and format: ``program.script`` (URScript), ``rapid/<module>.mod``,
``krl/<module>.src`` + ``.dat`` (the main module and its parts), ``tp/<name>.ls``,
``ros2/trajectory.yaml``, ``robot_program.csv``; ``robot_program.json`` is always there (it
is what :func:`write_setup_programs` and ``viewplan program`` read).  Used by the export at the
end of a plan and by ``viewplan program RUN_DIR --format F`` for an existing run, so both write
the same bytes.
"""

from __future__ import annotations

from pathlib import Path

from tasks.report import atomic_write_bytes
from viewplan.robot.config import RobotConfig, resolve_model
from viewplan.robot.post import PostOptions, native_format, write_format
from viewplan.robot.program import program_csv, program_json

__all__ = ["FORMAT_DIRS", "resolved_formats", "post_options", "write_setup_programs", "part_name_of", "remove_unchosen",
           "write_run_programs"]

#: sub-folder of a setup folder per multi-file format (URScript and CSV sit in the setup folder)
FORMAT_DIRS = {"rapid": "rapid", "krl": "krl", "tp": "tp", "ros2": "ros2"}
_SUFFIXES = (".mod", ".src", ".dat", ".ls", ".yaml")


def resolved_formats(config: RobotConfig) -> tuple[str, ...]:
    """The formats to write: the configuration's, or the model's native program, json and csv."""
    if config.program_formats is not None:
        return tuple(dict.fromkeys(config.program_formats))
    family = resolve_model(config).family if config.model == "urdf" else "ur"
    return (native_format(config.model, family), "json", "csv")


def part_name_of(part_path: str | None) -> str:
    """The part's name for the programs' messages: its file's stem ("part" without one)."""
    return Path(part_path).stem if part_path else "part"


def post_options(config: RobotConfig, part_name: str, setup: int) -> PostOptions:
    """The writers' options from the ``[robot]`` section, for one setup of one part."""
    return PostOptions(
        name=f"{part_name}_s{int(setup)}", part_name=part_name, sheet=f"setup_{int(setup)}/setup_sheet.png",
        dwell_s=config.dwell_s, trigger_line=config.trigger_line, trigger_reset_line=config.trigger_reset_line,
        trigger_output=config.trigger_output, rapid_trigger_signal=config.rapid_trigger_signal,
        camera_mass_kg=config.camera_mass_kg, krl_points_per_module=config.krl_points_per_module,
    )


def _write(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("ascii"), skip_unchanged=True)


def _replace_dir(folder: Path, files: dict[str, str]) -> list[str]:
    """Write ``files`` into ``folder``; our older files there that this program has not are removed."""
    for old in folder.glob("*") if folder.is_dir() else ():
        if old.suffix in _SUFFIXES and old.name not in files:
            old.unlink()
    for name, text in files.items():
        _write(folder / name, text)
    return [str(folder / name) for name in sorted(files)]


def write_setup_programs(folder: Path, program: dict, formats, config: RobotConfig, part_name: str) -> dict[str, list[str]]:
    """Write one setup's programs in ``formats`` into ``folder``; returns the paths per format.

    Raises
    ------
    ValueError
        A format this arm's controller does not load (e.g. KRL for an ABB arm).
    """
    folder = Path(folder)
    options = post_options(config, part_name, program["setup"]["index"])
    out: dict[str, list[str]] = {}
    formats = list(dict.fromkeys(["json", *formats]))
    for fmt in formats:
        if fmt == "json":
            _write(folder / "robot_program.json", program_json(program))
            out[fmt] = [str(folder / "robot_program.json")]
        elif fmt == "csv":
            _write(folder / "robot_program.csv", program_csv(program))
            out[fmt] = [str(folder / "robot_program.csv")]
        elif fmt == "urscript":
            _write(folder / "program.script", write_format(program, fmt, options)["program.script"])
            out[fmt] = [str(folder / "program.script")]
        else:
            out[fmt] = _replace_dir(folder / FORMAT_DIRS[fmt], write_format(program, fmt, options))
    return out


def remove_unchosen(folder: Path, formats) -> None:
    """Remove the programs of formats not in ``formats`` from a setup folder (an earlier plan's)."""
    folder = Path(folder)
    if "csv" not in formats:
        (folder / "robot_program.csv").unlink(missing_ok=True)
    if "urscript" not in formats:
        (folder / "program.script").unlink(missing_ok=True)
    for fmt, sub in FORMAT_DIRS.items():
        if fmt not in formats and (folder / sub).is_dir():
            _replace_dir(folder / sub, {})
            if not any((folder / sub).iterdir()):
                (folder / sub).rmdir()


def _run_config(run: Path, model: str) -> RobotConfig:
    """The run's ``[robot]`` section (its ``config.toml``), or the defaults for ``model`` without one."""
    from viewplan.config import load_config

    path = run / "config.toml"
    config = load_config(path).robot if path.is_file() else RobotConfig(model=model)
    return config if config.model == model else config.model_copy(update={"model": model})


def write_run_programs(run_dir: str | Path, formats) -> dict[int, dict[str, list[str]]]:
    """Write ``formats`` for every setup of an existing run folder from its ``setup_<k>/robot_program.json``.

    Nothing is planned again: the programs are the run's, in other languages.  Returns the
    paths per setup and format.

    Raises
    ------
    InputError
        Not a run folder with robot programs, an unreadable program, or a format the run's
        arm does not load (nothing is written then).
    """
    import json as _json

    from viewplan.errors import InputError

    run = Path(run_dir)
    folders = sorted((p for p in run.glob("setup_*") if p.is_dir() and p.name[6:].isdigit()), key=lambda p: int(p.name[6:]))
    docs = []
    for folder in folders:
        path = folder / "robot_program.json"
        if not path.is_file():
            continue
        try:
            docs.append((folder, _json.loads(path.read_text())))
        except (OSError, ValueError) as exc:
            raise InputError(f"{path} is not a readable robot program ({exc}); plan the part again") from None
    if not docs:
        raise InputError(f"{run} holds no setup_<k>/robot_program.json: not the run folder of a plan with a robot")
    model = docs[0][1]["robot"]["model"]
    config = _run_config(run, model)
    try:
        part = _json.loads((run / "part.json").read_text()).get("source") if (run / "part.json").is_file() else None
        for fmt in formats:  # check every format first: no half-written set
            if fmt not in ("json", "csv"):
                write_format(docs[0][1], fmt, post_options(config, part_name_of(part), 1))
        return {d["setup"]["index"]: write_setup_programs(folder, d, formats, config, part_name_of(part))
                for folder, d in docs}
    except ValueError as exc:
        raise InputError(str(exc)) from None
