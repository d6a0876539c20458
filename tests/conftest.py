"""Fixtures shared by every test layer."""

from __future__ import annotations

from pathlib import Path

import pytest

#: the shared reference parts live beside the repository, never inside it
SHARED_PARTS = Path(__file__).resolve().parents[1].parent / "shared" / "parts"  # tests/ -> repo -> sibling


@pytest.fixture(scope="session")
def shared_parts() -> Path:
    """``../shared/parts`` beside the repository; skips the test where it is absent."""
    if not SHARED_PARTS.is_dir():
        pytest.skip(f"../shared/parts not present: {SHARED_PARTS} (reference parts are not part of the repository)")
    return SHARED_PARTS
