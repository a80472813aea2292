"""Cutting an IMU stream into the steps between scan times.

Step m of an interval lies inside sample m's span [t_m, t_{m+1}). An interval [s, e] is
covered by the steps of every sample whose span overlaps it, clipped to [s, e]: the samples
that straddle s and e are used for their partial steps, never dropped, so the step lengths
sum exactly to e - s (integer nanoseconds, no rounding drift).

What a step's measurement is: ``gather(values)`` holds sample m over its span (zero-order
hold, eq. 3 as printed); ``gather(values, interpolate=True)`` takes the linear interpolation
of samples m and m+1 at the step's midpoint, which with a midpoint-rotation step makes the
integration second order (docs/math.md, benchmarks/bench_integration.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kiss_imu.errors import InputError

__all__ = ["Intervals", "cut_intervals", "covered_span", "gap_intervals", "gap_steps", "GAP_FACTOR"]

# An IMU step longer than this many median sample periods is a dropout, not a sample period:
# what happened in it was not measured.
GAP_FACTOR = 5.0


@dataclass(frozen=True)
class Intervals:
    """Padded per-interval steps: gather measurements with ``index`` (-1 = padding)."""

    index: np.ndarray  # (B, K) int64, IMU sample whose span holds the step
    dt: np.ndarray     # (B, K) float64 seconds, 0 on padding
    mask: np.ndarray   # (B, K) bool
    frac: np.ndarray | None = None  # (B, K) where the step's midpoint lies in [t_m, t_{m+1}), 0..1

    @property
    def dt_total(self) -> np.ndarray:
        return self.dt.sum(axis=1)

    def gather(self, values: np.ndarray, interpolate: bool = False) -> np.ndarray:
        """(M, ...) per-sample values -> (B, K, ...) per step; padding gets zeros.

        interpolate: the value at each step's midpoint, linear between samples m and m+1
        (else sample m held over the step)."""
        values = np.asarray(values)
        idx = np.where(self.mask, self.index, 0)
        out = values[idx]
        if interpolate:
            f = self.frac.reshape(self.frac.shape + (1,) * (values.ndim - 1))
            out = out + f * (values[np.minimum(idx + 1, len(values) - 1)] - out)
        out[~self.mask] = 0
        return out

    def select(self, rows) -> "Intervals":
        """The intervals `rows` (an index or mask over B), padding trimmed to their longest."""
        m = self.mask[rows]
        K = int(m.sum(1).max()) if m.size else 0
        return Intervals(self.index[rows][:, :K], self.dt[rows][:, :K], m[:, :K],
                         None if self.frac is None else self.frac[rows][:, :K])


def covered_span(t_imu_ns: np.ndarray, t_start_ns: np.ndarray, t_end_ns: np.ndarray, source: str) -> slice:
    """The consecutive intervals inside the IMU stream, as a slice (a recording's IMU often starts
    after its first scan or stops before its last). Chained intervals inside [first, last sample]
    form one run; gaps in the stream between them are `gap_intervals`' concern."""
    t_imu = np.asarray(t_imu_ns)
    s, e = np.asarray(t_start_ns), np.asarray(t_end_ns)
    covered = (s >= t_imu[0]) & (e <= t_imu[-1])
    if not covered.any():
        raise InputError(f"{source}: no edge lies inside the IMU stream [{t_imu[0]}, {t_imu[-1]}] ns")
    # Chained intervals have increasing starts and ends, so the covered ones are one run.
    first, last = int(np.argmax(covered)), len(covered) - int(np.argmax(covered[::-1])) - 1
    return slice(first, last + 1)


def gap_steps(iv: Intervals, t_imu_ns: np.ndarray) -> np.ndarray:
    """(B,) bool: the intervals of `iv` (cut from `t_imu_ns`) that hold one sample over more than
    GAP_FACTOR median sample periods (a dropout). Their preintegration would carry one rate
    through the gap with the covariance of a measured interval."""
    period = float(np.median(np.diff(np.asarray(t_imu_ns, np.int64)))) * 1e-9
    return (np.where(iv.mask, iv.dt, 0.0) > GAP_FACTOR * period).any(1)


def gap_intervals(t_imu_ns: np.ndarray, t_start_ns: np.ndarray, t_end_ns: np.ndarray) -> np.ndarray:
    """gap_steps of the intervals [t_start, t_end]: the ones no IMU factor may use."""
    return gap_steps(cut_intervals(t_imu_ns, t_start_ns, t_end_ns), t_imu_ns)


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
    # Midpoint of each step within its sample's span, for interpolated measurements.
    span = t_imu[np.minimum(idx + 1, t_imu.size - 1)] - t_imu[idx]
    # Integers first: t0 + t1 at epoch-sized stamps (3.4e18 ns) has a float64 step of 512 ns.
    mid = 0.5 * ((t0 - t_imu[idx]) + (t1 - t_imu[idx]))
    frac = np.where(mask & (span > 0), mid / np.where(span > 0, span, 1), 0.0)
    index = np.where(mask, index, -1)
    return Intervals(index=index.astype(np.int64), dt=dt_ns.astype(np.float64) * 1e-9, mask=mask,
                     frac=np.clip(frac, 0.0, 1.0))
