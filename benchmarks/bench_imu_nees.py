"""Consistency of the IMU factors' information against the simulator's truth: NEES per degree of freedom.

    python benchmarks/bench_imu_nees.py

For every simulated sequence of params.yaml with an extracted IMU, pgo edges and the simulator's
truth (data/raw/<seq>/truth.parquet: true states and true biases), each edge's raw IMU is
preintegrated exactly as the graph does (pgo.integration, at the TRUE bias at t_i, so what is
left is the unit's noise, vibration and unmodelled errors) and its error against the true motion,

    e = [Log(dR^T R_i^T R_j), R_i^T (v_j - v_i - g dt) - dv, R_i^T (p_j - p_i - v_i dt - g dt^2/2) - dp],

is scored under two covariances (eq. 5): from the dataset's noise model as it is
(datasets.<name>.imu_noise) and from that model raised to the recording's in-motion densities (what
the graph uses with pgo.imu_noise: recording; imu/in_motion.py), per block (rotation 3, velocity 3, position 3: each under its marginal
covariance) and all 9. A consistent model reads near 1 (mean); > 1 is over-confident, < 1 conservative.

Where the pipeline trained networks for the sequence's dataset (models/<dataset>/<variant>/model.pt),
each one's corrected IMU is scored under its own learned densities (eq. 2, 5: what the adaptive
variants' graphs use), with no bias subtracted: the correction is meant to remove it, and what it
leaves is part of the error its covariance must cover (noise `learned:<variant>`). The graph's bias
states take a constant from it, so each network is also scored less its mean error against the
truth over the recording (`learned:<variant> less mean`).

Writes reports/bench_imu_nees.md and .csv.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))
REPORTS = ROOT / "reports"


def block_nees(e: np.ndarray, cov: np.ndarray) -> dict[str, np.ndarray]:
    out = {}
    for name, sl in (("rot", slice(0, 3)), ("vel", slice(3, 6)), ("pos", slice(6, 9)), ("all", slice(0, 9))):
        eb = e[:, sl]
        out[name] = np.einsum("ei,ei->e", eb, np.linalg.solve(cov[:, sl, sl], eb[..., None])[..., 0]) / eb.shape[1]
    return out


def main() -> None:
    import layout
    import _stage
    from bench_icp_drift import ideal_imu
    from kiss_imu import lie
    from kiss_imu.config import load_params
    from kiss_imu.imu import preintegrate_stream
    from kiss_imu.imu import in_motion_densities
    from kiss_imu.io.artifacts import write_text
    from kiss_imu.io.scans import read_imu
    from kiss_imu.model.network import infer_stream, load_model

    params = load_params(ROOT / "params.yaml")
    rows = []
    for seq, info in params.sequences.items():
        truth_file = ROOT / info.root / "truth.parquet"
        pgo_file = layout.pgo_path(params, seq)
        if not truth_file.exists() or not pgo_file.exists():
            continue
        imu = read_imu(layout.extract_dir(params, seq))
        nodes = pd.read_parquet(pgo_file)
        t = nodes["t_ns"].to_numpy(np.int64)
        truth = pd.read_parquet(truth_file)
        tt = truth["t_ns"].to_numpy(np.int64)
        k = np.searchsorted(tt, t)
        if np.any(tt[np.minimum(k, len(tt) - 1)] != t):  # scan times are not truth samples: nearest
            k = np.clip(np.searchsorted(tt, t), 1, len(tt) - 1)
            k = np.where(np.abs(tt[k - 1] - t) < np.abs(tt[k] - t), k - 1, k)
        tr = truth.iloc[k]
        R = lie.quat_to_matrix(tr[["qx", "qy", "qz", "qw"]].to_numpy(np.float64))
        p, v = tr[["x", "y", "z"]].to_numpy(np.float64), tr[["vx", "vy", "vz"]].to_numpy(np.float64)
        bias = tr[["bgx", "bgy", "bgz", "bax", "bay", "baz"]].to_numpy(np.float64)
        noise = _stage.imu_noise(params, seq)
        t_imu = imu["t_ns"].to_numpy(np.int64)
        gyro, acc = imu[["gx", "gy", "gz"]].to_numpy(np.float64), imu[["ax", "ay", "az"]].to_numpy(np.float64)
        measured = in_motion_densities(t_imu, gyro, acc, float(np.median(np.diff(t)) * 1e-9))
        models = {"model": noise}
        if measured is not None:  # what the graph uses with pgo.imu_noise: recording
            models["recording"] = noise.at_least(measured.gyro, measured.accel)
        g = np.array([0.0, 0.0, -params.pgo.gravity])
        Rit = np.swapaxes(R[:-1], 1, 2)
        streams = {name: (gyro, acc, model.eta, bias[:-1], model) for name, model in models.items()}
        true = ideal_imu(truth, t_imu, 0.0, 0.0, np.random.default_rng(0), biases=False)  # rate, specific force
        for variant in ("plain", "gmm", "supervised"):
            path = layout.model_dir(info.dataset, variant) / "model.pt"
            if path.exists():
                net, _ = load_model(path, device="cpu")
                sigma, eta = infer_stream(net, np.hstack([gyro, acc]))
                m = np.hstack([gyro, acc]) + sigma
                streams[f"learned:{variant}"] = (m[:, :3], m[:, 3:], eta, None, None)
                # Less its mean error against the truth: what the graph's bias states can take from it.
                c = m - (m - true).mean(0)
                streams[f"learned:{variant} less mean"] = (c[:, :3], c[:, 3:], eta, None, None)
        for name, (gyro_s, acc_s, eta_s, bias_s, model) in streams.items():
            pre = preintegrate_stream(t_imu, gyro_s, acc_s, t[:-1], t[1:], eta=eta_s, bias=bias_s,
                                      integration=params.pgo.integration, jacobians=False)
            dt = pre.dt_total[:, None]
            e = np.hstack([lie.so3_log(np.swapaxes(pre.dR, 1, 2) @ Rit @ R[1:]),
                           np.einsum("nij,nj->ni", Rit, v[1:] - v[:-1] - g * dt) - pre.dv,
                           np.einsum("nij,nj->ni", Rit, p[1:] - p[:-1] - v[:-1] * dt - 0.5 * g * dt * dt) - pre.dp])
            n = block_nees(e, pre.cov)
            rows.append({"sequence": seq, "role": info.role, "noise": name,
                         "gyro_density": model.gyro_noise_density if model else float("nan"),
                         "accel_density": model.accel_noise_density if model else float("nan"), "edges": len(e), "rot_mean": n["rot"].mean(),
                         "vel_mean": n["vel"].mean(), "pos_mean": n["pos"].mean(), "all_mean": n["all"].mean(),
                         "rot_median": np.median(n["rot"]), "vel_median": np.median(n["vel"])})
            print(f"{seq:24s} {name:28s} NEES/dof rot {n['rot'].mean():8.2f} vel {n['vel'].mean():8.2f} "
                  f"pos {n['pos'].mean():8.2f} all {n['all'].mean():8.2f}", flush=True)
    if not rows:
        raise SystemExit("no simulated sequence with pgo artifacts and truth.parquet: run `dvc repro pgo` first")
    df = pd.DataFrame(rows)
    md = ("# NEES per dof of the IMU factors (deltas at the true bias)\n\n"
          "noise: `model` = datasets.<name>.imu_noise as it is; `recording` = its white noise raised to the "
          "recording's in-motion densities (what the graph uses, pgo.imu_noise); `learned:<variant>` = that "
          "network's corrected IMU under its own learned densities, no bias subtracted (what the adaptive variants "
          "use); `... less mean`: that IMU less its mean error against the truth (what a constant bias state can "
          "take from it). Consistent: mean 1. Command: `.venv/bin/python benchmarks/bench_imu_nees.py`.\n\n"
          + df.to_markdown(index=False, floatfmt=".3g") + "\n")
    print(md)
    write_text(md, REPORTS / "bench_imu_nees.md")  # atomic, like every other benchmark's report
    write_text(df.to_csv(index=False), REPORTS / "bench_imu_nees.csv")


if __name__ == "__main__":
    main()
