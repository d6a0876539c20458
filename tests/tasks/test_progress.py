"""Progress lines of long stages (tasks.progress), outside any Prefect run."""

from __future__ import annotations

import io
import math
import time

import numpy as np

from tasks.progress import QUIET_ENV, Progress, estimate_eta_s, format_line, read_records
from viewplan.selection.localsearch import projected_steps


def test_line_says_what_how_far_and_how_long_is_left():
    line = format_line("distance rows", 3, 12, 6.0, "chunks", eta_s=18.0)
    assert line.startswith("distance rows") and "3/12 chunks" in line and "25.0 %" in line
    assert "ETA 18.0 s" in line
    assert format_line("masks", 12, 12, 6.0).endswith("done")
    assert "ETA ?" in format_line("masks", 0, 12, 1.0)
    # a stage with nothing of its unit to do says so, not "0/0 ... 100.0 %"
    assert format_line("exact cover", 0, 0, 0.1, "steps").split() == ["exact", "cover", "no", "steps", "needed",
                                                                      "0.1", "s", "elapsed", "done"]


def test_eta_leaves_out_the_stages_start():
    # 10 s of start (inputs, a compile), then one unit a second: the mean rate would say 90 s left at 10/100
    updates = [(10.0 + k, float(k)) for k in range(1, 101)]
    reference = updates[0]
    for t, done in updates[9:99]:
        eta = estimate_eta_s(reference, t, done, 100)
        assert math.isclose(eta, 100 - done), (t, done, eta)
    mean_rate_eta = updates[9][0] * (100 - 10) / 10
    assert mean_rate_eta > 1.9 * estimate_eta_s(reference, *updates[9], 100)


def test_eta_is_unknown_rather_than_wrong():
    assert math.isnan(estimate_eta_s(None, 5.0, 0, 100))  # nothing done yet
    assert math.isnan(estimate_eta_s((5.0, 1.0), 5.0, 1, 100))  # one point: no rate yet
    assert math.isnan(estimate_eta_s((5.0, 1.0), 9.0, 1, 100))  # no work since it
    assert estimate_eta_s((5.0, 1.0), 9.0, 100, 100) == 0.0


