"""Which IMU step is the default: zero-order hold (eq. 3 as printed) against the midpoint step.

For every simulated sequence of the default data (conf/dataset/sim.yaml) and the never-tuned
check configuration (conf/dataset/check.yaml, if present), the unit's IDEAL measurements (true
rate and specific force at the unit's own rate: no noise, no bias) are preintegrated between
10 Hz scan times both ways and compared with the true relative motion of each 0.1 s edge:
rotation error |Log(dR^T R_i^T R_j)|, velocity error |R_i^T (v_j - v_i - g dt) - dv|, position
error |R_i^T (p_j - p_i - v_i dt - g dt^2/2) - dp|. With an ideal IMU these are the step's own
discretisation errors, to be read beside the unit's noise over one edge (sigma sqrt(dt)).

    .venv/bin/python benchmarks/bench_integration.py

Writes reports/bench_integration.md and .csv.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import csv
import sys
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

SCAN_NS = 100_000_000


def _simulations():
    from kiss_imu.config.sim import SimulationParams

    base = yaml.safe_load((ROOT / "conf" / "simulation" / "default.yaml").read_text())
    for preset in ("sim", "check"):
        path = ROOT / "conf" / "dataset" / f"{preset}.yaml"
        if path.exists():
            seqs = yaml.safe_load(path.read_text())["simulation"]
            merged = {**base, **{k: {**base.get(k, {}), **v} for k, v in seqs.items() if k != "sequences"},
                      "sequences": seqs["sequences"]}
            yield preset, SimulationParams(**merged)


def edge_errors(sim, key: str, integration: str):
    from kiss_imu import lie
    from kiss_imu.imu import preintegrate_stream
    from kiss_imu.sim import imu_model
    from kiss_imu.sim.simulate import build, simulate_imu

    m = build(sim, key)
    imu = simulate_imu(m)
    ideal = imu_model.ideal(m.unit, imu.state.omega, imu.state.f)
    t_scan = np.arange(SCAN_NS, int(imu.t_ns[-1]) - SCAN_NS, SCAN_NS, dtype=np.int64)
    pre = preintegrate_stream(imu.t_ns, ideal.gyro, ideal.accel, t_scan[:-1], t_scan[1:], integration=integration,
                              jacobians=False)
    st = m.traj.state(t_scan * 1e-9)
    R, v, p = st.rot.as_matrix(), st.v, st.p
    g = np.array([0.0, 0.0, -9.81])
    dt = pre.dt_total[:, None]
    Rit = np.swapaxes(R[:-1], 1, 2)
    e_rot = np.linalg.norm(lie.so3_log(np.swapaxes(pre.dR, 1, 2) @ Rit @ R[1:]), axis=1)
    e_vel = np.linalg.norm(np.einsum("nij,nj->ni", Rit, v[1:] - v[:-1] - g * dt) - pre.dv, axis=1)
    e_pos = np.linalg.norm(np.einsum("nij,nj->ni", Rit, p[1:] - p[:-1] - v[:-1] * dt - 0.5 * g * dt * dt) - pre.dp,
                           axis=1)
    return m.unit, e_rot, e_vel, e_pos


def main() -> None:
    rows = []
    for preset, sim in _simulations():
        for key in sim.sequences:
            for integration in ("zoh", "midpoint"):
                unit, er, ev, ep = edge_errors(sim, key, integration)
                rows.append({"preset": preset, "sequence": key, "rate_hz": unit.rate_hz, "integration": integration,
                             "rot_mean_rad": er.mean(), "rot_p95_rad": np.percentile(er, 95),
                             "vel_mean_mps": ev.mean(), "vel_p95_mps": np.percentile(ev, 95),
                             "pos_mean_m": ep.mean(), "pos_p95_m": np.percentile(ep, 95),
                             "gyro_noise_per_edge_rad": unit.gyro_noise_density * np.sqrt(0.1),
                             "acc_noise_per_edge_mps": unit.accel_noise_density * np.sqrt(0.1)})
                print(f"{preset:6s} {key:22s} {integration:8s} rot {er.mean():.2e} vel {ev.mean():.2e} pos {ep.mean():.2e}",
                      flush=True)
    out = ROOT / "reports"
    out.mkdir(exist_ok=True)
    with open(out / "bench_integration.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = ["# IMU step: zero-order hold vs midpoint (ideal IMU, 0.1 s edges)", "",
             "Per-edge discretisation error against the simulator's true motion (mean / p95), beside the unit's "
             "white noise over one edge (density x sqrt(0.1 s)). Command: `.venv/bin/python benchmarks/bench_integration.py`.",
             "", "| preset | sequence | IMU Hz | step | rotation [rad] | velocity [m/s] | position [m] | gyro noise / edge "
             "| acc noise / edge |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['preset']} | {r['sequence']} | {r['rate_hz']:.0f} | {r['integration']} | "
                     f"{r['rot_mean_rad']:.2e} / {r['rot_p95_rad']:.2e} | {r['vel_mean_mps']:.2e} / {r['vel_p95_mps']:.2e} | "
                     f"{r['pos_mean_m']:.2e} / {r['pos_p95_m']:.2e} | {r['gyro_noise_per_edge_rad']:.1e} | "
                     f"{r['acc_noise_per_edge_mps']:.1e} |")
    (out / "bench_integration.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'bench_integration.md'}")


if __name__ == "__main__":
    main()
