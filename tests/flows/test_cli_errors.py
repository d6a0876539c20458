"""Refusals through the real command line.

Every user error: exit status 2, one line on stderr naming the problem and the
remedy, no traceback anywhere, no run folder; what needs no planning is refused
before Prefect is even imported.  An internal error: exit status 1 and one line
naming the log file that holds its traceback.  Every configuration error is
refused by ``viewplan config --check`` with the field named.

The command runs in a new process exactly as the ``viewplan`` console script
runs it (``sys.exit(flows.cli.main())``); the wrapper only records, at exit,
whether Prefect was imported, in a file outside the output folder.  Internal
errors are injected by monkeypatching in that process (``python -c``), never
through an environment variable the code would have to read.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

ROOT = Path(__file__).resolve().parents[2]

#: the console script's body, plus a record of whether Prefect was imported (argv[1]: where to write it)
CONSOLE = """
import atexit, json, sys
marker = sys.argv.pop(1)
atexit.register(lambda: open(marker, "w").write(json.dumps({"prefect": "prefect" in sys.modules})))
{patch}
from flows.cli import main
sys.exit(main())
"""

#: the preflight's mesh loader fails on a bug of its own (not on the input)
PATCH_PREFLIGHT_BUG = """
import viewplan.geometry.mesh
def broken(*args, **kwargs):
    raise ValueError("injected bug: distance must be finite")
viewplan.geometry.mesh.load_part = broken
"""

#: the part stage fails on a bug of its own, inside the Prefect flow
PATCH_TASK_BUG = """
import flows.cli as cli
_configure = cli.configure_environment
def configure_then_break(out_dir):
    _configure(out_dir)
    import tasks.part
    def broken(*args, **kwargs):
        raise ValueError("injected bug: distance must be finite")
    tasks.part.load_part = broken
