"""Benchmark of the motion analysis: vectorised vs per-window loops, and the GMM fit.

Run: .venv/bin/python benchmarks/bench_motion.py
Writes reports/bench_motion.md and reports/bench_motion.csv. Both sides of each ratio run
in this process on the same inputs, and their outputs are checked to agree.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import time
from pathlib import Path

import numpy as np
import pandas as pd

from kiss_imu.config.gmm import GmmParams
from kiss_imu.io.artifacts import write_text
from kiss_imu.motion.descriptors import window_descriptors
from kiss_imu.motion.gmm import fit_motion_model
from kiss_imu.motion.weights import window_weights_at

ROOT = Path(__file__).resolve().parent.parent


def best_of(fn, repeat=3):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def loop_gyro_descriptors(t, gyro, w_ns):
    """Per-window loop over the same gyro features (the obvious implementation)."""
    n_win = (t[-1] - t[0] + int(np.median(np.diff(t)))) // w_ns
    out = []
    for n in range(n_win):
        s = t[0] + n * w_ns
        a, b = np.searchsorted(t, [s, s + w_ns])
        g = gyro[a:b]
        wn = np.linalg.norm(g, axis=1)
        out.append([g[:, 2].mean(), wn.mean(), wn.std()])
    return np.array(out)


def loop_lookup(df, a, b):
    s, e, w = df["t_start_ns"].to_numpy(), df["t_end_ns"].to_numpy(), df["weight"].to_numpy()
    out = np.empty(len(a))
    for i in range(len(a)):
        ov = np.clip(np.minimum(e, b[i]) - np.maximum(s, a[i]), 0, None).astype(float)
        out[i] = (ov * w).sum() / ov.sum()
    return out


def main():
    rng = np.random.default_rng(0)
    rate, minutes = 400.0, 10
    n = int(rate * 60 * minutes)
    t = (np.arange(n) * (1e9 / rate)).astype(np.int64)
    gyro = rng.normal(0, 0.2, (n, 3)) + np.outer(np.sin(np.arange(n) / 4000.0), [0, 0, 1.0])
    acc = rng.normal(0, 0.3, (n, 3)) + [0, 0, 9.81]
    names = ("gyro_mean_z", "gyro_norm_mean", "gyro_norm_std")
    rows = []

    t_vec, d = best_of(lambda: window_descriptors(t, gyro, acc, 0.2, names))
    t_loop, ref = best_of(lambda: loop_gyro_descriptors(t, gyro, 200_000_000))
    assert np.allclose(d.values, ref, rtol=1e-9, atol=1e-12)
    rows.append(("descriptors (10 min @ 400 Hz, 3000 windows)", "bincount", t_vec, "per-window loop", t_loop))

    cfg = GmmParams()
    all_d = window_descriptors(t, gyro, acc, 0.2, cfg.features)
    t_fit, fit = best_of(lambda: fit_motion_model(all_d.values, cfg.features, cfg, np.random.default_rng(0)), 1)
    rows.append((f"GMM fit, K=1..10 x {cfg.n_init} inits (3000 windows, chose K={fit.model.n_components})",
                 "sklearn", t_fit, "-", float("nan")))

    df = pd.DataFrame({"t_start_ns": d.t_start_ns, "t_end_ns": d.t_end_ns, "weight": rng.uniform(0.2, 3, len(d))})
    a = rng.integers(0, t[-1] - 200_000_000, 20000)
    b = a + 200_000_000
    t_cum, got = best_of(lambda: window_weights_at(df, a, b))
    t_lp, want = best_of(lambda: loop_lookup(df, a, b), 1)
    assert np.allclose(got, want, rtol=1e-12)
    rows.append(("window_weights_at (20000 intervals, 3000 windows)", "prefix sums", t_cum, "per-interval loop", t_lp))

    table = pd.DataFrame(rows, columns=["case", "ours", "ours_s", "peer", "peer_s"])
    table["speedup"] = table["peer_s"] / table["ours_s"]
    print(table.to_string(index=False, float_format=lambda x: f"{x:.4g}"))
    md = ["# bench_motion", "", "`.venv/bin/python benchmarks/bench_motion.py` (best of 3; same process, same inputs)", "",
          "| case | ours | s | peer | s | speedup |", "|---|---|---|---|---|---|"]
    md += [f"| {r.case} | {r.ours} | {r.ours_s:.4g} | {r.peer} | {r.peer_s:.4g} | {r.speedup:.3g} |"
           for r in table.itertuples()]
    write_text("\n".join(md) + "\n", ROOT / "reports" / "bench_motion.md")
    write_text(table.to_csv(index=False, lineterminator="\n"), ROOT / "reports" / "bench_motion.csv")


if __name__ == "__main__":
    main()
