"""Motion descriptors of fixed-length IMU windows (paper Sec. III-C, "stable IO").

A sequence is cut into back-to-back windows of `window_s` seconds starting at its first
IMU sample; window n covers [t0 + n W, t0 + (n + 1) W) in integer nanoseconds, so window
keys are exact and identical on every run. Only full windows are kept (the tail shorter
than W is dropped); a window holding fewer than `min_samples` samples (an IMU gap) is
skipped, logged and counted.

Gravity is removed without ground truth: the body-frame gravity is estimated as the
centred moving average of the specific force over `gravity_lowpass_s` seconds, rescaled
to the sequence's median low-pass magnitude (so an accelerometer scale error cancels).
Linear acceleration is f - g_hat. This holds while the attitude changes slowly relative
to the low-pass span; fast tilts leak a part of gravity into the estimate.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from kiss_imu.errors import InputError

log = logging.getLogger(__name__)

# name -> meaning. Order here is the column order of `Descriptors.values` for all features.
FEATURES: dict[str, str] = {
    "gyro_mean_x": "mean angular velocity about body x [rad/s] (signed: roll direction)",
    "gyro_mean_y": "mean angular velocity about body y [rad/s] (signed: pitch direction)",
    "gyro_mean_z": "mean angular velocity about body z [rad/s] (signed: left vs right turn)",
    "gyro_std_x": "std of angular velocity about x within the window [rad/s]",
    "gyro_std_y": "std of angular velocity about y within the window [rad/s]",
    "gyro_std_z": "std of angular velocity about z within the window [rad/s]",
    "gyro_norm_mean": "mean angular speed |w| [rad/s]",
    "gyro_norm_std": "std of |w| within the window [rad/s] (rotational variation)",
    "gyro_norm_max": "max of |w| within the window [rad/s]",
    "gyro_norm_slope": "least-squares slope of |w| over the window [rad/s^2] (temporal variation)",
    "acc_lin_norm_mean": "mean |f - g_hat| [m/s^2] (linear acceleration, gravity removed)",
    "acc_lin_norm_std": "std of |f - g_hat| within the window [m/s^2] (vibration, gait impacts)",
    "acc_lin_norm_max": "max of |f - g_hat| within the window [m/s^2]",
    "acc_lin_norm_slope": "least-squares slope of |f - g_hat| over the window [m/s^3]",
}
FEATURE_NAMES: tuple[str, ...] = tuple(FEATURES)

# Defaults (docs/motion.md): signed yaw rate separates left from right turns; |w| mean and
# std give turn sharpness and rotational shaking; linear-acceleration mean and std separate
# accelerating, vibrating and trotting from cruising. Roll and pitch rate means are left
# out: on a ground robot they carry gyro bias and noise, which standardisation would
# inflate to the weight of turning (the GMM then splits sequences by bias). Slopes and
# maxima are left out: at 0.2 s they are dominated by sensor noise or duplicate mean + std.
DEFAULT_FEATURES: tuple[str, ...] = (
    "gyro_mean_z", "gyro_norm_mean", "gyro_norm_std", "acc_lin_norm_mean", "acc_lin_norm_std",
)


@dataclass(frozen=True)
class Descriptors:
    """Per-window descriptors of one sequence (raw, not yet standardised)."""

    t_start_ns: np.ndarray  # int64, window start (inclusive)
    t_end_ns: np.ndarray    # int64, window end (exclusive): t_start_ns + W
    values: np.ndarray      # (n_windows, n_features) float64
    names: tuple[str, ...]
    n_skipped: int          # full windows dropped for holding < min_samples samples

    def __len__(self) -> int:
        return len(self.t_start_ns)


def check_feature_names(names) -> tuple[str, ...]:
    names = tuple(names)
    unknown = [n for n in names if n not in FEATURES]
    if unknown:
        raise ValueError(f"unknown feature(s) {unknown}; expected names from {list(FEATURE_NAMES)}")
    if len(set(names)) != len(names):
        raise ValueError(f"features {list(names)} contain duplicates")
    if not names:
        raise ValueError("features is empty; expected at least one of " f"{list(FEATURE_NAMES)}")
    return names


def window_descriptors(t_ns: np.ndarray, gyro: np.ndarray, acc: np.ndarray, window_s: float,
                       names=DEFAULT_FEATURES, gravity_lowpass_s: float = 2.0,
                       min_samples: int = 3, source: str = "imu") -> Descriptors:
    """Descriptors of the full `window_s` windows of one IMU stream.

    t_ns: (N,) int64 strictly increasing; gyro, acc: (N, 3) rad/s and m/s^2 (body frame).
    `source` names the input in error messages (e.g. the imu.parquet path).
    Raises InputError for a stream shorter than one window or malformed input.
    """
    names = check_feature_names(names)
    t_ns, gyro, acc = _check_stream(t_ns, gyro, acc, source)
    w_ns = int(round(window_s * 1e9))
    if w_ns <= 0:
        raise InputError(f"{source}: window_s = {window_s!r} s; expected > 0")
    dt_med = int(np.median(np.diff(t_ns)))
    # The last sample stands for the interval up to t_last + dt, so 100 Hz samples over
    # [0, 0.99] s fill five 0.2 s windows.
    n_win = int((t_ns[-1] - t_ns[0] + dt_med) // w_ns)
    if n_win < 1:
        raise InputError(
            f"{source}: IMU spans {(t_ns[-1] - t_ns[0] + dt_med) * 1e-9:.4f} s ({len(t_ns)} samples), "
            f"shorter than one motion window of {window_s} s; expected at least {window_s} s of data")
    # Gravity from the whole stream (the dropped tail still informs the low-pass); only
    # when an acceleration feature is asked for.
    needs_acc = any(n.startswith("acc_lin") for n in names)
    acc_lin = acc - _gravity_estimate(t_ns, acc, gravity_lowpass_s, source) if needs_acc else acc
    idx = (t_ns - t_ns[0]) // w_ns
    keep_sample = idx < n_win
    t_ns, gyro, acc_lin, idx = t_ns[keep_sample], gyro[keep_sample], acc_lin[keep_sample], idx[keep_sample]
    counts = np.bincount(idx, minlength=n_win)
    full = counts >= min_samples
    n_skipped = int(np.count_nonzero(~full))
    if n_skipped:
        log.warning("%s: skipped %d of %d windows holding fewer than %d IMU samples (gaps)",
                    source, n_skipped, n_win, min_samples)
    if not full.any():
        raise InputError(f"{source}: none of {n_win} windows of {window_s} s holds at least "
                         f"{min_samples} IMU samples; expected a denser IMU stream")

    tau = (t_ns - t_ns[0] - idx * w_ns).astype(np.float64) * 1e-9  # time within the window
    stats = _WindowStats(idx, counts, tau)
    wnorm = np.linalg.norm(gyro, axis=1)
    anorm = np.linalg.norm(acc_lin, axis=1) if needs_acc else None
    columns = {}
    for k, axis in enumerate("xyz"):
        if f"gyro_mean_{axis}" in names:
            columns[f"gyro_mean_{axis}"] = stats.mean(gyro[:, k])
        if f"gyro_std_{axis}" in names:
            columns[f"gyro_std_{axis}"] = stats.std(gyro[:, k])
    for prefix, x in (("gyro_norm", wnorm), ("acc_lin_norm", anorm)):
        for stat in ("mean", "std", "max", "slope"):
            if f"{prefix}_{stat}" in names:
                columns[f"{prefix}_{stat}"] = getattr(stats, stat)(x)
    values = np.stack([columns[n] for n in names], axis=1)[full]
    start = t_ns[0] + np.arange(n_win, dtype=np.int64)[full] * w_ns
    return Descriptors(start, start + w_ns, np.ascontiguousarray(values), names, n_skipped)


class _WindowStats:
    """Per-window statistics of per-sample values, by bincount (no Python loop over windows)."""

    def __init__(self, idx: np.ndarray, counts: np.ndarray, tau: np.ndarray):
        self.idx, self.n = idx, np.maximum(counts, 1)  # empty windows are dropped later
        self.minlength = len(counts)
        self.tau_c = tau - self.mean(tau)[idx]

    def _sum(self, x: np.ndarray) -> np.ndarray:
        return np.bincount(self.idx, weights=x, minlength=self.minlength)

    def mean(self, x: np.ndarray) -> np.ndarray:
        return self._sum(x) / self.n

    def std(self, x: np.ndarray) -> np.ndarray:
        # Two-pass (centre first) so a large mean does not cancel the variance.
        d = x - self.mean(x)[self.idx]
        return np.sqrt(self._sum(d * d) / self.n)

    def max(self, x: np.ndarray) -> np.ndarray:
        out = np.full(self.minlength, -np.inf)
        np.maximum.at(out, self.idx, x)
        return out

    def slope(self, x: np.ndarray) -> np.ndarray:
        d = x - self.mean(x)[self.idx]
        stt = self._sum(self.tau_c * self.tau_c)
        # stt > 0 for kept windows (>= 2 distinct sample times); guard dropped ones.
        return self._sum(self.tau_c * d) / np.where(stt > 0, stt, 1.0)


def _gravity_estimate(t_ns: np.ndarray, acc: np.ndarray, span_s: float, source: str) -> np.ndarray:
    """Body-frame gravity per sample: centred moving average of f, rescaled to median |avg|."""
    half = int(round(span_s * 0.5e9))
    lo = np.searchsorted(t_ns, t_ns - half, side="left")
    hi = np.searchsorted(t_ns, t_ns + half, side="right")
    cs = np.vstack([np.zeros((1, 3)), np.cumsum(acc, axis=0)])
    low = (cs[hi] - cs[lo]) / (hi - lo)[:, None]
    norm = np.linalg.norm(low, axis=1)
    g_mag = float(np.median(norm))
    if not g_mag > 0.0 or np.any(norm <= 1e-6 * g_mag):
        raise InputError(f"{source}: the low-passed specific force vanishes (median |f| = {g_mag:.3g} m/s^2); "
                         "expected accelerometer data that sees gravity (check ax, ay, az and their unit)")
    return low * (g_mag / norm)[:, None]


def _check_stream(t_ns, gyro, acc, source):
    t_ns = np.asarray(t_ns)
    gyro = np.asarray(gyro, dtype=np.float64)
    acc = np.asarray(acc, dtype=np.float64)
    if t_ns.ndim != 1 or not np.issubdtype(t_ns.dtype, np.integer):
        raise InputError(f"{source}: t_ns has dtype {t_ns.dtype} and shape {t_ns.shape}; expected 1-D int64 ns")
    t_ns = t_ns.astype(np.int64)
    for name, x in (("gyro (gx, gy, gz)", gyro), ("acc (ax, ay, az)", acc)):
        if x.shape != (len(t_ns), 3):
            raise InputError(f"{source}: {name} has shape {x.shape}; expected ({len(t_ns)}, 3)")
        bad = ~np.isfinite(x).all(axis=1)
        if bad.any():
            raise InputError(f"{source}: {name} has {int(bad.sum())} non-finite rows, first at "
                             f"t_ns = {int(t_ns[bad][0])}; expected finite values")
    if len(t_ns) < 2:
        raise InputError(f"{source}: {len(t_ns)} IMU sample(s); a motion window needs at least 2")
    step = np.diff(t_ns)
    if np.any(step <= 0):
        i = int(np.argmax(step <= 0))
        raise InputError(f"{source}: t_ns not strictly increasing at row {i + 1} "
                         f"({int(t_ns[i])} -> {int(t_ns[i + 1])}); expected strictly increasing times")
    return t_ns, gyro, acc


IMU_COLUMNS = ("t_ns", "gx", "gy", "gz", "ax", "ay", "az")


def imu_file_descriptors(path, names=DEFAULT_FEATURES, window_s: float = 0.2,
                         gravity_lowpass_s: float = 2.0, min_samples: int = 3) -> Descriptors:
    """Descriptors of an extracted imu.parquet (schema t_ns, gx, gy, gz, ax, ay, az)."""
    from kiss_imu.io.artifacts import read_table_checked

    table = read_table_checked(path, IMU_COLUMNS, what="IMU table")
    cols = {c: table.column(c).to_numpy() for c in IMU_COLUMNS}
    return window_descriptors(cols["t_ns"], np.stack([cols["gx"], cols["gy"], cols["gz"]], axis=1),
                              np.stack([cols["ax"], cols["ay"], cols["az"]], axis=1), window_s,
                              names, gravity_lowpass_s, min_samples, source=str(path))
