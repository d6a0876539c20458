"""Fuzz campaign: seeded mutations of valid part files and configurations through the command line.

    python -m bench.fuzz [--variants 6] [--seed 0] [--only stl_ascii,step,...] [--spawn] [--json F]
    python -m bench.fuzz --settings only [--settings-sample N] [--plan-slice 24] [--combinations 40]
    python -m bench.run --only fuzz

Two campaigns.  The settings campaign (`bench.settings_cases`) is generated from the
configuration's own model: every field of every section, nested tables and list items
included, set to non-finite, negative, zero, huge, wrong-type and wrong-length values and
unknown keys, each alone and in seeded combinations; every case runs through ``viewplan
config --check`` and a seeded slice of the refused ones through ``viewplan plan``, and each
must be accepted (where the schema allows the value) or refused with exit 2 in one line
naming the setting and what it accepts, with no run folder (`classify_setting`).  Its
counts per kind are printed after the files' campaign.

Every reader (STL ASCII and binary, OBJ, PLY ASCII and binary, OFF, GLB, STEP) gets
seeded mutations of a valid file (`MUTATIONS`: bit flips, truncation at every length
class of `TRUNCATIONS`, duplicated and deleted blocks, wrong and huge counts, NaN, inf
and 1e308 coordinates, non-UTF-8 bytes); the TOML configuration gets generated files
(wrong values of every kind for random fields, unknown keys, broken syntax, non-UTF-8
bytes, random combinations of plausible values).  The valid files are the demo part
(340 faces) and a 30 mm STEP box.  Each case runs ``viewplan plan FILE --out DIR``
(``flows.cli.main``, the console script's body) with a bounded time and ends in one
`outcome`:

``planned``
    The command line's checks accepted the input and the part stage's own reading of
    it (``load_part`` with the refinement the plan would do) succeeds: the plan starts.
``refused``
    Exit status 2, exactly one stderr line ``error: ...``, nothing on stdout, no
    traceback, and no run folder (nor output folder) left behind.
``defect``
    Anything else: exit status 1 or another, a traceback, a refusal of several lines
    or with output, a hang (over ``timeout_s``), an output folder left behind after a
    refusal, or a file the checks accepted that the part stage then cannot read.

Why a case stops where the plan would start: everything bad input can be refused for
is checked before Prefect starts (README, "Bad input"), so what remains after the
checks is the pipeline on a valid closed mesh, which the flow tests cover; a full plan
costs a Prefect server start and 30-90 s, a case here 0.05-1 s.  The case runs with
``PREFECT_API_URL`` pointing at a closed port (no server is started) and
``flows.cli.configure_environment`` -- the first thing the command line does once the
checks pass -- replaced by a stop; the part stage's reading then runs in the same
process.  ``--plan-accepted N`` plans the first N accepted mutants for real, through
the console script in a new process (``viewplan plan``, its own Prefect server).

How a case runs: the campaign process imports the command line and the readers once,
then forks one child per case (a new interpreter per case would cost 2-4 s of imports:
``--spawn`` does that instead); the child's stdout and stderr are files, its address
space is capped (`MEMORY_LIMIT_BYTES`), and it is killed at the time bound.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import resource
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from viewplan.config import toml_value

ROOT = Path(__file__).resolve().parents[1]

__all__ = [
    "Case", "CaseResult", "MESH_FORMATS", "MUTATIONS", "TRUNCATIONS", "CONFIG_KINDS",
    "base_files", "build_cases", "run_case", "run_campaign", "format_counts", "main",
]

#: every reader the campaign mutates: format name -> file suffix
MESH_FORMATS = {
    "stl_ascii": ".stl", "stl_binary": ".stl", "obj": ".obj", "ply_ascii": ".ply", "ply_binary": ".ply",
    "off": ".off", "glb": ".glb", "step": ".step",
}
#: formats whose body is text (lines): blocks are whole lines, numbers are tokens
TEXT_FORMATS = ("stl_ascii", "obj", "ply_ascii", "off", "step")
#: the length classes of a truncation (every class is tried once per `variants // len` round)
TRUNCATIONS = ("1 byte", "under 16 bytes", "inside the header", "a quarter", "a half", "three quarters",
               "all but a few bytes", "all but the last byte")
#: what a coordinate is replaced by
BAD_NUMBERS = ("nan", "NaN", "-nan", "inf", "-inf", "1e308", "-1e308", "1e309", "1.#QNAN", "3.4e38")
#: bytes that are not UTF-8
NON_UTF8 = (b"\xff\xfe", b"\xe9", b"\xc3\x28", b"\x80\x81\x82", b"\xed\xa0\x80", b"\x00")
#: generated configurations
CONFIG_KINDS = ("field_value", "unknown_key", "syntax", "non_utf8", "combination")
#: a case's address space (a file announcing 10^12 vertices must not take the machine's memory)
MEMORY_LIMIT_BYTES = 6 << 30
#: exit status of a child that reached the start of the plan
ACCEPTED = 64
#: where the case's Prefect client would look: a closed port (no server is started)
NO_SERVER_URL = "http://127.0.0.1:9/api"


@dataclass(frozen=True)
class Case:
    """One input of the campaign: a part file (and optionally a configuration)."""

    name: str
    fmt: str
    mutation: str
    detail: str
    data: bytes
    suffix: str
    config: bytes | None = None


@dataclass
class CaseResult:
    """What one case did; ``outcome`` is planned, refused or defect (with ``why`` for a defect)."""

    name: str
    fmt: str
    mutation: str
    detail: str
    outcome: str
    why: str = ""
    returncode: int | None = None
    stderr: str = ""
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------- valid files


def base_files() -> dict[str, bytes]:
    """The valid file of every format in `MESH_FORMATS`, and "toml": the default configuration."""
    from tests.core.geometry.test_step import box_step  # a faceted STEP writer; bench is test code too
    from viewplan.config import PlanConfig, dump_toml
    from viewplan.demo import make_demo_part

    part = make_demo_part()

    def export(file_type: str, **kw) -> bytes:
        data = part.export(file_type=file_type, **kw)
        return data if isinstance(data, bytes) else data.encode()

    return {
        "stl_ascii": export("stl_ascii"), "stl_binary": export("stl"), "obj": export("obj"),
        "ply_ascii": export("ply", encoding="ascii"), "ply_binary": export("ply"), "off": export("off"),
        "glb": export("glb"), "step": box_step(30.0, 20.0, 10.0).encode(), "toml": dump_toml(PlanConfig()).encode(),
    }


# ---------------------------------------------------------------------------------------- mutations


def _header_length(data: bytes, fmt: str) -> int:
    """Bytes of the format's header (what describes the data rather than being it)."""
    if fmt == "stl_binary":
        return 84
    if fmt.startswith("ply"):
        end = data.find(b"end_header\n")
        return end + 11 if end >= 0 else 64
    if fmt == "glb" and len(data) >= 20:
        return 20 + struct.unpack_from("<I", data, 12)[0]
    if fmt == "step":
        end = data.find(b"DATA;")
        return end + 5 if end >= 0 else 64
    first = data.find(b"\n")
    return first + 1 if first > 0 else 16


