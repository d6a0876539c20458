"""Settings at the console: a misspelled key names the nearest valid one, ``config --check``
ends with one line saying a good file is valid, and ``"none"`` spells None in TOML."""

from __future__ import annotations

import pytest

from viewplan.config import ConfigError, changed_settings, dump_toml, load_config


@pytest.mark.parametrize(
    "text, wrong, nearest",
    [
        ("[camera]\nscan_distanse_mm = 300\n", "camera.scan_distanse_mm", "scan_distance_mm"),
        ("[robot]\nmodel = 'ur5e'\ntabel_z_mm = 3\n", "robot.tabel_z_mm", "table_z_mm"),
        ("[selection.annealing]\niteration = 10\n", "selection.annealing.iteration", "iterations"),
        ("[camra]\nfov_v_deg = 10\n", "camra", "camera"),
    ],
)
def test_a_misspelled_key_names_the_nearest_valid_key(tmp_path, capsys, text, wrong, nearest):
    from flows.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    assert main(["config", "--check", str(cfg)]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert f"{wrong}: unknown key; did you mean `{nearest}`?" in line, line


def test_a_key_like_no_other_is_named_without_a_guess(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[camera]\nxyzzy = 1\n")
    with pytest.raises(ConfigError) as err:
        load_config(cfg)
    assert "camera.xyzzy: unknown key (not a setting of this section)" in str(err.value)
    assert "did you mean" not in str(err.value)


def test_config_check_of_a_valid_file_ends_with_one_line_saying_so(tmp_path, capsys):
    from flows.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text("[selection.annealing]\nn0 = 50\n[camera]\nscan_distance_mm = 21.0\n")
    assert main(["config", "--check", str(cfg)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out == ["camera.scan_distance_mm = 21.0", "selection.annealing.n0 = 50",
                   f"{cfg}: a valid configuration (2 settings differ from the defaults)"]


def test_config_check_resolved_prints_every_setting_then_the_line(tmp_path, capsys):
    from flows.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text("[selection.annealing]\nn0 = 50\n")
    assert main(["config", "--check", str(cfg), "--resolved"]) == 0
    out = capsys.readouterr().out
    assert "\nn0 = 50  # " in out
    assert out.splitlines()[-1] == f"{cfg}: a valid configuration (1 setting differs from the defaults)"


def test_none_is_written_as_none_and_read_back(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[robot]\nmodel = "ur5e"\ntable_z_mm = "none"\n[selection.exact]\nnode_limit = "None"\n')
    config = load_config(cfg)
    assert config.robot.table_z_mm is None and config.selection.exact.node_limit is None
    assert config.robot.model == "ur5e"  # a text setting keeps the word
    again = tmp_path / "again.toml"
    again.write_text(dump_toml(config))
    assert load_config(again) == config
    assert ("robot.table_z_mm", '"none"') in changed_settings(config)


def test_none_is_no_number_where_none_is_not_allowed(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[camera]\nscan_distance_mm = "none"\n')
    with pytest.raises(ConfigError, match="camera.scan_distance_mm"):
        load_config(cfg)


def test_the_console_is_the_plans_own_lines_unless_verbose_or_asked_for():
    from flows.runtime import CONSOLE_LEVEL_ENV, console_level

    assert console_level(quiet=False, verbose=False, environ={}) == "WARNING"
    assert console_level(quiet=False, verbose=True, environ={}) == "INFO"
    assert console_level(quiet=True, verbose=False, environ={"PREFECT_LOGGING_LEVEL": "INFO"}) == "WARNING"
    assert console_level(quiet=False, verbose=False, environ={"PREFECT_LOGGING_LEVEL": "INFO"}) is None
    assert console_level(quiet=False, verbose=False, environ={CONSOLE_LEVEL_ENV: "DEBUG"}) is None


def test_no_link_to_a_server_that_stops_with_the_plan():
    import logging

    from flows.runtime import DeadLinkFilter

    dead = DeadLinkFilter("http://127.0.0.1:51259/api")
    record = logging.LogRecord("prefect.flow_runs", logging.INFO, "", 0,
                               "View at http://127.0.0.1:51259/runs/flow-run/b6e5", None, None)
    assert not dead.filter(record)
    record.msg = "Beginning flow run"
    assert dead.filter(record)


def test_serve_suggests_a_command_that_works_from_any_shell():
    import shlex
    import sys
    from pathlib import Path

    from flows.serve import run_now_command

    words = shlex.split(run_now_command("http://127.0.0.1:4321/api"))
    assert words[0] == "PREFECT_API_URL=http://127.0.0.1:4321/api"
    assert Path(words[1]).is_absolute() and Path(words[1]).parent == Path(sys.executable).parent
    assert words[-3:] == ["deployment", "run", "inbox/inbox"]
