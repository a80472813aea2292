"""`datasets.<name>`: what the sequences of one dataset share."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from kiss_imu.config.base import Section


class DatasetParams(Section):
    platform: Literal["wheeled", "legged", "handheld"] = "wheeled"
    description: str = ""
    paper_name: str = Field("", description="the paper's dataset this one stands in for, for the report")
