"""Cutting an IMU stream into the steps between scan times (zero-order hold).

Sample m's measurement is held over [t_m, t_{m+1}). An interval [s, e] is covered by
the steps of every sample whose hold overlaps it, clipped to [s, e]: the samples that
straddle s and e are used for their partial steps, never dropped, so the step lengths
sum exactly to e - s (integer nanoseconds, no rounding drift).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kiss_imu.errors import InputError

__all__ = ["Intervals", "cut_intervals"]


@dataclass(frozen=True)
class Intervals:
    """Padded per-interval steps: gather measurements with ``index`` (-1 = padding)."""

    index: np.ndarray  # (B, K) int64, IMU sample held over the step
    dt: np.ndarray     # (B, K) float64 seconds, 0 on padding
    mask: np.ndarray   # (B, K) bool

    @property
    def dt_total(self) -> np.ndarray:
        return self.dt.sum(axis=1)

    def gather(self, values: np.ndarray) -> np.ndarray:
        """(M, ...) per-sample values -> (B, K, ...) per step; padding gets zeros."""
        out = np.asarray(values)[np.where(self.mask, self.index, 0)]
        out[~self.mask] = 0
        return out


def cut_intervals(t_imu_ns: np.ndarray, t_start_ns: np.ndarray, t_end_ns: np.ndarray) -> Intervals:
    t_imu = np.asarray(t_imu_ns)
    s = np.atleast_1d(np.asarray(t_start_ns))
    e = np.atleast_1d(np.asarray(t_end_ns))
    for name, arr in (("t_imu_ns", t_imu), ("t_start_ns", s), ("t_end_ns", e)):
        if arr.dtype.kind not in "iu":
            raise InputError(f"cut_intervals: {name} has dtype {arr.dtype}; expected int64 nanoseconds")
    t_imu, s, e = t_imu.astype(np.int64), s.astype(np.int64), e.astype(np.int64)
    if t_imu.ndim != 1 or t_imu.size < 2:
        raise InputError(f"cut_intervals: t_imu_ns has shape {t_imu.shape}; expected (M,) with M >= 2")
    if np.any(np.diff(t_imu) <= 0):
        k = int(np.flatnonzero(np.diff(t_imu) <= 0)[0])
        raise InputError(f"cut_intervals: t_imu_ns not strictly increasing at sample {k + 1} "
                         f"({t_imu[k]} -> {t_imu[k + 1]})")
    if s.shape != e.shape:
        raise InputError(f"cut_intervals: t_start_ns {s.shape} and t_end_ns {e.shape} differ in shape")
    bad = np.flatnonzero(e <= s)
    if bad.size:
        b = int(bad[0])
        raise InputError(f"cut_intervals: interval {b} has t_end_ns {e[b]} <= t_start_ns {s[b]}; "
                         "expected a positive duration")
    bad = np.flatnonzero((s < t_imu[0]) | (e > t_imu[-1]))
    if bad.size:
        b = int(bad[0])
        raise InputError(f"cut_intervals: interval {b} [{s[b]}, {e[b]}] ns is not inside the IMU stream "
                         f"[{t_imu[0]}, {t_imu[-1]}] ns ({bad.size} such intervals); the last sample's "
                         "hold has no known end, so intervals must end by the last IMU time")
    first = np.searchsorted(t_imu, s, side="right") - 1   # sample holding at s
    last = np.searchsorted(t_imu, e, side="left") - 1     # last sample starting before e
    n = last - first + 1
    K = int(n.max()) if n.size else 0
    j = np.arange(K)
    index = first[:, None] + j[None, :]
    mask = j[None, :] < n[:, None]
    idx = np.minimum(index, t_imu.size - 1)
    t0 = np.maximum(t_imu[idx], s[:, None])
    t1 = np.minimum(t_imu[np.minimum(idx + 1, t_imu.size - 1)], e[:, None])
    dt_ns = np.where(mask, t1 - t0, 0)
    index = np.where(mask, index, -1)
    return Intervals(index=index.astype(np.int64), dt=dt_ns.astype(np.float64) * 1e-9, mask=mask)
