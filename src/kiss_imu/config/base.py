"""Shared base for params sections: unknown keys are errors, values are validated."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Section(BaseModel):
    """A params.yaml section. Unknown keys fail (a typo must not silently use a default)."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


def reject_moved(section: str, data, moved: dict[str, str], why: str, detail=None):
    """Raise naming each key of `moved` that a params.yaml still has under `section`, with its new place
    (a generic unknown-key error would not say where it went); `detail(key, value)` may add a hint."""
    found = sorted(k for k in moved if isinstance(data, dict) and k in data)
    if found:
        raise ValueError("; ".join(f"{section}.{k} has moved to {moved[k]}"
                                   + (detail(k, data[k]) if detail else "") for k in found) + f": {why}")
    return data
