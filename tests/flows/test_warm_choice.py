"""The command line's choice of kernels to warm: the set cover's search only for a plan estimated large."""

from __future__ import annotations

import argparse
from types import SimpleNamespace

from flows.cli import _warm_choice
from viewplan.warmup import COVER_SEARCH_MIN_CANDIDATES


def test_the_set_cover_search_is_warmed_from_the_estimated_candidates_or_without_an_estimate():
    args = argparse.Namespace()
    assert _warm_choice(args) == {"cover_search": True}  # no estimate (a caller that skipped the preflight)
    args.plan_estimate = SimpleNamespace(candidates=3_000)  # the demo part's estimate
    assert _warm_choice(args) == {"cover_search": False}
    args.plan_estimate = SimpleNamespace(candidates=COVER_SEARCH_MIN_CANDIDATES)
    assert _warm_choice(args) == {"cover_search": True}

