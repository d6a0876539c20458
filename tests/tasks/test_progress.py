"""Progress lines of long stages (tasks.progress), outside any Prefect run."""

from __future__ import annotations

import io

from tasks.progress import QUIET_ENV, Progress, format_line


def test_line_says_what_how_far_and_how_long_is_left():
    line = format_line("distance rows", 3, 12, 6.0, "chunks")
    assert line.startswith("distance rows") and "3/12 chunks" in line and "25.0 %" in line
    assert "ETA 18.0 s" in line  # 6 s for a quarter: 18 s for the rest
    assert format_line("masks", 12, 12, 6.0).endswith("done")
    assert "ETA ?" in format_line("masks", 0, 12, 1.0)


def test_one_final_line_and_throttled_updates_off_a_terminal(monkeypatch):
    monkeypatch.delenv(QUIET_ENV, raising=False)
    out = io.StringIO()
    with Progress("tour iterations", 1000, unit="iterations", stream=out, log_interval_s=3600) as bar:
        for i in range(1000):
            bar.on_iteration(i, {"best_length": 1.0})
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and "1/1,000" in lines[0] and lines[-1].endswith("done")


def test_a_solver_that_stops_early_still_closes_its_line(monkeypatch):
    monkeypatch.delenv(QUIET_ENV, raising=False)
    out = io.StringIO()
    with Progress("annealing trials", 12, unit="trials", stream=out, log_interval_s=3600) as bar:
        for i in range(5):
            bar.on_iteration(i)
    assert out.getvalue().splitlines()[-1].endswith("done  stopped early")


def test_quiet_silences_the_lines(monkeypatch):
    monkeypatch.setenv(QUIET_ENV, "1")
    out = io.StringIO()
    with Progress("visibility chunks", 4, stream=out) as bar:
        bar.update(4)
    assert out.getvalue() == ""
