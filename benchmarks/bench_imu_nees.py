"""Consistency of the IMU factors' information against the simulator's truth: NEES per degree of freedom.

    python benchmarks/bench_imu_nees.py

For every simulated sequence of params.yaml with an extracted IMU, pgo edges and the simulator's
truth (data/raw/<seq>/truth.parquet: true states and true biases), each edge's raw IMU is
preintegrated exactly as the graph does (pgo.integration, at the TRUE bias at t_i, so what is
left is the unit's noise, vibration and unmodelled errors) and its error against the true motion,

    e = [Log(dR^T R_i^T R_j), R_i^T (v_j - v_i - g dt) - dv, R_i^T (p_j - p_i - v_i dt - g dt^2/2) - dp],

is scored under two covariances (eq. 5). The true bias is the one a bias state sees
(the extract stage's bias_truth.parquet, io/bias_truth.py, as in the report's bias claim): the additive bias plus the
g-sensitivity and the accelerometer's scale and misalignment acting on gravity at the recording's mean
attitude, a constant no graph can tell from a bias (on the check preset's quadruped the g-sensitivity
alone is 3.8 mrad/s, which over 5 s would read as rotation error). The covariances: from the
dataset's noise model as it is (datasets.<name>.imu_noise) and from that model raised to the
recording's in-motion densities (what
the graph uses with pgo.imu_noise: recording; imu/in_motion.py), per block (rotation 3, velocity 3, position 3: each under its marginal
covariance) and all 9. A consistent model reads near 1 (mean); > 1 is over-confident, < 1 conservative.

Where the pipeline trained networks for the sequence's dataset (models/<dataset>/<variant>/model.pt),
each one's corrected IMU is scored under its own learned densities (eq. 2, 5: what the adaptive
variants' graphs use), with no bias subtracted: the correction is meant to remove it, and what it
leaves is part of the error its covariance must cover (noise `learned:<variant>`). The graph's bias
states take a constant from it, so each network is also scored less its mean error against the
truth over the recording (`learned:<variant> less mean`).

Over longer horizons (`--horizons`, seconds; default one edge, 1 s and 5 s) the same windows of
consecutive edges are preintegrated whole, each at the true bias at its start: what the white-noise
model says the unit errs by over seconds, against what it does (the ICP side of the same question is
benchmarks/bench_chain_nees.py).

Writes reports/bench_imu_nees.md and .csv.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))


def block_nees(e: np.ndarray, cov: np.ndarray) -> dict[str, np.ndarray]:
    out = {}
    for name, sl in (("rot", slice(0, 3)), ("vel", slice(3, 6)), ("pos", slice(6, 9)), ("all", slice(0, 9))):
        eb = e[:, sl]
        out[name] = np.einsum("ei,ei->e", eb, np.linalg.solve(cov[:, sl, sl], eb[..., None])[..., 0]) / eb.shape[1]
    return out


HORIZONS_S = (0.1, 1.0, 5.0)
STARTS_PER_HORIZON = 5  # window starts per horizon length, as in bench_chain_nees.py


def window_starts(n_nodes: int, H: int) -> np.ndarray:
    """First node of every window of H edges: all of them for one edge, else H // STARTS_PER_HORIZON apart."""
    return np.arange(0, n_nodes - H, 1 if H == 1 else max(1, H // STARTS_PER_HORIZON))


def window_errors(R: np.ndarray, v: np.ndarray, p: np.ndarray, a: np.ndarray, b: np.ndarray, pre,
                  gravity: float) -> np.ndarray:
    """(W, 9) error of the preintegrated deltas `pre` over nodes a -> b against the true states (R, v, p):
    [Log(dR^T R_a^T R_b), R_a^T (v_b - v_a - g T) - dv, R_a^T (p_b - p_a - v_a T - g T^2 / 2) - dp]."""
    from kiss_imu import lie

    g = np.array([0.0, 0.0, -gravity])
    Rat, T = np.swapaxes(R[a], 1, 2), pre.dt_total[:, None]
    return np.hstack([lie.so3_log(np.swapaxes(pre.dR, 1, 2) @ Rat @ R[b]),
                      np.einsum("nij,nj->ni", Rat, v[b] - v[a] - g * T) - pre.dv,
                      np.einsum("nij,nj->ni", Rat, p[b] - p[a] - v[a] * T - 0.5 * g * T * T) - pre.dp])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--horizons", nargs="*", type=float, default=list(HORIZONS_S),
                    help="window lengths, s (rounded to whole edges; one edge at least)")
    args = ap.parse_args()
    import layout
    import _stage
    from bench_icp_drift import ideal_imu
    from kiss_imu import lie
    from kiss_imu.config import load_params
    from kiss_imu.imu import preintegrate_stream
    from kiss_imu.imu import in_motion_densities
    from bench_icp_drift import publish
    from kiss_imu.io.bias_truth import ACCEL_BIAS_COLUMNS, BIAS_TRUTH_FILE, GYRO_BIAS_COLUMNS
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
        # the extract stage's copy of the truth's biases, as a bias state sees them (one row per truth sample)
        effective = pd.read_parquet(layout.extract_dir(params, seq) / BIAS_TRUTH_FILE)
        if not np.array_equal(effective["t_ns"].to_numpy(np.int64), tt):
            raise SystemExit(f"{seq}: {BIAS_TRUTH_FILE} and {truth_file} disagree in their sample times: run `dvc repro extract`")
        bias = effective.iloc[k][GYRO_BIAS_COLUMNS + ACCEL_BIAS_COLUMNS].to_numpy(np.float64)
        noise = _stage.imu_noise(params, seq)
        t_imu = imu["t_ns"].to_numpy(np.int64)
        gyro, acc = imu[["gx", "gy", "gz"]].to_numpy(np.float64), imu[["ax", "ay", "az"]].to_numpy(np.float64)
        measured = in_motion_densities(t_imu, gyro, acc, float(np.median(np.diff(t)) * 1e-9))
        models = {"model": noise}
        if measured is not None:  # what the graph uses with pgo.imu_noise: recording
            models["recording"] = noise.at_least(measured.gyro, measured.accel)
        streams = {name: (gyro, acc, model.eta, bias, model) for name, model in models.items()}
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
        dt_edge = float(np.median(np.diff(t))) * 1e-9
        for H in sorted({max(1, int(round(h / dt_edge))) for h in args.horizons}):
            a = window_starts(len(t), H)
            for name, (gyro_s, acc_s, eta_s, bias_s, model) in streams.items():
                pre = preintegrate_stream(t_imu, gyro_s, acc_s, t[a], t[a + H], eta=eta_s,
                                          bias=None if bias_s is None else bias_s[a],
                                          integration=params.pgo.integration, jacobians=False)
                e = window_errors(R, v, p, a, a + H, pre, params.pgo.gravity)
                n = block_nees(e, pre.cov)
                rows.append({"sequence": seq, "role": info.role, "horizon_s": H * dt_edge, "noise": name,
                             "gyro_density": model.gyro_noise_density if model else float("nan"),
                             "accel_density": model.accel_noise_density if model else float("nan"), "windows": len(e),
                             "rot_mean": n["rot"].mean(), "vel_mean": n["vel"].mean(), "pos_mean": n["pos"].mean(),
                             "all_mean": n["all"].mean(), "rot_median": np.median(n["rot"]),
                             "vel_median": np.median(n["vel"]),
                             "rot_rms_mrad": 1e3 * float(np.sqrt((e[:, :3] ** 2).sum(1).mean())),
                             "rot_model_rms_mrad": 1e3 * float(np.sqrt(np.trace(pre.cov[:, :3, :3], axis1=1, axis2=2).mean()))})
                print(f"{seq:24s} {H * dt_edge:5.1f} s {name:28s} NEES/dof rot {n['rot'].mean():8.2f} "
                      f"vel {n['vel'].mean():8.2f} pos {n['pos'].mean():8.2f} all {n['all'].mean():8.2f}", flush=True)
    if not rows:
        raise SystemExit("no simulated sequence with pgo artifacts and truth.parquet: run `dvc repro pgo` first")
    df = pd.DataFrame(rows)
    md = ("# NEES per dof of the IMU factors (deltas at the true bias)\n\n"
          "noise: `model` = datasets.<name>.imu_noise as it is; `recording` = its white noise raised to the "
          "recording's in-motion densities (what the graph uses, pgo.imu_noise); `learned:<variant>` = that "
          "network's corrected IMU under its own learned densities, no bias subtracted (what the adaptive variants "
          "use); `... less mean`: that IMU less its mean error against the truth (what a constant bias state can "
          "take from it). horizon_s: the window, whole edges preintegrated at the true bias at its start; windows: "
          "how many; rot_rms_mrad / rot_model_rms_mrad: the rotation error's rms and the model's sqrt(trace). "
          "Consistent: mean 1.\n\n" + df.to_markdown(index=False, floatfmt=".3g"))
    publish("bench_imu_nees", md, df, "--horizons " + " ".join(f"{h:g}" for h in args.horizons))


if __name__ == "__main__":
    main()
