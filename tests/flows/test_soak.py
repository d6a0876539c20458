"""The inbox unattended: a small seeded slice of `bench.soak`.

Five files (three good parts, one bad, a duplicate of the demo part) dropped over
20 s into a served inbox (``viewplan serve --interval 3``) while its serving process
and its Prefect server are each SIGKILLed once at a seeded moment and started again:
every file ends planned exactly once or failed with its reason, nothing lost or left
claimed.  The benchmark's soak (``python -m bench.run --only soak``) is the same with
36 files and 8 kills.
"""

from __future__ import annotations

import pytest

from bench.soak import SOAK_CONFIG, account, make_parts, run_soak, schedule


def test_the_soak_is_the_same_for_the_same_seed():
    a, b = make_parts(12, seed=3), make_parts(12, seed=3)
    assert [(p.name, p.data) for p in a] == [(p.name, p.data) for p in b]
    assert [p.data for p in make_parts(12, seed=4)] != [p.data for p in a]
    kinds = [p.kind for p in a]
    assert kinds.count("duplicate") == 2 and kinds.count("bad") == 3 and len({p.sha256 for p in a}) == 10
    events = schedule(a, drop_window_s=60, kills=4, seed=3)
    assert events == schedule(b, drop_window_s=60, kills=4, seed=3)
    assert sorted(e.arg for e in events if e.what == "kill") == ["serve", "serve", "server", "server"]
    drops = {e.arg: e.at_s for e in events if e.what == "drop"}
    assert sorted(drops) == sorted(p.name for p in a)
    assert all(drops[p.name] >= drops[p.of] for p in a if p.kind == "duplicate")


def test_the_account_catches_a_lost_part_and_a_part_planned_twice(tmp_path):
    """The harness's own check can fail: nothing settled is a lost part, two run folders a double plan."""
    from flows.inbox import PROCESSED, entry_name

    parts = make_parts(3, seed=0)
    inbox, out = tmp_path / "inbox", tmp_path / "runs"
    (inbox / PROCESSED).mkdir(parents=True)
    (inbox / "part.toml").write_text(SOAK_CONFIG)
    acc = account(inbox, out, parts)
    assert sum("lost" in p for p in acc.problems) == 3, acc.problems
    good = parts[0]
    for i, name in enumerate((good.name, "again_" + good.name)):
        entry = entry_name(name, good.sha256)
        (inbox / PROCESSED / f"{entry}.stl").write_bytes(good.data)
        (out / f"run{i}").mkdir(parents=True)
        (inbox / PROCESSED / f"{entry}.run").write_text(f"{out / f'run{i}'}\n")
    twice = account(inbox, out, [good, type(good)("again_" + good.name, good.data, "duplicate", "processed", of=good.name)])
    assert any("2 run folders" in p for p in twice.problems), twice.problems


@pytest.mark.slow
def test_a_served_inbox_with_its_processes_killed_loses_and_repeats_nothing(tmp_path):
    parts = make_parts(5, seed=0)
    result = run_soak(parts, tmp_path / "soak", seed=0, kills=2, interval_s=3.0, drop_window_s=20.0,
                      kill_window_s=(8.0, 30.0), pause_s=(1.0, 3.0), max_wall_s=150.0)
    a = result.account
    log = (tmp_path / "soak" / "soak-log.txt").read_text()
    assert result.settle_s is not None, f"not settled in time:\n{log}\n{a.problems}"
    assert a.problems == [], a.problems
    assert result.kills == {"server": 1, "serve": 1} and result.drops == 5, log
    assert (a.planned, a.run_folders, a.processed, a.failed, a.duplicates) == (3, 3, 4, 1, 1)
    assert a.waiting == [] and a.claimed == []
