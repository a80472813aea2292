"""Class-balanced motion weights (Cui et al. 2019, paper Sec. III-C) and their look-up.

w_g = (1 - beta) / (1 - beta^N_g), N_g = sum_n gamma_g(z_n) (the soft size of component g),
normalised to w~_g = w_g / mean_g(w_g); a window's weight is w_n = sum_g gamma_g(z_n) w~_g.
(1 - beta^N) / (1 - beta) is Cui's "effective number" of samples: ~N for N << 1/(1 - beta),
saturating at 1/(1 - beta), so beta -> 1 approaches inverse-frequency weights and
beta -> 0 gives uniform weights.
"""

from __future__ import annotations

import logging

import numpy as np

from kiss_imu.errors import InputError

log = logging.getLogger(__name__)

WEIGHT_COLUMNS = ("t_start_ns", "t_end_ns", "weight")


def class_balanced_weights(counts: np.ndarray, beta: float) -> np.ndarray:
    """Normalised class weights w~_g (mean 1 over components) from soft counts N_g > 0."""
    counts = np.asarray(counts, dtype=np.float64)
    if not 0.0 < beta < 1.0:
        raise ValueError(f"beta = {beta!r}; expected 0 < beta < 1")
    if counts.ndim != 1 or len(counts) == 0 or not np.all(np.isfinite(counts)) or np.any(counts <= 0):
        raise InputError(f"component counts N_g = {counts.tolist()}; expected finite values > 0 "
                         "(a GMM component holds no training window: lower the number of components)")
    # 1 - beta^N via expm1 keeps precision for beta near 1 and small N.
    raw = (1.0 - beta) / -np.expm1(counts * np.log(beta))
    return raw / raw.mean()


def window_weights(resp: np.ndarray, class_weights: np.ndarray) -> np.ndarray:
    """w_n = sum_g gamma_g(z_n) w~_g."""
    return np.asarray(resp, dtype=np.float64) @ np.asarray(class_weights, dtype=np.float64)


def occupancy(resp: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Share of each component before and after balancing (paper Fig. 6).

    raw_g = N_g / N; balanced_g = sum_n gamma_g(z_n) w_n / sum_n w_n, i.e. the share of the
    weighted training loss that windows of component g carry.
    """
    resp = np.asarray(resp, dtype=np.float64)
    raw = resp.sum(axis=0) / len(resp)
    mass = resp.T @ np.asarray(weights, dtype=np.float64)
    return raw, mass / mass.sum()


def window_weights_at(weights_df, t_start_ns, t_end_ns, sequence: str | None = None) -> np.ndarray:
    """Weight of arbitrary time intervals [t_start_ns, t_end_ns) of one sequence.

    weights_df: the gmm stage's weights.parquet as a DataFrame (columns t_start_ns,
    t_end_ns, weight, and `sequence` when it holds several). Each interval gets the
    overlap-weighted mean of the windows it overlaps: sum_i |I ∩ W_i| w_i / sum_i |I ∩ W_i|.
    An interval that overlaps no window (the tail after the last full window, an IMU gap,
    a zero-length interval between windows) takes the weight of the nearest window; the
    count is logged. Never NaN. Returns float64 of the broadcast shape of the inputs.
    """
    missing = [c for c in WEIGHT_COLUMNS if c not in weights_df.columns]
    if missing:
        raise InputError(f"weights table lacks column(s) {missing}; it has {list(weights_df.columns)}")
    if "sequence" in weights_df.columns:
        seqs = sorted(set(weights_df["sequence"]))
        if sequence is not None:
            weights_df = weights_df[weights_df["sequence"] == sequence]
            if len(weights_df) == 0:
                raise InputError(f"weights table has no windows of sequence {sequence!r}; it has {seqs}")
        elif len(seqs) > 1:
            raise InputError(f"weights table holds sequences {seqs}; pass sequence= to pick one")
    if len(weights_df) == 0:
        raise InputError("weights table is empty; expected at least one window")
    order = np.argsort(weights_df["t_start_ns"].to_numpy(np.int64), kind="stable")
    s = weights_df["t_start_ns"].to_numpy(np.int64)[order]
    e = weights_df["t_end_ns"].to_numpy(np.int64)[order]
    w = weights_df["weight"].to_numpy(np.float64)[order]
    if np.any(e <= s) or np.any(e[:-1] > s[1:]):
        raise InputError("weights table windows must have t_end_ns > t_start_ns and not overlap")
    a, b = np.broadcast_arrays(np.asarray(t_start_ns, dtype=np.int64), np.asarray(t_end_ns, dtype=np.int64))
    if np.any(b < a):
        i = int(np.argmax((b < a).ravel()))
        raise InputError(f"interval {i}: t_end_ns = {int(b.ravel()[i])} < t_start_ns = {int(a.ravel()[i])}; "
                         "expected t_end_ns >= t_start_ns")
    length = (e - s).astype(np.float64)
    cum_w = np.concatenate([[0.0], np.cumsum(w * length)])
    cum_c = np.concatenate([[0.0], np.cumsum(length)])

    def integrals(t):
        # Weight and coverage integrated from -inf to t. Windows are sorted and disjoint, so
        # every window before j (the last one starting at or before t) is fully covered.
        j = np.searchsorted(s, t, side="right") - 1
        jc = np.maximum(j, 0)
        part = np.where(j >= 0, np.clip((t - s[jc]).astype(np.float64), 0.0, length[jc]), 0.0)
        return cum_w[jc] + w[jc] * part, cum_c[jc] + part  # cum_*[0] = 0 covers j = -1

    fa, ca = integrals(a.ravel())
    fb, cb = integrals(b.ravel())
    cover = cb - ca
    out = np.empty(cover.shape)
    hit = cover > 0
    out[hit] = (fb[hit] - fa[hit]) / cover[hit]
    if not hit.all():
        mid = (a.ravel()[~hit] // 2 + b.ravel()[~hit] // 2 + (a.ravel()[~hit] % 2 + b.ravel()[~hit] % 2) // 2)
        k = np.searchsorted(s, mid, side="right")
        lo, hi = np.clip(k - 1, 0, len(s) - 1), np.clip(k, 0, len(s) - 1)
        dist = lambda i: np.maximum(0, np.maximum(s[i] - mid, mid - e[i]))  # noqa: E731
        out[~hit] = w[np.where(dist(lo) <= dist(hi), lo, hi)]
        log.info("window_weights_at: %d of %d intervals overlap no window; used the nearest window",
                 int((~hit).sum()), hit.size)
    return out.reshape(a.shape)
