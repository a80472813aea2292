"""APE computed by evo on the same TUM files, to cross-check our own implementation.

evo is imported lazily: only the evaluate stage and the cross-check test need it.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Literal

from kiss_imu.errors import InputError

log = logging.getLogger(__name__)


def evo_ape(ref_tum: str | os.PathLike, est_tum: str | os.PathLike,
            align: Literal["origin", "se3"] = "se3", max_diff_s: float = 0.01) -> float:
    """Mean translational APE (m) by evo after origin or SE3 (no scale) alignment."""
    try:
        from evo.core import metrics, sync
        from evo.tools import file_interface
    except ImportError as exc:  # pragma: no cover - evo is pinned in requirements.txt
        raise InputError(f"the evo cross-check needs evo (pip install evo==1.38.1): {exc}") from None
    ref_tum, est_tum = Path(ref_tum), Path(est_tum)
    for path in (ref_tum, est_tum):
        if not path.exists():
            raise InputError(f"evo cross-check: {path} does not exist")
    ref = file_interface.read_tum_trajectory_file(str(ref_tum))
    est = file_interface.read_tum_trajectory_file(str(est_tum))
    ref, est = sync.associate_trajectories(ref, est, max_diff=max_diff_s)
    if align == "se3":
        est.align(ref, correct_scale=False)
    elif align == "origin":
        est.align_origin(ref)
    else:
        raise ValueError(f"align = {align!r}: expected 'origin' or 'se3'")
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return float(ape.get_all_statistics()["mean"])
