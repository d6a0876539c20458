"""The one strict base of every configuration section (``[camera]`` ... ``[robot]``, nested tables too).

Unknown keys are refused (a typo is an error naming the key, never a silently kept default),
sections are frozen, defaults are validated like given values, and no float may be ``inf`` or
``nan``: TOML can spell both, and no length, angle, time or count here may be either.  TOML has
no null: the word ``"none"`` (any case) spells None for a setting that may be None and takes no
text.  Every section derives from `StrictSettings`, so none can lose one of these rules on its own.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, model_validator

__all__ = ["StrictSettings", "accepts_none_text", "NONE_WORDS"]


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