cli.configure_environment = configure_then_break
"""

#: the command line's own checks are skipped, so that the part stage meets the bad input inside Prefect
PATCH_NO_PREFLIGHT = """
import flows.cli as cli
cli.preflight = lambda part, args: cli._load_config(args)
"""


def run_viewplan(args: list[str], tmp_path: Path, *, patch: str = "",
                 api_url: str | None = None, timeout_s: float = 600) -> tuple[subprocess.CompletedProcess, dict, float]:
    """``viewplan ARGS`` in a new process with Prefect's state under ``tmp_path/prefect``; (result, marker, seconds).

    Without ``api_url`` a plan starts its own Prefect server, as a user's first plan does; with it,
    it talks to that server (the session's: no server start of its own).
    """
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(
        PREFECT_HOME=str(tmp_path / "prefect" / "home"),
        PREFECT_LOCAL_STORAGE_PATH=str(tmp_path / "prefect" / "results"),
        PREFECT_SERVER_ANALYTICS_ENABLED="false",
        PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS="180",
    )
    if api_url:
        env["PREFECT_API_URL"] = api_url
    marker = tmp_path / "marker.json"
    marker.unlink(missing_ok=True)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", CONSOLE.replace("{patch}", patch), str(marker), *args],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout_s,
    )
    seconds = time.perf_counter() - t0
    return proc, json.loads(marker.read_text()) if marker.exists() else {}, seconds


def sphere(radius: float = 30.0) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=2, radius=radius)


def _obj_text(vertices: np.ndarray, faces: np.ndarray) -> str:
    return "".join(f"v {a} {b} {c}\n" for a, b, c in vertices) + "".join(f"f {a+1} {b+1} {c+1}\n" for a, b, c in faces)


def ok_part(tmp_path: Path) -> Path:
    """A closed 60 mm sphere, a part viewplan plans."""
    path = tmp_path / "ok.stl"
    sphere().export(path)
    return path


def make_case(kind: str, tmp_path: Path) -> tuple[list[str], str]:
    """The command-line arguments of one bad input and a phrase its refusal must contain."""
    ok = ok_part(tmp_path)
    binary = sphere().export(file_type="stl")
    if kind == "missing":
        return [str(tmp_path / "nope.stl")], "not found"
    if kind == "directory":
        (tmp_path / "folder.stl").mkdir()
        return [str(tmp_path / "folder.stl")], "directory"
    if kind == "unreadable":
        # root reads a file whatever its mode; a read that fails is a file the kernel refuses to read
        if not Path("/proc/self/mem").exists():
            pytest.skip("needs Linux's /proc/self/mem (a file whose first read fails)")
        (tmp_path / "locked.stl").symlink_to("/proc/self/mem")
        return [str(tmp_path / "locked.stl")], "cannot be read"
    if kind == "empty":
        (tmp_path / "empty.stl").write_bytes(b"")
        return [str(tmp_path / "empty.stl")], "empty"
    if kind == "unknown_format":
        (tmp_path / "part.xyz").write_text("1 2 3\n")
        return [str(tmp_path / "part.xyz")], "unsupported part format"
    if kind == "corrupt":
        (tmp_path / "corrupt.ply").write_bytes(b"\x00\x01not a ply at all" * 20)
        return [str(tmp_path / "corrupt.ply")], "corrupt"
    if kind == "truncated_stl":
        (tmp_path / "cut.stl").write_bytes(binary[: len(binary) // 2])
        return [str(tmp_path / "cut.stl")], "truncated binary STL"
    if kind == "truncated_ascii_stl":
        text = sphere().export(file_type="stl_ascii")
        (tmp_path / "cut.stl").write_text(text[: len(text) // 2])
        return [str(tmp_path / "cut.stl")], "corrupt"
    if kind == "point_cloud":
        (tmp_path / "cloud.ply").write_bytes(trimesh.PointCloud(sphere().vertices).export(file_type="ply"))
        return [str(tmp_path / "cloud.ply")], "point cloud"
    if kind == "nan":
        v = sphere().vertices.copy()
        v[3] = np.nan
        (tmp_path / "nan.obj").write_text(_obj_text(v, sphere().faces))
        return [str(tmp_path / "nan.obj")], "NaN or infinite"
    if kind == "inf":
        v = sphere().vertices.copy()
        v[5, 1] = np.inf
        (tmp_path / "inf.obj").write_text(_obj_text(v, sphere().faces))
        return [str(tmp_path / "inf.obj")], "NaN or infinite"
    if kind == "open":
        m = sphere()
        m.update_faces(np.arange(len(m.faces)) != 0)
        m.export(tmp_path / "open.stl")
        return [str(tmp_path / "open.stl")], "--repair"
    if kind == "units_small":
        sphere(0.03).export(tmp_path / "metres.stl")
        return [str(tmp_path / "metres.stl")], "--units m"
    if kind == "units_large":
        return [str(ok), "--units", "m"], "implausibly large"
    if kind == "bad_config":
        (tmp_path / "bad.toml").write_text("[camera]\nfov_h_deg = 181\n")
        return [str(ok), "--config", str(tmp_path / "bad.toml")], "camera.fov_h_deg"
    if kind == "missing_config":
        return [str(ok), "--config", str(tmp_path / "none.toml")], "configuration file not found"
    if kind == "broken_toml":
        (tmp_path / "broken.toml").write_text("[camera\n")
        return [str(ok), "--config", str(tmp_path / "broken.toml")], "not valid TOML"
    if kind == "impossible_combination":
        (tmp_path / "combo.toml").write_text("[grid]\nclearance_mm = 20.0\n")
        return [str(ok), "--config", str(tmp_path / "combo.toml")], "grid.clearance_mm"
    raise AssertionError(kind)


#: the user errors, each through the command line in a new process
USER_ERRORS = [
    "missing", "unreadable", "empty", "unknown_format", "corrupt", "truncated_stl", "nan", "inf", "open",
    "units_small", "bad_config", "impossible_combination",
]

#: more of them, through `main` in this process (a new process each would cost a second or two)
MORE_USER_ERRORS = [
    "directory", "truncated_ascii_stl", "point_cloud", "units_large", "missing_config", "broken_toml",
]


def assert_refused(proc: subprocess.CompletedProcess, phrase: str) -> str:
    """Exit 2, exactly one line on stderr naming the problem, nothing on stdout, no traceback."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ") and phrase.lower() in lines[0].lower(), lines[0]
    assert "Traceback" not in proc.stdout + proc.stderr
    assert proc.stdout == ""
    return lines[0]


#: the remedy some refusals must name
REMEDIES = {
    "missing": "check the path", "truncated_stl": "export the part again", "nan": "fix them",
    "open": "pass --repair", "units_small": "--units m", "bad_config": "viewplan config --defaults",
}


@pytest.mark.parametrize("kind", USER_ERRORS)
def test_each_user_error_is_one_line_exit_2_before_prefect(tmp_path, kind):
    args, phrase = make_case(kind, tmp_path)
    out = tmp_path / "runs"
    proc, marker, seconds = run_viewplan(["plan", *args, "--out", str(out)], tmp_path)
    line = assert_refused(proc, phrase)
    assert REMEDIES.get(kind, "") in line
    assert not out.exists(), "a refusal leaves no run folder (and no Prefect state) behind"
    assert marker == {"prefect": False}, "refused before Prefect was imported, so before any server"
    assert not (tmp_path / "prefect").exists()


