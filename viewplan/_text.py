"""Small text helpers the messages and tables share (one copy each)."""

from __future__ import annotations

__all__ = ["fmt_pct", "one_line"]


def fmt_pct(pct: float) -> str:
    """A percentage with enough digits to tell small values from zero (``12.3``, ``0.42``, ``< 0.01``)."""
    if pct >= 1.0 or pct == 0.0:
        return f"{pct:.1f}"
    return f"{pct:.2f}" if pct >= 0.01 else "< 0.01"


def one_line(text: object) -> str:
    """A message (a library's too) squeezed onto one line: every message here is one line."""
    return " ".join(str(text).split())
