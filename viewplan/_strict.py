"""The one strict base of every configuration section (``[camera]`` ... ``[robot]``, nested tables too).

Unknown keys are refused (a typo is an error naming the key, never a silently kept default),
sections are frozen, defaults are validated like given values, and no float may be ``inf`` or
``nan``: TOML can spell both, and no length, angle, time or count here may be either.  TOML has
no null: the word ``"none"`` (any case) spells None for a setting that may be None and takes no
text.  Every section derives from `StrictSettings`, so none can lose one of these rules on its own.

Every number has an upper bound too: a length beyond `MAX_LENGTH_MM`, a count beyond `MAX_COUNT`, a
work limit beyond `MAX_WORK` or a time beyond `MAX_SECONDS` is no plan of a part in a cell but a slip
(a unit, a digit), and it is refused naming the setting and its range rather than ending in an
overflow or a memory error halfway through a plan.  The items of a coordinate, angle or joint
list carry theirs in their types (`Coordinate`, `AngleDeg`, `JointDeg`).
"""

from __future__ import annotations

from typing import Annotated

from annotated_types import Interval
from pydantic import BaseModel, ConfigDict, model_validator

__all__ = ["StrictSettings", "accepts_none_text", "NONE_WORDS", "MAX_LENGTH_MM", "MAX_COUNT", "MAX_WORK",
           "MAX_SECONDS", "Coordinate", "AngleDeg", "JointDeg"]

#: the longest length, coordinate or distance any setting takes, mm (1 km: beyond any inspection cell)
MAX_LENGTH_MM = 1_000_000.0
#: the largest count (iterations, steps, nodes, ants, evaluations) a setting takes
MAX_COUNT = 1_000_000_000
#: the largest work limit (matrix entries visited, nonzeros, rays) a setting takes
MAX_WORK = 10**15
#: the longest time a setting takes, s (about 116 days)
MAX_SECONDS = 1e7
#: one coordinate or vector component, mm (or unit-less for a direction): within +-`MAX_LENGTH_MM`
Coordinate = Annotated[float, Interval(ge=-MAX_LENGTH_MM, le=MAX_LENGTH_MM)]
#: an orientation angle (roll, pitch, yaw, a yaw tried), deg: within one turn either way
AngleDeg = Annotated[float, Interval(ge=-360.0, le=360.0)]
#: a joint angle or limit, deg: within two turns either way (wider than any arm's range)
JointDeg = Annotated[float, Interval(ge=-720.0, le=720.0)]


class StrictSettings(BaseModel):
    """Base of every configuration section: no unknown key, frozen, defaults validated, finite floats only."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _none_from_text(cls, data):
        """``"none"`` given for a field that may be None and takes no text is None."""
        if not isinstance(data, dict):
            return data
        fixed = dict(data)
        for name, field in cls.model_fields.items():
            value = fixed.get(name)
            if (isinstance(value, str) and value.strip().lower() in NONE_WORDS
                    and accepts_none_text(field.annotation)):
                fixed[name] = None
        return fixed


#: the spellings read as None (compared case-insensitively, surrounding blanks ignored)
NONE_WORDS = ("none",)


def accepts_none_text(annotation) -> bool:
    """Whether a field's type admits None but no text (so the word ``"none"`` cannot mean anything else)."""
    import types
    import typing

    origin = typing.get_origin(annotation)
    if origin not in (typing.Union, types.UnionType):
        return False
    args = typing.get_args(annotation)
    if type(None) not in args:
        return False
    return not any(a is str or typing.get_origin(a) is typing.Literal for a in args)