def test_projected_end_of_a_stalling_search_is_within_2x():
    # the search ends `stall` steps after its last improvement, or at its budget: wherever its last
    # improvement falls, the projection is within 2x of the true end from its first step on
    steps, stall, work = 200_000, 50_000, 10**12
    for last_improvement in (0, 1_000, 58_074, 120_000, 150_000, 199_999):
        end = min(steps, last_improvement + stall)
        for done in range(1, end, max(1, end // 50)):
            best = min(last_improvement, done)
            p = projected_steps(done, best, done * 1000, steps=steps, stall=stall, work=work)
            assert done <= p <= steps and 0.5 <= p / end <= 2.0, (last_improvement, done, p, end)


def test_projected_end_follows_the_work_budget():
    # a work rate that spends the budget by step 10,000 ends the search there, whatever the step budget
    p = projected_steps(1_000, 0, 10**6, steps=200_000, stall=None, work=10**7)
    assert p == 10_000


def test_records_keep_time_done_total_and_eta(tmp_path, monkeypatch):
    monkeypatch.setenv(QUIET_ENV, "1")
    with Progress("exact cover", 100, unit="steps", run_dir=str(tmp_path)) as bar:
        bar.update(10)
        time.sleep(0.02)
        bar.update(20, total=80)  # a projected total may change
    recs = read_records(tmp_path)
    assert [r["done"] for r in recs] == [0, 10, 20]  # the start, the first counted update, the end
    assert recs[0]["eta_s"] is None and recs[1]["eta_s"] is None  # no rate yet
    assert recs[-1]["final"] and recs[-1]["total"] == 80 and recs[-1]["eta_s"] is not None
    assert len({r["id"] for r in recs}) == 1 and all(r["t_s"] >= 0 for r in recs)


def test_polling_reports_a_running_kernels_counter(monkeypatch):
    monkeypatch.setenv(QUIET_ENV, "1")
    counter = np.full(1, 100, dtype=np.int64)  # a value before the first poll: none can see 0
    seen = []
    with Progress("search", 1000, unit="steps") as bar:
        orig = bar.update
        bar.update = lambda done, **kw: (seen.append(done), orig(done, **kw))[-1]
        with bar.polling(lambda: (int(counter[0]), None), interval_s=0.01):
            for k in range(1, 6):
                counter[0] = 100 * k
                time.sleep(0.05)
        assert not bar._closed  # a poll never ends the stage's line
    assert seen and set(seen) <= {100, 200, 300, 400, 500}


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


def test_a_unit_partly_done_counts_in_the_rate_and_shows_whole(tmp_path, monkeypatch):
    monkeypatch.setenv(QUIET_ENV, "1")
    with Progress("masks", 10, unit="stops", run_dir=str(tmp_path)) as bar:
        bar.update(0.5)  # a stop's pixels found: the first counted update
        time.sleep(0.05)
        bar.update(2.5)
        assert "2/10 stops" in bar.line() and math.isfinite(bar.eta_s())
        assert 0.5 * 7.5 * 0.05 / 2.0 < bar.eta_s() < 2.0 * 7.5 * 0.2 / 2.0  # 7.5 stops left at 2 stops per >= 0.05 s
    assert [r["done"] for r in read_records(tmp_path)][:2] == [0, 0.5]


def test_a_stage_of_a_second_keeps_a_record_at_its_tenth(tmp_path, monkeypatch):
    # updates every 0.05 s for 1 s: the first counted update at 0.05 s and records at least every
    # RECORD_INTERVAL_S, so the record at a tenth of the run (or the next) already shows an ETA
    from tasks.progress import POLL_INTERVAL_S, RECORD_INTERVAL_S

    assert POLL_INTERVAL_S <= 0.2 and RECORD_INTERVAL_S <= 0.2
    monkeypatch.setenv(QUIET_ENV, "1")
    with Progress("distance rows", 20, unit="rows", run_dir=str(tmp_path)) as bar:
        for k in range(1, 21):
            time.sleep(0.05)
            bar.update(k)
    recs = read_records(tmp_path)
    assert len(recs) >= 5
    t_end = recs[-1]["t_s"]
    later = [r for r in recs if r["t_s"] >= 0.1 * t_end and not r["final"]]
    assert later and later[0]["t_s"] <= 0.1 * t_end + RECORD_INTERVAL_S + 0.1
    assert any(r["eta_s"] is not None for r in recs if r["t_s"] <= 0.4 * t_end)


def test_the_exact_covers_work_is_known_before_its_search_and_ends_at_its_counts():
    import scipy.sparse as sp

    from tasks.selection_exact import LIST_ENTRY_COST, PICK_COLUMNS, CoverSearchWork
    from viewplan.selection.exact import _greedy_cover, _repair
    from viewplan.selection.localsearch import improve_cover, neighbour_list_entries

    rng = np.random.default_rng(4)
    dense = rng.random((600, 90)) < 0.06
    dense[np.arange(600), rng.integers(0, 90, 600)] = True
    a = sp.csc_array(dense)
    limits = {"steps": 4000, "work": 10_000_000_000, "stall": 1000}
    work = CoverSearchWork(a, True, limits, warm_sizes=[40, 30], fixed=2)
    assert work.picks == 28  # the smallest warm start, less the forced columns
    pick = PICK_COLUMNS * a.nnz / a.shape[1]
    assert work.pick_entries == pick
    counter = np.zeros(6, dtype=np.int64)
    done, total = work.read(counter)
    lists = LIST_ENTRY_COST * neighbour_list_entries(a)
    assert done == 0 and total > pick * 28 + lists > 0  # before the first count
    assert not work.searching(counter)
    greedy = _greedy_cover(a, counter[4:6])
    assert counter[4] == len(greedy) > 0 and counter[5] == a.shape[0]  # the greedy counts its picks and rows as it goes
    assert 0 < work.read(counter)[0] <= round(pick * 28)  # the warm start moves the line before the lists
    res = improve_cover(a, _repair(a, greedy), steps=limits["steps"], work=limits["work"],
                        stall=limits["stall"], seed=0, progress=counter)
    assert work.searching(counter)
    end = work.finished({"local_search_work": res.work})
    assert work.read(counter)[0] == end == round(pick * 28 + lists) + res.work  # the line ends at what was counted
    assert 0.25 < total / end < 4.0  # the estimate from the instance alone, of the order of the work done
    again = CoverSearchWork(a, True, limits, warm_sizes=[40, 30], fixed=2)
    assert again.read(np.zeros(6, dtype=np.int64)) == (done, total)  # deterministic
    half = np.zeros(6, dtype=np.int64)
    half[4:6] = 14, a.shape[0]  # half the picks estimated, every row covered: three quarters of the greedy
    assert again.read(half)[0] == round(0.75 * pick * 28)
    assert CoverSearchWork(a, True, limits).read(np.zeros(4, dtype=np.int64))[0] == 0  # no warm starts: no picks
