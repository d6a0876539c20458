"""Errors in what the user gave, and the checks of a part file that need no parsing.

`InputError` is the one exception class that means "the input is wrong, not the
program": a part file, a configuration value or a combination of parameters that
cannot be planned.  Its message is one line that names the problem and the remedy.
The command line reports it as such (exit status 2); every other exception is an
internal error.  `PartError` (a part file) and `viewplan.config.ConfigError` (a
configuration) are its two kinds.

This module imports only the standard library, so the command line can refuse a
missing, empty or unsupported file before loading anything heavy.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["InputError", "PartError", "PART_SUFFIXES", "check_part_file"]

#: file suffixes a part may have: trimesh's mesh formats and STEP
PART_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".glb", ".gltf", ".3mf", ".dae", ".step", ".stp")


class InputError(ValueError):
    """Input that cannot be planned; the message is one line naming the problem and the remedy."""


class PartError(InputError):
    """A part file that cannot be planned; the message names the problem and the remedy."""


def check_part_file(path: str | Path, *, suffixes: tuple[str, ...] | None = PART_SUFFIXES) -> Path:
    """Refuse a part path that cannot be read as a part, without parsing it.

    Parameters
    ----------
    path : str or Path
        The part file as the user named it.
    suffixes : tuple of str or None
        Lower-case suffixes accepted (with the dot); None accepts any.

    Returns
    -------
    Path
        ``path`` as a Path (not resolved).

    Raises
    ------
    PartError
        Missing path, a directory or other non-regular file, an empty or unreadable file, or a suffix not in
        ``suffixes``.
    """
    p = Path(path)
    if not p.exists():
        raise PartError(f"part file not found: {p} (check the path)")
    if p.is_dir():
        raise PartError(f"part path is a directory, not a file: {p} (name the mesh or STEP file inside it)")
    if not p.is_file():
        raise PartError(f"part path is not a regular file: {p} (name a mesh or STEP file)")
    if suffixes is not None and p.suffix.lower() not in suffixes:
        shown = repr(p.suffix) if p.suffix else "no suffix"
        raise PartError(
            f"unsupported part format ({shown}): {p}; save it as one of {', '.join(s.lstrip('.') for s in suffixes)}"
        )
    try:
        size = p.stat().st_size
        with open(p, "rb") as fh:
            fh.read(1)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise PartError(f"part file cannot be read: {p}: {reason} (check its permissions and the disk)") from None
    if size == 0:
        raise PartError(f"part file is empty (0 bytes): {p} (export the mesh again)")
    return p
