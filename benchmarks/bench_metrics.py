"""Benchmark the evaluation metrics side by side: our APE vs evo's on the same TUM files, and the
RPE protocol's integration (kiss_imu.imu preintegrate + propagate, what the metrics use) vs an
independent step-by-step numpy integrator (tests/deadreckon_reference.py) on the same intervals.

Run: .venv/bin/python benchmarks/bench_metrics.py  -> prints a table, writes reports/bench_metrics.{md,csv}
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from deadreckon_reference import dead_reckon  # noqa: E402  (test oracle)
from kiss_imu.eval.evo_check import evo_ape
from kiss_imu.eval.metrics import Trajectory, ape, cut_intervals
from kiss_imu.imu import cut_intervals as imu_cut, preintegrate, propagate
from kiss_imu.io.artifacts import write_text
from kiss_imu.io.tum import read_tum, write_tum

REPORTS = Path(__file__).resolve().parent.parent / "reports"


def best_of(fn, repeats=3):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main() -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in (1_000, 10_000, 50_000):
            t = np.arange(n, dtype=np.int64) * 10_000_000
            s = t * 1e-9
            xyz = np.c_[np.cos(0.05 * s) * 20, np.sin(0.05 * s) * 20, 0.01 * s]
            q = Rotation.from_euler("z", 0.05 * s[:, None]).as_quat()
            est = xyz + rng.normal(scale=0.05, size=xyz.shape) + 1e-4 * s[:, None]
            write_tum(Path(tmp) / "gt.tum", t, xyz, q)
            write_tum(Path(tmp) / "est.tum", t + 1_000_000, est, q)
            for align in ("origin", "se3"):
                def ours():
                    gt = Trajectory(*read_tum(Path(tmp) / "gt.tum"), name="gt")
                    e = Trajectory(*read_tum(Path(tmp) / "est.tum"), name="est")
                    return ape(gt, e, align, 0.01)
                t_ours, a_ours = best_of(ours)
                t_evo, a_evo = best_of(lambda: evo_ape(Path(tmp) / "gt.tum", Path(tmp) / "est.tum", align, 0.01))
                rows.append({"case": f"APE {align}, {n} poses (incl. file reading)", "ours_s": t_ours,
                             "peer": "evo 1.38.1", "peer_s": t_evo, "ratio_peer_over_ours": t_evo / t_ours,
                             "agreement": f"abs diff {abs(a_ours - a_evo):.1e} m"})
        # RPE protocol: 0.2 s intervals over 200 Hz IMU
        for seconds in (60, 600):
            m = seconds * 200
            t = np.arange(m + 1, dtype=np.int64) * 5_000_000
            gyro = rng.normal(scale=0.3, size=(m + 1, 3))
            acc = rng.normal(scale=1.0, size=(m + 1, 3)) + [0, 0, 9.81]
            iv = cut_intervals(t, 0.2, 0.05)
            B = len(iv.start)
            R0 = np.tile(np.eye(3), (B, 1, 1))
            v0, p0 = np.zeros((B, 3)), np.zeros((B, 3))
            g = np.array([0, 0, -9.81])
            t_peer, (_, _, p_peer) = best_of(lambda: dead_reckon(t, gyro, acc, iv.start, iv.end, R0, v0, p0, g))

            def ours():
                c = imu_cut(t, t[iv.start], t[iv.end])
                pre = preintegrate(c.gather(gyro), c.gather(acc), c.dt, c.mask)
                return propagate(R0, v0, p0, pre, tuple(g))
            t_ours, (_, _, p_ours) = best_of(ours)
            rows.append({"case": f"RPE integration, {B} intervals of 0.2 s ({seconds} s at 200 Hz)",
                         "ours_s": t_ours, "peer": "numpy step-by-step reference", "peer_s": t_peer,
                         "ratio_peer_over_ours": t_peer / t_ours,
                         "agreement": f"max abs dp {np.abs(p_ours.numpy() - p_peer).max():.1e} m"})
    cols = ["case", "ours_s", "peer", "peer_s", "ratio_peer_over_ours", "agreement"]
    md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        md.append("| " + " | ".join(f"{r[c]:.4f}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
    header = (f"# bench_metrics\n\nMachine: 2 shared CPU cores, torch threads 1, best of 3. "
              f"Command: `.venv/bin/python benchmarks/bench_metrics.py`. Python {sys.version.split()[0]}.\n\n")
    text = header + "\n".join(md) + "\n"
    print(text)
    write_text(text, REPORTS / "bench_metrics.md")
    csv = ",".join(cols) + "\n" + "".join(",".join(f'"{r[c]}"' if isinstance(r[c], str) else repr(float(r[c]))
                                                   for c in cols) + "\n" for r in rows)
    write_text(csv, REPORTS / "bench_metrics.csv")


if __name__ == "__main__":
    main()