@pytest.mark.parametrize("kind", MORE_USER_ERRORS)
def test_more_user_errors_are_one_line_exit_2(tmp_path, capsys, kind):
    from flows.cli import main

    args, phrase = make_case(kind, tmp_path)
    out = tmp_path / "runs"
    assert main(["plan", *args, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    (line,) = captured.err.splitlines()
    assert line.startswith("error: ") and phrase.lower() in line.lower(), line
    assert captured.out == "" and not out.exists()


def test_a_bad_option_is_one_line_exit_2(capsys):
    from flows.cli import main

    with pytest.raises(SystemExit) as info:
        main(["plan", "part.stl", "--units", "ft"])
    assert info.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("error: argument --units") and "viewplan plan --help" in line


def test_compare_refuses_the_same_way(tmp_path):
    args, phrase = make_case("open", tmp_path)
    proc, marker, _ = run_viewplan(["compare", *args, "--out", str(tmp_path / "runs")], tmp_path)
    assert_refused(proc, phrase)
    assert marker == {"prefect": False} and not (tmp_path / "runs").exists()


def test_a_size_the_user_confirms_is_planned_with_a_warning(tmp_path):
    from viewplan.geometry.mesh import load_part

    sphere(0.03).export(tmp_path / "tiny.stl")
    with pytest.raises(Exception, match="implausible_size"):
        load_part(tmp_path / "tiny.stl", implausible_size="refuse")
    part = load_part(tmp_path / "tiny.stl", implausible_size="warn")
    assert any("--units m" in w for w in part.report["warnings"])


def test_an_internal_error_exits_1_and_names_its_log_file(tmp_path):
    """A ValueError that is not an input error (a bug) is not reported as bad input."""
    out = tmp_path / "runs"
    proc, marker, _ = run_viewplan(["plan", str(ok_part(tmp_path)), "--out", str(out)], tmp_path,
                                   patch=PATCH_PREFLIGHT_BUG)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stdout + proc.stderr, proc.stderr
    assert lines[0].startswith("internal error") and "injected bug" in lines[0]
    log = Path(lines[0].rsplit(" ", 1)[1])
    assert log.is_file() and log.is_relative_to(out / ".viewplan" / "logs")
    text = log.read_text()
    assert "Traceback (most recent call last)" in text and "injected bug" in text and "broken" in text
    assert marker == {"prefect": False}
    assert [p for p in out.iterdir() if not p.name.startswith(".")] == []


# ---------------------------------------------------------------------------------------- configuration errors


@pytest.mark.parametrize(
    "text, field",
    [
        ("[camera]\nscan_distance_mm = 30.0\n", "camera.scan_distance_mm"),
        ("[camera]\nscan_distance_mm = 15.0\n", "camera.scan_distance_mm"),
        ("[camera]\nfov_v_deg = nan\n", "camera.fov_v_deg"),
        ("[tour]\nq = inf\n", "tour.q"),
        ("[camera]\ndov_min_mm = 20.0\ndov_max_mm = 20.0\nscan_distance_mm = 20.0\n", "camera.dov_min_mm"),
        ("[grid]\nclearance_mm = 20.0\n", "grid.clearance_mm"),
        ('[selection]\nbest_of = ["greedy", "exact", "exact"]\n', "selection.best_of"),
        ("[selection.annealing]\ntrace_point = 10\n", "selection.annealing.trace_point"),
    ],
)
def test_config_check_names_the_field(tmp_path, capsys, text, field):
    """In this process (each case through a new one would cost a second): `main` is the console script."""
    from flows.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    assert main(["config", "--check", str(cfg)]) == 2
    captured = capsys.readouterr()
    (line,) = captured.err.splitlines()
    assert line.startswith("error: invalid configuration") and field in line, line
    assert captured.out == ""


def test_config_check_refuses_in_a_new_process_too(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[camera]\nscan_distance_mm = 30.0\n")
    proc, marker, _ = run_viewplan(["config", "--check", str(cfg)], tmp_path)
    assert "camera.scan_distance_mm" in assert_refused(proc, "invalid configuration")
    assert marker == {"prefect": False}


def test_config_check_resolved_prints_a_good_file_resolved(tmp_path, capsys):
    from flows.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text("[selection.annealing]\nn0 = 50\n")
    assert main(["config", "--check", str(cfg), "--resolved"]) == 0
    assert "\nn0 = 50  # " in capsys.readouterr().out


def test_defaults_show_every_field_with_its_unit(capsys):
    from flows.cli import main

    assert main(["config", "--defaults"]) == 0
    out = capsys.readouterr().out
    assert "scan_distance_mm = 20.0  # offset of the camera from its seed face along the normal (mm)" in out
    assert "iterations = 1000000  # iterations of each trial (count)" in out
    fields = [x for x in out.splitlines() if " = " in x]
    assert fields and all("  # " in x for x in fields)


def test_help_says_what_the_tool_does_and_where_the_benchmark_is_documented(capsys):
    from flows.cli import main

    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "Plan camera viewpoints for automated visual inspection" in text
    assert "top floor" not in text
    with pytest.raises(SystemExit):
        main(["bench", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "Benchmark section of README.md" in text and "bench/README" not in text
    readme = (ROOT / "README.md").read_text()
    assert "\n## Benchmark\n" in readme


# ---------------------------------------------------------------------------------------- inside Prefect


def _failure_record(exc: Exception):
    import logging

    try:
        raise exc
    except Exception:
        return logging.LogRecord("prefect.task_runs", logging.ERROR, __file__, 1,
                                 "Task run failed with exception: %r", (exc,), sys.exc_info())


def test_the_log_filter_drops_the_traceback_of_input_errors_only():
    import logging

    from flows.log_filter import InputErrorFilter, MessageOnlyFormatter
    from viewplan.errors import PartError

    plain = logging.Formatter()
    record = _failure_record(PartError("mesh is not closed"))
    assert InputErrorFilter().filter(record)
    assert plain.format(record) == "Task run failed with exception: PartError('mesh is not closed')"
    record = _failure_record(ValueError("a bug"))
    assert InputErrorFilter().filter(record)
    assert "Traceback" in plain.format(record)
    # the command line's console: no traceback, but the record keeps it for the other handlers (the UI's)
    record = _failure_record(ValueError("a bug"))
    assert MessageOnlyFormatter(plain).format(record) == "Task run failed with exception: ValueError('a bug')"
    assert record.exc_info is not None and "Traceback" in plain.format(record)



@pytest.mark.slow
def test_bad_input_met_inside_a_task_is_one_line_in_prefects_logs(tmp_path, prefect_server):
    """With the command line's checks skipped, the part stage itself refuses the open mesh.

    Against the session's server (the plan's own server is started by the internal error's test below)."""
    args, _ = make_case("open", tmp_path)
    out = tmp_path / "runs"
    proc, marker, _ = run_viewplan(["plan", *args, "--out", str(out)], tmp_path, patch=PATCH_NO_PREFLIGHT,
                                   api_url=prefect_server)
    assert marker == {"prefect": True}
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "Traceback" not in proc.stdout + proc.stderr, proc.stderr
    assert "Task run failed with exception: PartError('mesh is not closed" in proc.stderr
    assert [x for x in proc.stderr.splitlines() if x.startswith("error: ")] == [
        "error: mesh is not closed: 1 holes, 3 boundary edges; pass --repair to fill them"
    ]
    assert [p for p in out.iterdir() if not p.name.startswith(".")] == []


@pytest.mark.slow
def test_an_internal_error_inside_a_task_exits_1_and_names_its_log_file(tmp_path):
    """Through the plan's own Prefect server (no PREFECT_API_URL), as a user's first plan runs."""
    out = tmp_path / "runs"
    proc, _, _ = run_viewplan(["plan", str(ok_part(tmp_path)), "--out", str(out)], tmp_path, patch=PATCH_TASK_BUG)
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "Traceback" not in proc.stdout + proc.stderr, proc.stderr
    (line,) = [x for x in proc.stderr.splitlines() if x.startswith("internal error")]
    log = Path(line.rsplit(" ", 1)[1])
    assert "ValueError: injected bug" in line and log.is_file()
    assert "injected bug" in log.read_text() and "Traceback" in log.read_text()


#: a process the command line did not set up itself (as a run `viewplan serve` starts): only the environment
CHILD_FLOW = """
import sys
from flows.cli import configure_environment
configure_environment(sys.argv[1])
from prefect import flow, task
from viewplan.errors import PartError

@task
def load():
    raise PartError("mesh is not closed: 1 holes, 3 boundary edges; pass --repair to fill them")

@flow
def plan():
    load()

try:
    plan()
except PartError:
    sys.exit(2)
"""


@pytest.mark.slow
def test_a_process_started_with_the_environment_logs_bad_input_as_one_line(tmp_path, prefect_server):
    """The logging configuration `configure_environment` names filters Prefect's logs in any process
    (here one that talks to the session's server, as a run `viewplan serve` starts does)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env["PREFECT_API_URL"] = prefect_server
    proc = subprocess.run([sys.executable, "-c", CHILD_FLOW, str(tmp_path / "runs")], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "Task run failed with exception: PartError('mesh is not closed" in proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr, proc.stderr
    assert (tmp_path / "runs" / ".viewplan" / "logging.yml").is_file()
