"""Peak memory and time of the evaluate stage's graph (solve_sequence) against recording length.

    .venv/bin/python benchmarks/bench_fusion_memory.py [--minutes 1 5 30]

For each length, a simulated quadruped recording (the default data's trotting platform and its
100 Hz Ouster IMU with the unit's full error model: conf/dataset/sim.yaml's quadruped_train with
its duration replaced; no LiDAR is ray-cast: the ICP edges are the true 10 Hz relative poses with
1 cm / 1 mrad noise and a matching information) is fused the way evaluate fuses the baseline
(bias states, midpoint preintegration in chunks, variance-component estimation). Each length runs
in a fresh process whose peak RSS is VmHWM from /proc/self/status; "peak over inputs" is that peak
minus the RSS once the inputs are built. The point: the preintegration is chunked, so the peak
grows with the graph's own arrays (about linear, a few kB per node), not with 0.2 MB per edge.

Writes reports/bench_fusion_memory.md and .csv.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import csv
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
SCAN_NS = 100_000_000


def _status_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/self/status (Linux only)")


def _inputs(minutes: float):
    from kiss_imu import lie
    from kiss_imu.graph.sequence import Edges
    from kiss_imu.information import ImuNoise
    from kiss_imu.sim import imu_model
    from kiss_imu.sim.simulate import _IMU, _TRAJ, _TURN_ON, stream
    from kiss_imu.sim.terrain import Terrain
    from kiss_imu.sim.trajectory import Motion, Trajectory
    from simconf import default_simulation

    sim = default_simulation()
    seq = sim.sequences["quadruped_train"].model_copy(update={"duration_s": 60.0 * minutes})
    plat, unit = sim.platforms[seq.platform], sim.units[seq.unit]
    terrain = Terrain.random(stream(seq.seed, 0), 0.4, 40.0, 0.05)
    traj = Trajectory(Motion.resolve(plat, seq.motion), seq.duration_s, seq.rest_s, terrain, stream(seq.seed, _TRAJ))
    t_ns = (np.arange(int(seq.duration_s * unit.rate_hz) + 1, dtype=np.int64) * 1_000_000_000
            / unit.rate_hz).round().astype(np.int64)
    st = traj.state(t_ns / 1e9)
    vib = imu_model.Vibration(plat.vibration_hz, plat.vibration_acc, plat.vibration_gyro)
    out = imu_model.measure(unit, imu_model.realise_unit(unit, stream(seq.seed, _TURN_ON)), st.t, st.omega, st.f,
                            st.envelope, vib, stream(seq.seed, _IMU))
    t_scan = np.arange(SCAN_NS, int(t_ns[-1]) - SCAN_NS, SCAN_NS, dtype=np.int64)
    s = traj.state(t_scan * 1e-9)
    T = np.tile(np.eye(4), (len(t_scan), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = s.rot.as_matrix(), s.p
    rng = np.random.default_rng(0)
    sig = np.r_[[1e-3] * 3, [1e-2] * 3]
    Z = np.linalg.inv(T[:-1]) @ T[1:] @ lie.se3_exp(rng.normal(size=(len(T) - 1, 6)) * sig)
    info = np.broadcast_to(np.diag(sig ** -2.0), (len(Z), 6, 6)).copy()
    edges = Edges(t_scan[:-1], t_scan[1:], Z, np.full(len(Z), 0.8), np.ones(len(Z), bool), info)
    noise = ImuNoise(unit.gyro_noise_density, unit.gyro_bias_walk, unit.accel_noise_density, unit.accel_bias_walk,
                     float(np.hypot(unit.gyro_bias_fixed_std, unit.gyro_bias_seq_std)),
                     float(np.hypot(unit.accel_bias_fixed_std, unit.accel_bias_seq_std)))
    return t_ns, out.gyro, out.accel, edges, noise


def _run(minutes: float, queue) -> None:
    from kiss_imu.graph.sequence import Solver, Weights, solve_sequence

    t_ns, gyro, acc, edges, noise = _inputs(minutes)
    base = _status_kb("VmRSS")
    t0 = time.perf_counter()
    res = solve_sequence(t_ns, gyro, acc, edges, noise, Weights("fixed"), solver=Solver())
    queue.put({"minutes": minutes, "edges": len(edges), "seconds": time.perf_counter() - t0,
               "peak_mb": _status_kb("VmHWM") / 1024, "peak_over_inputs_mb": (_status_kb("VmHWM") - base) / 1024,
               "converged": res.converged})


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, nargs="+", default=[1.0, 5.0, 30.0])
    args = ap.parse_args()
    ctx = mp.get_context("spawn")
    rows = []
    for m in args.minutes:
        q = ctx.Queue()
        p = ctx.Process(target=_run, args=(m, q))
        p.start()
        row = q.get()
        p.join()
        rows.append(row)
        print(f"{m:5.1f} min: {row['edges']} edges, {row['seconds']:.1f} s, peak {row['peak_mb']:.0f} MB "
              f"({row['peak_over_inputs_mb']:.0f} MB over the inputs), converged {row['converged']}", flush=True)
    out = ROOT / "reports"
    out.mkdir(exist_ok=True)
    with open(out / "bench_fusion_memory.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = ["# Fusion (evaluate's graph) against recording length", "",
             "Command: `.venv/bin/python benchmarks/bench_fusion_memory.py`. Simulated quadruped, 100 Hz IMU, "
             "10 Hz edges; one fresh process per length.", "",
             "| minutes | edges | solve s | peak RSS MB | peak over inputs MB | MB per 1k edges | converged |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['minutes']:g} | {r['edges']} | {r['seconds']:.1f} | {r['peak_mb']:.0f} | "
                     f"{r['peak_over_inputs_mb']:.0f} | {1000 * r['peak_over_inputs_mb'] / r['edges']:.1f} | "
                     f"{r['converged']} |")
    (out / "bench_fusion_memory.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
