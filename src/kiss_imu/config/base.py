"""Shared base for params sections: unknown keys are errors, values are validated."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Section(BaseModel):
    """A params.yaml section. Unknown keys fail (a typo must not silently use a default)."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)
