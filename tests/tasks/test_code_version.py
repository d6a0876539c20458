"""A stage's code version: the parsed imports are kept on disk by content, never trusted past an edit."""

from __future__ import annotations

import json

import pytest

from tasks import _prefect


@pytest.fixture
def imports_cache(tmp_path, monkeypatch):
    path = tmp_path / "imports.json"
    monkeypatch.setattr(_prefect, "_IMPORTS_CACHE", path)
    _prefect.stage_code_version.cache_clear()
    yield path
    _prefect.stage_code_version.cache_clear()


def test_a_second_process_reads_the_parsed_imports_and_gets_the_same_version(imports_cache, monkeypatch):
    first = _prefect.stage_code_version("tasks.tour")
    cached = json.loads(imports_cache.read_text())
    assert any(k.startswith("tasks.tour@") for k in cached) and any(k.startswith("viewplan.ordering.tour@") for k in cached)

    _prefect.stage_code_version.cache_clear()  # as a new process would start

    def no_parse(*args):
        raise AssertionError("parsed a source whose imports are on disk")

    monkeypatch.setattr(_prefect, "_parse_imports", no_parse)
    assert _prefect.stage_code_version("tasks.tour") == first


def test_an_edited_module_is_parsed_again_and_its_new_import_counts(imports_cache, monkeypatch, tmp_path):
    first = _prefect.stage_code_version("tasks.tour")
    before = {k.partition("@")[0] for k in json.loads(imports_cache.read_text())}
    real = _prefect._module_file("viewplan.ordering.tour")
    copy = tmp_path / "tour.py"
    copy.write_text(real.read_text() + "\nfrom viewplan import masks  # noqa: F401\n")
    module_file = _prefect._module_file
    monkeypatch.setattr(_prefect, "_module_file", lambda n: copy if n == "viewplan.ordering.tour" else module_file(n))
    _prefect.stage_code_version.cache_clear()
    parsed = []
    parse = _prefect._parse_imports
    monkeypatch.setattr(_prefect, "_parse_imports", lambda n, p, s: parsed.append(n) or parse(n, p, s))
    second = _prefect.stage_code_version("tasks.tour")
    assert second != first
    # of the sources read before, only the edited one was parsed again; the module it now imports counts
    assert before & set(parsed) == {"viewplan.ordering.tour"} and "viewplan.masks" in parsed
    # the cache keeps one entry per module: the edited source's replaced the old one
    keys = [k for k in json.loads(imports_cache.read_text()) if k.startswith("viewplan.ordering.tour@")]
    assert len(keys) == 1


def test_an_unwritable_cache_only_costs_the_parse(monkeypatch, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setattr(_prefect, "_IMPORTS_CACHE", blocker / "imports.json")  # its folder is a file
    _prefect.stage_code_version.cache_clear()
    try:
        assert _prefect.stage_code_version("tasks.tour")
    finally:
        _prefect.stage_code_version.cache_clear()
