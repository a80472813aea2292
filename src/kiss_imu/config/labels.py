"""`labels` section: which pose becomes each edge's pseudo-label (docs/training.md)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from kiss_imu.config.base import Section

LABEL_SOURCES = ("select", "pgo", "icp")


class LabelsParams(Section):
    # The overlap rule's own settings stay in `pgo` (selection_z, deskew_overlap): the
    # select stage scores both candidates whatever the source, so the artifact keeps them.
    source: Literal["select", "pgo", "icp"] = Field(
        "pgo", description="select = the overlap rule (pgo.selection_z), pgo = every edge the pose graph's "
        "relative pose, icp = every edge the (refined) ICP edge")
