"""What the odometry driver needs from a registration backend."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Registration:
    """One registered scan.

    pose: the scan's LiDAR pose (at its last point) in the first scan's frame, 4x4; non-finite when
        the registration diverged (the driver then flags it, places it at predict() and calls skip()).
    points: the scan as registered: range-cropped and deskewed into the frame of its last point.
    n_points: points the registration used (after the backend's downsampling).
    iterations: optimiser iterations, -1 where the backend does not report them (KISS-ICP).
    converged: the backend's own convergence flag (KISS-ICP reports none: True).
    """

    pose: np.ndarray
    points: np.ndarray
    n_points: int
    iterations: int
    converged: bool


class Backend(Protocol):
    def register(self, xyz: np.ndarray, dt_s: np.ndarray | None) -> Registration:
        """Register the next scan; `dt_s` None means no usable per-point times (no deskewing)."""

    def predict(self) -> np.ndarray:
        """Constant-velocity pose of a scan that is skipped (not registered)."""

    def skip(self, pose: np.ndarray) -> None:
        """The scan just given (or not given) to register was not registered and is placed at `pose`:
        carry the constant-velocity model over it, so that the next scan's guess and its motion for
        deskewing span one scan period, not two."""
