"""`labels` section: which pose becomes each edge's pseudo-label (docs/training.md)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from kiss_imu.config.base import Section

LABEL_SOURCES = ("select", "pgo", "icp")


class LabelsParams(Section):
    source: Literal["select", "pgo", "icp"] = Field(
        "pgo", description="select = the overlap rule (selection_z), pgo = every edge the pose graph's "
        "relative pose, icp = every edge the (refined) ICP edge")
    # The overlap rule's own settings: the select stage scores both candidates whatever the source
    # (the artifact keeps both scores), the training-time refresh scores the same way.
    deskew_overlap: bool = Field(True, description="deskew both scans with each candidate's motion before scoring overlap")
    selection_z: float = Field(2.0, ge=0, le=10, description="ICP's overlap must beat PGO's by this many standard "
                               "errors, else PGO is chosen (0 = the paper's plain comparison)")