def mutate_bit_flip(data: bytes, rng: random.Random, fmt: str) -> tuple[str, bytes]:
    n = rng.choice((1, 4, 32))
    out = bytearray(data)
    for _ in range(n):
        i = rng.randrange(len(out))
        out[i] ^= 1 << rng.randrange(8)
    return f"{n} bits", bytes(out)


def mutate_truncate(data: bytes, rng: random.Random, fmt: str, *, variant: int = 0) -> tuple[str, bytes]:
    cls = TRUNCATIONS[variant % len(TRUNCATIONS)]
    n = len(data)
    lengths = {
        "1 byte": 1, "under 16 bytes": rng.randint(2, 15),
        "inside the header": rng.randint(1, max(1, _header_length(data, fmt) - 1)),
        "a quarter": n // 4 + rng.randint(-3, 3), "a half": n // 2 + rng.randint(-3, 3),
        "three quarters": 3 * n // 4 + rng.randint(-3, 3), "all but a few bytes": n - rng.randint(2, 64),
        "all but the last byte": n - 1,
    }
    keep = max(1, min(n - 1, lengths[cls]))
    return f"{cls} ({keep} of {n} bytes)", data[:keep]


def _block(data: bytes, rng: random.Random, fmt: str) -> tuple[int, int]:
    """A random block: whole lines of a text format, else bytes (records of 50 in a binary STL, half the time)."""
    if fmt in TEXT_FORMATS:
        starts = [0] + [m.end() for m in re.finditer(rb"\n", data)][:-1]
        i = rng.randrange(1, len(starts))
        j = min(len(starts) - 1, i + rng.randint(1, max(1, len(starts) // 10)))
        return starts[i], (starts[j] if j > i else len(data))
    if fmt == "stl_binary" and rng.random() < 0.5:
        count = (len(data) - 84) // 50
        i = rng.randrange(count)
        k = rng.randint(1, max(1, count // 10))
        return 84 + 50 * i, 84 + 50 * min(count, i + k)
    a = rng.randrange(len(data))
    return a, min(len(data), a + rng.randint(1, max(1, len(data) // 8)))


def mutate_duplicate_block(data: bytes, rng: random.Random, fmt: str) -> tuple[str, bytes]:
    a, b = _block(data, rng, fmt)
    at = rng.choice((a, b, rng.randrange(len(data))))
    return f"bytes {a}-{b} again at {at}", data[:at] + data[a:b] + data[at:]


def mutate_delete_block(data: bytes, rng: random.Random, fmt: str) -> tuple[str, bytes]:
    a, b = _block(data, rng, fmt)
    return f"bytes {a}-{b} deleted", data[:a] + data[b:]


def _glb_edit(data: bytes, edit: Callable[[str], str]) -> bytes:
    """A GLB with its JSON chunk edited (lengths and padding recomputed)."""
    (json_len,) = struct.unpack_from("<I", data, 12)
    text = edit(data[20:20 + json_len].decode("utf-8"))
    chunk = text.encode("utf-8")
    chunk += b" " * (-len(chunk) % 4)
    rest = data[20 + json_len:]
    body = struct.pack("<II", len(chunk), 0x4E4F534A) + chunk + rest
    return data[:4] + struct.pack("<II", 2, 12 + len(body)) + body


def _replace_nth(data: bytes, pattern: bytes, rng: random.Random, new: Callable[[re.Match], bytes]) -> bytes:
    matches = list(re.finditer(pattern, data))
    if not matches:
        return data
    m = rng.choice(matches)
    return data[:m.start()] + new(m) + data[m.end():]


def _count_edit(data: bytes, rng: random.Random, fmt: str, value: Callable[[int], int]) -> bytes:
    """The file with one of its counts (or, where it has none, one of its references) replaced."""
    if fmt == "stl_binary":
        return data[:80] + struct.pack("<I", value(struct.unpack_from("<I", data, 80)[0]) & 0xFFFFFFFF) + data[84:]
    if fmt.startswith("ply"):
        return _replace_nth(data, rb"element (vertex|face) (\d+)", rng,
                            lambda m: b"element %s %d" % (m.group(1), value(int(m.group(2)))))
    if fmt == "off":
        return _replace_nth(data, rb"(?m)^(\d+) (\d+) (\d+)$", rng,
                            lambda m: b"%d %d %s" % (value(int(m.group(1))), int(m.group(2)), m.group(3))
                            if rng.random() < 0.5 else b"%s %d %s" % (m.group(1), value(int(m.group(2))), m.group(3)))
    if fmt == "obj":
        return _replace_nth(data, rb"(?m)^f (\d+)", rng, lambda m: b"f %d" % value(int(m.group(1))))
    if fmt == "glb":
        return _glb_edit(data, lambda t: re.sub(r'"count":\s*(\d+)', lambda m: f'"count":{value(int(m.group(1)))}',
                                                t, count=1))
    if fmt == "step":
        return _replace_nth(data, rb"#(\d+)(?=[,)])", rng, lambda m: b"#%d" % value(int(m.group(1))))
    # ASCII STL has no count: a facet's vertex lines one too many or one too few
    return _replace_nth(data, rb"vertex [^\n]*\n", rng, lambda m: m.group(0) * rng.choice((0, 2)))


def mutate_wrong_count(data: bytes, rng: random.Random, fmt: str) -> tuple[str, bytes]:
    delta = rng.choice((-1, 1, -7, 13))
    how = rng.choice(("off by", "doubled", "halved"))
    value = {"off by": lambda n: max(0, n + delta), "doubled": lambda n: 2 * n, "halved": lambda n: n // 2}[how]
    return f"a count {how}{f' {delta}' if how == 'off by' else ''}", _count_edit(data, rng, fmt, value)


def mutate_huge_count(data: bytes, rng: random.Random, fmt: str) -> tuple[str, bytes]:
    huge = rng.choice((2**31 - 1, 2**32 - 1, 10**12, 2**63 - 1))
    if fmt == "stl_binary":
        huge &= 0xFFFFFFFF
    return f"a count of {huge:,}", _count_edit(data, rng, fmt, lambda n: huge)


#: the coordinate tokens of each text format (a number in a vertex line)
_COORD = {
    "stl_ascii": rb"(?<=vertex )\S+", "obj": rb"(?m)(?<=^v )\S+", "step": rb"(?<=CARTESIAN_POINT\(''," rb"\()[^,]+",
    "off": rb"(?m)^-?\d+\.\d+(?= )", "ply_ascii": rb"(?m)^-?\d+\.\d+(?= )",
}


def mutate_bad_number(data: bytes, rng: random.Random, fmt: str) -> tuple[str, bytes]:
    word = rng.choice(BAD_NUMBERS)
    if fmt in _COORD:
        if fmt == "stl_ascii" and rng.random() < 0.3:  # the facet normals instead (recomputed anyway)
            return f"{word} in a normal", _replace_nth(data, rb"(?<=facet normal )\S+", rng, lambda m: word.encode())
        return f"{word} coordinate", _replace_nth(data, _COORD[fmt], rng, lambda m: word.encode())
    value = float(word.replace("1.#QNAN", "nan").replace("-nan", "nan"))
    out = bytearray(data)
    if fmt == "stl_binary":
        i = rng.randrange((len(data) - 84) // 50)
        k = rng.randrange(12)  # 3 normal + 9 vertex floats
        struct.pack_into("<f", out, 84 + 50 * i + 4 * k, value if abs(value) < 3.4e38 or value != value else
                         value * float("inf"))
        return f"{word} in float {k} of triangle {i}", bytes(out)
    start = _header_length(data, fmt)
    if fmt == "glb":
        start += 8  # the binary chunk's own header
    at = start + 4 * rng.randrange(max(1, (len(data) - start) // 4 - 1))
    struct.pack_into("<f", out, at, value if abs(value) < 3.4e38 or value != value else value * float("inf"))
    return f"{word} as float32 at byte {at}", bytes(out)


def mutate_non_utf8(data: bytes, rng: random.Random, fmt: str) -> tuple[str, bytes]:
    junk = rng.choice(NON_UTF8)
    if fmt == "stl_binary":
        at = rng.randrange(80)  # the header's text
    elif fmt == "glb":
        at = 20 + rng.randrange(struct.unpack_from("<I", data, 12)[0])  # inside the JSON chunk
    elif fmt == "ply_binary":
        at = rng.randrange(_header_length(data, fmt))
    else:
        at = rng.randrange(len(data))
    return f"{junk!r} at byte {at}", data[:at] + junk + data[at:]


#: every mutation of a part file, by name
MUTATIONS: dict[str, Callable[..., tuple[str, bytes]]] = {
    "bit_flip": mutate_bit_flip, "truncate": mutate_truncate, "duplicate_block": mutate_duplicate_block,
    "delete_block": mutate_delete_block, "wrong_count": mutate_wrong_count, "huge_count": mutate_huge_count,
    "bad_number": mutate_bad_number, "non_utf8": mutate_non_utf8,
}


# ---------------------------------------------------------------------------------------- configurations


def _toml_value(v) -> str:
    """The configuration's own TOML writer, allowed to write the non-finite numbers a case needs."""
    return toml_value(v, non_finite=True)


def dump_tree(tree: dict, prefix: str = "") -> str:
    """A nested dict as TOML (scalars first, then one table per sub-dict)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in tree.items() if not isinstance(v, dict)]
    text = ("" if not prefix else f"[{prefix}]\n") + "".join(x + "\n" for x in lines)
    for k, v in tree.items():
        if isinstance(v, dict):
            text += dump_tree(v, f"{prefix}.{k}" if prefix else k)
    return text


def _leaves(tree: dict, path: tuple = ()) -> list[tuple]:
    out = []
    for k, v in tree.items():
        out.extend(_leaves(v, path + (k,)) if isinstance(v, dict) else [path + (k,)])
    return out


def _set(tree: dict, path: tuple, value) -> None:
    for k in path[:-1]:
        tree = tree[k]
    tree[path[-1]] = value


def _wrong_value(default, rng: random.Random):
    options = [-1, 0, 10**30, 1e308, -1e308, float("nan"), float("inf"), -float("inf"), "text", True, [], [1, 2],
               {"a": 1}, ""]
    if isinstance(default, (int, float)) and not isinstance(default, bool):
        options += [-default, default * 1e6, type(default)(default * 10), default / 10 if default else 1e-300]
    return rng.choice(options)


def generate_config(defaults_text: bytes, rng: random.Random, kind: str) -> tuple[str, bytes]:
    """One generated configuration of kind `CONFIG_KINDS`: (what it is, its bytes)."""
    import copy
    import tomllib

    tree = tomllib.loads(defaults_text.decode())
    leaves = [p for p in _leaves(tree) if p[-1] != "dask_address"]
    if kind == "field_value":
        path = rng.choice(leaves)
        value = _wrong_value(_get(tree, path), rng)
        return f"{'.'.join(path)} = {_toml_value(value)}", _single(path, value)
    if kind == "unknown_key":
        path = rng.choice(leaves)
        section = ".".join(path[:-1])
        key = rng.choice(("frobnicate", path[-1] + "_mm", path[-1].upper(), "fov_deg"))
        return f"unknown key {section}.{key}", (f"[{section}]\n" if section else "").encode() + f"{key} = 1\n".encode()
    if kind == "syntax":
        text = defaults_text
        how = rng.choice(("cut", "flip", "duplicate key", "unclosed table"))
        if how == "cut":
            return how, text[:rng.randrange(1, len(text))]
        if how == "flip":
            return how, mutate_bit_flip(text, rng, "toml")[1]
        if how == "duplicate key":
            return how, b"seed = 1\nseed = 2\n"
        return how, b"[camera\nfov_h_deg = 60\n"
    if kind == "non_utf8":
        junk = rng.choice(NON_UTF8)
        at = rng.randrange(len(defaults_text))
        return f"{junk!r} at byte {at}", defaults_text[:at] + junk + defaults_text[at:]
    new = copy.deepcopy(tree)  # "combination": plausible values, several at once
    numeric = [p for p in leaves if isinstance(_get(tree, p), (int, float)) and not isinstance(_get(tree, p), bool)]
    changed = []
    for path in rng.sample(numeric, k=min(3, len(numeric))):
        v = _get(tree, path)
        nv = type(v)(v * rng.choice((0.5, 0.9, 1.1, 2.0))) if v else type(v)(1)
        _set(new, path, nv)
        changed.append(f"{'.'.join(path)}={nv}")
    return ", ".join(changed), dump_tree(new).encode()


def _get(tree: dict, path: tuple):
    for k in path:
        tree = tree[k]
    return tree


def _single(path: tuple, value) -> bytes:
    section = ".".join(path[:-1])
    return ((f"[{section}]\n" if section else "") + f"{path[-1]} = {_toml_value(value)}\n").encode()


# ---------------------------------------------------------------------------------------- the campaign


def build_cases(*, seed: int = 0, variants: int = 6, formats: tuple[str, ...] | None = None) -> list[Case]:
    """Every case of a campaign: ``variants`` seeded cases of each mutation of each format, and of each config kind.

    Parameters
    ----------
    seed : int
        Same seed, same cases (byte for byte).
    variants : int
        Cases per (format, mutation); truncation cycles through `TRUNCATIONS`, so
        ``variants >= 8`` tries every length class of every format.
    formats : tuple of str, optional
        Subset of `MESH_FORMATS` and "toml" (default all).
    """
    base = base_files()
    formats = formats or (*MESH_FORMATS, "toml")
    cases: list[Case] = []
    for fmt in formats:
        kinds = CONFIG_KINDS if fmt == "toml" else tuple(MUTATIONS)
        for kind in kinds:
            for v in range(variants):
                rng = random.Random(f"{seed}:{fmt}:{kind}:{v}")
                name = f"{fmt}-{kind}-{v}"
                if fmt == "toml":
                    detail, text = generate_config(base["toml"], rng, kind)
                    cases.append(Case(name, fmt, kind, detail, base["stl_binary"], ".stl", config=text))
                    continue
                mutate = MUTATIONS[kind]
                kw = {"variant": v} if kind == "truncate" else {}
                detail, data = mutate(base[fmt], rng, fmt, **kw)
                cases.append(Case(name, fmt, kind, detail, data, MESH_FORMATS[fmt]))
    return cases


def _child(argv: list[str], stdout_path: Path, stderr_path: Path) -> None:
    """The forked child: ``flows.cli.main(argv)`` with its output in files; never returns."""
    code = 70
    try:
        fd_out = os.open(stdout_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        fd_err = os.open(stderr_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        os.dup2(fd_out, 1)
        os.dup2(fd_err, 2)
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))
        code = _run_cli_until_the_plan(argv)
    except BaseException:  # noqa: BLE001 (whatever escapes the command line is a defect: shown as such)
        import traceback

        traceback.print_exc()
        code = 71
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


class _PlanStarts(BaseException):
    """Raised where the command line would set up Prefect: the checks have passed."""


def _run_cli_until_the_plan(argv: list[str]) -> int:
    """``flows.cli.main(argv)``, stopped where the plan would start; then the part stage's reading.

    Returns the command line's exit status, or `ACCEPTED` when the checks passed and
    the part stage reads the file (its refusal there is status 3, printed as the CLI would).
    """
    import flows.cli as cli

    os.environ["PREFECT_API_URL"] = NO_SERVER_URL  # no server is started for the case
    seen: dict = {}
    real_preflight = cli.preflight

    def preflight(part, args):
        seen["config"] = real_preflight(part, args)
        seen["part"] = part
        return seen["config"]

    def stop(out_dir):
        raise _PlanStarts

    cli.preflight = preflight
    cli.configure_environment = stop
    try:
        return cli.main(argv)
    except _PlanStarts:
        pass
    from viewplan.errors import InputError
    from viewplan.geometry.mesh import load_part

    config = seen["config"]
    m = config.mesh
    try:
        load_part(seen["part"], units=m.units, repair=m.repair, max_edge_mm=config.resolved_max_edge_mm(),
                  step_linear_tol_mm=m.step_linear_tol_mm, step_angular_tol_deg=m.step_angular_tol_deg,
                  scan_distance_mm=config.camera.scan_distance_mm, implausible_size=m.implausible_size)
    except InputError as exc:
        print(f"refused by the part stage after the checks passed: {exc}", file=sys.stderr)
        return 3
    return ACCEPTED


def _run_forked(argv: list[str], work: Path, timeout_s: float) -> tuple[int | None, str, str, bool]:
    """(exit status or None, stdout, stderr, timed out) of a forked child."""
    out_p, err_p = work / "stdout.txt", work / "stderr.txt"
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:  # pragma: no cover (the child)
        _child(argv, out_p, err_p)
    deadline = time.monotonic() + timeout_s
    status = None
    while time.monotonic() < deadline:
        done, st = os.waitpid(pid, os.WNOHANG)
        if done:
            status = st
            break
        time.sleep(0.01)
    timed_out = status is None
    if timed_out:
        os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
    rc = os.waitstatus_to_exitcode(status)
    return rc, _read(out_p), _read(err_p), timed_out


CONSOLE = (
    "import os, sys\nsys.path.insert(0, {root!r})\nfrom bench.fuzz import _run_cli_until_the_plan\n"
    "import resource\nresource.setrlimit(resource.RLIMIT_AS, ({lim}, {lim}))\n"
    "sys.exit(_run_cli_until_the_plan(sys.argv[1:]))\n"
)


def _run_spawned(argv: list[str], work: Path, timeout_s: float) -> tuple[int | None, str, str, bool]:
    """The same in a new interpreter (what the console script does, 2-4 s of imports more)."""
    code = CONSOLE.format(root=str(ROOT), lim=MEMORY_LIMIT_BYTES)
    try:
        proc = subprocess.run([sys.executable, "-c", code, *argv], cwd=work, capture_output=True, text=True,
                              timeout=timeout_s, errors="replace")
    except subprocess.TimeoutExpired as exc:
        return None, _text(exc.stdout), _text(exc.stderr), True
    return proc.returncode, proc.stdout, proc.stderr, False


def _text(x) -> str:
    return x.decode("utf-8", "replace") if isinstance(x, bytes) else (x or "")


def _read(p: Path) -> str:
    return p.read_bytes().decode("utf-8", "replace") if p.exists() else ""


def classify(rc: int | None, stdout: str, stderr: str, timed_out: bool, out_left: bool) -> tuple[str, str]:
    """(outcome, why) of one case from what the command line did."""
    if timed_out:
        return "defect", "hang (killed at the time bound)"
    if "Traceback" in stdout + stderr:
        return "defect", "traceback"
    if rc == ACCEPTED:
        return ("planned", "") if not out_left else ("defect", "output folder created before the plan")
    if rc == 2:
        lines = stderr.splitlines()
        if len(lines) != 1 or not lines[0].startswith("error: "):
            return "defect", f"refusal of {len(lines)} stderr lines"
        if stdout:
            return "defect", "refusal with output on stdout"
        if out_left:
            return "defect", "run folder left behind after a refusal"
        return "refused", ""
    if rc == 3:
        return "defect", "accepted by the checks, refused by the part stage"
    if rc == 1:
        return "defect", "internal error (exit 1)"
    return "defect", f"exit status {rc}"


def run_case(case: Case, work: Path, *, timeout_s: float = 60.0, spawn: bool = False) -> CaseResult:
    """Write the case's files into ``work``, run the command line on them, classify what it did."""
    work.mkdir(parents=True, exist_ok=True)
    part = work / f"part{case.suffix}"
    part.write_bytes(case.data)
    out = work / "runs"
    argv = ["plan", str(part), "--out", str(out), "--quiet"]
    if case.config is not None:
        (work / "plan.toml").write_bytes(case.config)
        argv += ["--config", str(work / "plan.toml")]
    t0 = time.perf_counter()
    rc, stdout, stderr, timed_out = (_run_spawned if spawn else _run_forked)(argv, work, timeout_s)
    seconds = time.perf_counter() - t0
    outcome, why = classify(rc, stdout, stderr, timed_out, out.exists())
    return CaseResult(case.name, case.fmt, case.mutation, case.detail, outcome, why, rc, stderr[-4000:], seconds)


def run_campaign(cases: list[Case], *, timeout_s: float = 60.0, spawn: bool = False,
                 progress: Callable[[CaseResult], None] | None = None) -> list[CaseResult]:
    """Run every case in its own temporary folder (removed afterwards); the results in case order."""
    import flows.cli  # noqa: F401 (imported once, before the forks)
    import viewplan.config  # noqa: F401
    import viewplan.geometry.mesh  # noqa: F401

    results = []
    with tempfile.TemporaryDirectory(prefix="viewplan-fuzz-") as tmp:
        for i, case in enumerate(cases):
            work = Path(tmp) / f"{i:05d}"
            result = run_case(case, work, timeout_s=timeout_s, spawn=spawn)
            shutil.rmtree(work, ignore_errors=True)
            results.append(result)
            if progress:
                progress(result)
    return results


def plan_accepted(cases: list[Case], results: list[CaseResult], n: int, *, timeout_s: float = 900.0) -> list[dict]:
    """Plan the first ``n`` accepted mutants for real (``viewplan plan`` in a new process); exit status of each."""
    done = []
    for case, res in zip(cases, results):
        if len(done) >= n:
            break
        if res.outcome != "planned":
            continue
        with tempfile.TemporaryDirectory(prefix="viewplan-fuzz-plan-") as tmp:
            part = Path(tmp) / f"part{case.suffix}"
            part.write_bytes(case.data)
            argv = [sys.executable, "-m", "flows.cli", "plan", str(part), "--out", str(Path(tmp) / "runs"), "--quiet"]
            if case.config is not None:
                (Path(tmp) / "plan.toml").write_bytes(case.config)
                argv += ["--config", str(Path(tmp) / "plan.toml")]
            env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
            t0 = time.perf_counter()
            proc = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout_s)
            done.append({"case": case.name, "returncode": proc.returncode, "seconds": time.perf_counter() - t0,
                         "stderr_tail": proc.stderr[-500:]})
    return done


def format_counts(results: list[CaseResult]) -> str:
    """The campaign's size and its counts per outcome, per format and in total, and every defect."""
    outcomes = ("planned", "refused", "defect")
    by_fmt: dict[str, Counter] = {}
    for r in results:
        by_fmt.setdefault(r.fmt, Counter())[r.outcome] += 1
    lines = [f"{'format':12s} {'cases':>6s} " + " ".join(f"{o:>8s}" for o in outcomes)]
    total = Counter()
    for fmt, c in by_fmt.items():
        total.update(c)
        lines.append(f"{fmt:12s} {sum(c.values()):6d} " + " ".join(f"{c[o]:8d}" for o in outcomes))
    lines.append(f"{'all':12s} {sum(total.values()):6d} " + " ".join(f"{total[o]:8d}" for o in outcomes))
    for r in results:
        if r.outcome == "defect":
            last = (r.stderr.strip().splitlines() or [""])[-1][:200]
            lines.append(f"  defect {r.name} ({r.detail}): {r.why}: {last}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------- the settings campaign


def classify_setting(case, rc: int | None, stdout: str, stderr: str, timed_out: bool, out_left: bool,
                     *, plan: bool) -> tuple[str, str]:
    """(outcome, why) of one settings case: ``accepted``, ``refused`` (one line naming the setting) or ``defect``."""
    if timed_out:
        return "defect", "hang (killed at the time bound)"
    if "Traceback" in stdout + stderr or "internal error" in stderr:
        return "defect", "internal error"
    if rc == ACCEPTED or (rc == 0 and not plan):
        if stderr.strip():
            return "defect", "accepted with output on stderr"
        return ("accepted", "") if case.expect == "valid" else ("defect", "accepted a value the schema refuses")
    if rc != 2:
        return "defect", f"exit status {rc}"
    lines = stderr.splitlines()
    if len(lines) != 1 or not lines[0].startswith("error: ") or stdout:
        return "defect", f"refusal of {len(lines)} stderr lines" + (" with output on stdout" if stdout else "")
    if out_left:
        return "defect", "run folder left behind after a refusal"
    if not any(_names(lines[0], name) for name in case.settings):
        return "defect", "the refusal does not name the setting"
    return "refused", ""


def _names(line: str, setting: str) -> bool:
    """Whether a refusal names ``setting``: its dotted path, or the table it is in and its own key
    (a rule across a table's fields, ``robot.turntable: ... min_deg ...``)."""
    table, _, key = setting.rpartition(".")
    return setting in line or (bool(table) and f"{table}:" in line and key in line)


def run_setting_case(case, work: Path, part: Path, *, plan: bool, timeout_s: float = 60.0) -> CaseResult:
    """One settings case through ``viewplan config --check`` (or ``viewplan plan`` on ``part``), forked."""
    work.mkdir(parents=True, exist_ok=True)
    cfg = work / "plan.toml"
    cfg.write_bytes(case.text)
    out = work / "runs"
    argv = ["plan", str(part), "--config", str(cfg), "--out", str(out), "--quiet"] if plan else \
        ["config", "--check", str(cfg)]
    t0 = time.perf_counter()
    rc, stdout, stderr, timed_out = _run_forked(argv, work, timeout_s)
    outcome, why = classify_setting(case, rc, stdout, stderr, timed_out, out.exists(), plan=plan)
    return CaseResult(case.name, "plan" if plan else "check", case.kind, case.detail, outcome, why, rc,
                      stderr[-2000:], time.perf_counter() - t0, {"expect": case.expect,
                                                                   "states_range": "allowed:" in stderr or "must" in stderr})


def run_settings_campaign(cases, *, plan_slice: int, seed: int, timeout_s: float = 60.0) -> tuple[list, list]:
    """Every case through ``config --check``; a seeded slice of ``plan_slice`` refused-by-schema cases
    through ``plan`` (on the demo part).  Returns (check results, plan results)."""
    import flows.cli  # noqa: F401 (imported once, before the forks)
    from viewplan.demo import make_demo_part

    refused = [c for c in cases if c.expect == "refused"]
    sliced = random.Random(f"plan-slice:{seed}").sample(refused, k=min(plan_slice, len(refused)))
    check, planned = [], []
    with tempfile.TemporaryDirectory(prefix="viewplan-settings-") as tmp:
        part = Path(tmp) / "demo_part.stl"
        part.write_bytes(make_demo_part().export(file_type="stl"))
        for results, chosen, is_plan in ((check, cases, False), (planned, sliced, True)):
            for i, case in enumerate(chosen):
                work = Path(tmp) / f"{'plan' if is_plan else 'check'}-{i:05d}"
                results.append(run_setting_case(case, work, part, plan=is_plan, timeout_s=timeout_s))
                shutil.rmtree(work, ignore_errors=True)
    return check, planned


def format_setting_counts(check: list[CaseResult], planned: list[CaseResult]) -> str:
    """Per kind: cases, accepted, refused (and how many refusals state the allowed range), defects; then the plan slice."""
    lines = [f"{'kind':14s} {'cases':>6s} {'accepted':>9s} {'refused':>8s} {'w/ range':>9s} {'defect':>7s}"]
    rows: dict[str, Counter] = {}
    for r in check:
        c = rows.setdefault(r.mutation, Counter())
        c[r.outcome] += 1
        c["range"] += r.outcome == "refused" and r.extra.get("states_range", False)
    total = Counter()
    for kind, c in [*rows.items(), ("all", None)]:
        c = total if c is None else c
        if kind != "all":
            total.update(c)
        n = c["accepted"] + c["refused"] + c["defect"]
        lines.append(f"{kind:14s} {n:6d} {c['accepted']:9d} {c['refused']:8d} {c['range']:9d} {c['defect']:7d}")
    p = Counter(r.outcome for r in planned)
    lines.append(f"viewplan plan (seeded slice of refused cases): {len(planned)} cases, {p['refused']} refused in one "
                 f"line with no run folder, {p['defect']} defects")
    for r in [*check, *planned]:
        if r.outcome == "defect":
            last = (r.stderr.strip().splitlines() or [""])[-1][:200]
            lines.append(f"  defect {r.fmt} {r.name} ({r.detail}): {r.why}: {last}")
    return "\n".join(lines)


def _settings_main(args) -> int:
    """The settings campaign of ``main``: build, run, print the counts; 1 if any defect."""
    from bench.settings_cases import build_setting_cases, leaves

    t0 = time.perf_counter()
    cases = build_setting_cases(seed=args.seed, combinations=args.combinations)
    if args.settings_sample:
        cases = random.Random(f"sample:{args.seed}").sample(cases, k=min(args.settings_sample, len(cases)))
    check, planned = run_settings_campaign(cases, plan_slice=args.plan_slice, seed=args.seed, timeout_s=args.timeout)
    print(f"== Settings campaign: {len(cases)} cases from the configuration's model ({len(leaves())} settings), "
          f"seed {args.seed}, {time.perf_counter() - t0:.1f} s ==")
    print(format_setting_counts(check, planned))
    if args.json:
        Path(args.json).write_text(json.dumps({"check": [r.__dict__ for r in check],
                                               "plan": [r.__dict__ for r in planned]}, indent=1))
    return 1 if any(r.outcome == "defect" for r in [*check, *planned]) else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.fuzz", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variants", type=int, default=8, help="cases per format and mutation (8: every truncation class)")
    ap.add_argument("--only", default=None, help="comma-separated formats: " + ", ".join([*MESH_FORMATS, "toml"]))
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds a case may take before it counts as a hang")
    ap.add_argument("--spawn", action="store_true", help="a new interpreter per case instead of a fork")
    ap.add_argument("--plan-accepted", type=int, default=0, dest="plan_accepted",
                    help="plan this many accepted mutants for real (a Prefect server each)")
    ap.add_argument("--json", help="write every case's result to this file")
    ap.add_argument("--verbose", action="store_true", help="one line per case")
    ap.add_argument("--settings", choices=("with", "only", "skip"), default="with",
                    help="the settings campaign (every field of the configuration's model): with the files' (default), "
                         "alone, or not at all")
    ap.add_argument("--settings-sample", type=int, default=0, dest="settings_sample",
                    help="run a seeded sample of this many settings cases (0: all)")
    ap.add_argument("--combinations", type=int, default=40, help="seeded combinations of settings cases")
    ap.add_argument("--plan-slice", type=int, default=24, dest="plan_slice",
                    help="refused settings cases also run through viewplan plan (seeded)")
    args = ap.parse_args(argv)
    if args.settings == "only":
        return _settings_main(args)
    formats = tuple(args.only.split(",")) if args.only else None
    t0 = time.perf_counter()
    cases = build_cases(seed=args.seed, variants=args.variants, formats=formats)
    show = (lambda r: print(f"{r.outcome:8s} {r.seconds:6.2f} s {r.name} ({r.detail})", flush=True)) if args.verbose else None
    results = run_campaign(cases, timeout_s=args.timeout, spawn=args.spawn, progress=show)
    print(f"== Fuzz campaign: {len(cases)} cases, seed {args.seed}, "
          f"{time.perf_counter() - t0:.1f} s ==")
    print(format_counts(results))
    planned = plan_accepted(cases, results, args.plan_accepted) if args.plan_accepted else []
    for p in planned:
        print(f"  planned for real: {p['case']}: exit {p['returncode']} in {p['seconds']:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps({"results": [r.__dict__ for r in results], "planned": planned},
                                              indent=1))
    defects = sum(r.outcome == "defect" for r in results) + sum(p["returncode"] != 0 for p in planned)
    if args.settings == "with":
        defects += _settings_main(argparse.Namespace(**{**vars(args), "json": None}))
    return 1 if defects else 0


if __name__ == "__main__":
    raise SystemExit(main())
