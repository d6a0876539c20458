"""The one strict base of every configuration section (``[camera]`` ... ``[robot]``, nested tables too).

Unknown keys are refused (a typo is an error naming the key, never a silently kept default),
sections are frozen, defaults are validated like given values, and no float may be ``inf`` or
``nan``: TOML can spell both, and no length, angle, time or count here may be either.  Every
section derives from `StrictSettings`, so none can lose one of these rules on its own (the
house test checks it).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

__all__ = ["StrictSettings"]


class StrictSettings(BaseModel):
    """Base of every configuration section: no unknown key, frozen, defaults validated, finite floats only."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)
