"""How the ICP edges' errors add up along the chain, against the pose graph's model of them.

    .venv/bin/python benchmarks/bench_icp_drift.py [--sequences A B ...] [--seed 0]   # after `dvc repro`

Needs ground truth; nothing here feeds back into a default. Per sequence with refined edges
(data/refine/icp/...) and ground truth, rotation and translation apart:

- truth: each usable edge's error eps = Log(T_est^-1 T_gt), whitened with the edge's own
  registration information (as graph/scan_errors.py whitens residuals), and the variance of a
  sum of L consecutive errors over L times one edge's, `V(L) / (L s)`. Independent edges read 1
  at every L; the graph's scan-error model with an edge share f reads `f + (1 - f) / L`, so the
  value at long L is the share of the edge variance that drifts. `lag1` is the lag-one correlation
  that the graph's split reads from its residuals.
- model: the baseline graph (evaluate's `baseline`, the pgo section's settings) solved on these
  edges, and the whitened variances it ends with: the edge (drift) component `s_w` and the scan
  component `s_n` (its variance factors), and `drift_ratio = s_w / (V(L_max) / L_max)`, how far the
  graph's drift per edge is from the truth's at the longest L (> 1: the graph believes the chain
  drifts more than it does).
- APE (first pose aligned, m) of the LiDAR-only chain and of that graph, on five sets of edges,
  graphs or IMUs (the recording's IMU unless said):
  - real: the recording's edges;
  - model: synthetic edges that fit the graph's model exactly, the ground-truth poses with white
    scan errors and random-walk edge errors drawn at the variances the graph ended with (its 6x6
    registration informations scaled by its factors). Where the graph wins here and loses on the
    real edges, the loss is in how the real errors differ from the model, not in the IMU or the
    solver;
  - local: the ground truth with the chain's own pose errors less their running mean over 2 s, a
    chain that cannot drift, with the real local errors. Any drift the graph shows here comes from
    the IMU, let in by the drift the graph believes the chain has, or from local errors the graph
    turns into drift;
  - gyro_off: the real edges, the IMU factors' rotation information times 1e-3, so the attitude
    follows the ICP edges rather than the gyro;
  - ideal_imu: the real edges with an IMU that is exactly its noise model (the simulator's true
    rate and specific force plus its true biases, white noise at the model's densities), where
    data/raw/<seq>/truth.parquet has them. Where the graph wins here and loses with the real IMU,
    the loss is the unit's error beyond its model;
  - noise_free_imu: the real edges with the simulator's true rate and specific force alone (no
    bias, no noise, no scale error), the best IMU a network could make;
  - true_attitude (no graph): the real edges' translations chained with the true attitude,
    p_k+1 = p_k + R_gt,k t_k. It is what the ICP translations give once the attitude is exact.
    Where it is above the chain, the chain's own attitude error cancels part of its translation
    error, and a graph that corrects the attitude from the IMU loses that cancellation.

Writes reports/bench_icp_drift.md and .csv (docs/math.md, 'Scan errors').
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

LAGS = (1, 2, 5, 10, 20, 50)
LOCAL_S = 2.0  # the running mean that separates the chain's drift from its local errors
GYRO_OFF = 1e-3  # w_rot of the graph whose attitude follows the ICP edges, not the gyro
AXES = (("rot", slice(0, 3)), ("trans", slice(3, 6)))


def sum_variance_ratios(w: np.ndarray, lags=LAGS) -> dict[int, float]:
    """{L: V(L) / (L s)}: mean squared sum of L consecutive rows over L times the mean squared row."""
    c = np.cumsum(np.vstack([np.zeros((1, w.shape[1])), w]), axis=0)
    s = float((w * w).sum(1).mean())
    return {L: float(((c[L:] - c[:-L]) ** 2).sum(1).mean() / (L * s)) for L in lags if L < len(w)}


def model_edges(T_nodes: np.ndarray, cov_scan: np.ndarray, cov_edge: np.ndarray, rng, drift=None) -> np.ndarray:
    """(E, 4, 4) edges that fit the graph's scan-error model: P_j = T_j Exp(n_j), n_j ~ N(0, cov_scan[j])
    (n_0 = 0: the first scan starts the map), Z = P_i^-1 P_j Exp(w), w ~ N(0, cov_edge[e]); with
    drift = (cov (E, 3, 3), rho) the graph found persistent errors, and w's translation also carries
    d_e = rho d_e-1 + u_e, d_0 ~ N(0, cov[0]), u_e ~ N(0, (1 - rho^2) cov[e]) (pgo.icp_drift)."""
    from kiss_imu import lie
    from kiss_imu.lidar.transforms import invert

    def draw(cov):
        return np.einsum("eab,eb->ea", np.linalg.cholesky(cov), rng.standard_normal((len(cov), cov.shape[1])))

    n = draw(cov_scan)
    n[0] = 0.0
    P = T_nodes @ np.asarray(lie.se3_exp(n))
    w = draw(cov_edge)
    if drift is not None:
        cov_d, rho = drift
        u = draw(cov_d)
        d = np.empty_like(u)
        d[0] = u[0]
        for e in range(1, len(u)):
            d[e] = rho * d[e - 1] + np.sqrt(1.0 - rho ** 2) * u[e]
        w[:, 3:] += d
    return invert(P[:-1]) @ P[1:] @ np.asarray(lie.se3_exp(w))


def local_error_edges(T_gt: np.ndarray, T_chain: np.ndarray, window: float) -> np.ndarray:
    """(E, 4, 4) edges whose chain is the ground truth with only the local part of the chain's error:
    x_k = Log(G_k^-1 C_k) (both relative to their first pose), less its running mean over `window`
    nodes (edges repeated at the ends), P_k = G_k Exp(x_k - mean)."""
    from kiss_imu import lie
    from kiss_imu.lidar.transforms import invert

    G = invert(T_gt[:1]) @ T_gt
    C = invert(T_chain[:1]) @ T_chain
    x = np.asarray(lie.se3_log(invert(G) @ C))
    W = max(1, int(round(window)))
    pad = np.pad(x, ((W // 2, W - 1 - W // 2), (0, 0)), mode="edge")
    c = np.cumsum(np.vstack([np.zeros((1, 6)), pad]), axis=0)
    P = G @ np.asarray(lie.se3_exp(x - (c[W:] - c[:-W]) / W))
    return invert(P[:-1]) @ P[1:]


TRUTH_IMU = ["wx", "wy", "wz", "fx", "fy", "fz", "bgx", "bgy", "bgz", "bax", "bay", "baz"]


def ideal_imu(truth: pd.DataFrame, t_imu_ns: np.ndarray, gyro_density: float, accel_density: float,
              rng, biases: bool = True) -> np.ndarray:
    """(N, 6) an IMU that is exactly its noise model: the simulator's true rate and specific force
    plus its true biases at the recording's sample times, and white noise at the model's densities
    (densities 0 and biases False: the true motion alone)."""
    t = truth["t_ns"].to_numpy(np.int64)
    x = np.stack([np.interp(t_imu_ns, t, truth[c].to_numpy(np.float64)) for c in TRUTH_IMU], axis=1)
    rate = 1e9 / float(np.median(np.diff(t_imu_ns)))
    white = rng.standard_normal((len(t_imu_ns), 6)) * np.sqrt(rate) * np.repeat([gyro_density, accel_density], 3)
    return x[:, :6] + (x[:, 6:] if biases else 0.0) + white


def _ape(gt, t_ns, R, p, max_diff_s: float) -> float:
    from scipy.spatial.transform import Rotation

    from kiss_imu.eval.metrics import Trajectory, ape_errors
    return ape_errors(gt, Trajectory(t_ns, p, Rotation.from_matrix(R).as_quat(), "est"), "origin", max_diff_s).mean


def _solve_and_chain(params, seq, t_imu, imu, edges, noise, w_rot: float | None = None):
    """(baseline SequenceResult, LiDAR-only chain) of one set of edges, as the evaluate stage builds them;
    w_rot: another multiplier on the IMU factors' rotation information."""
    from dataclasses import replace

    from kiss_imu.eval.lidar_only import lidar_only, start_attitude
    from kiss_imu.eval.variants import solver_for, weights_for
    from kiss_imu.graph.sequence import solve_sequence

    from kiss_imu.imu import covered_span

    g = params.pgo
    w = weights_for("fixed", params)
    edges = edges.subset(covered_span(t_imu, edges.t_i_ns, edges.t_j_ns, seq))  # as the graphs and evaluate trim
    res = solve_sequence(t_imu, imu[:, :3], imu[:, 3:], edges, noise, w if w_rot is None else replace(w, w_rot=w_rot),
                         solver=solver_for(params), source=seq)
    R0 = start_attitude(t_imu, imu[:, :3], imu[:, 3:], edges.t_i_ns, edges.t_j_ns, edges.T, edges.in_graph,
                        g.gravity, g.init_duration, g.static_speed, g.static_rate, g.integration)
    return res, lidar_only(edges.t_i_ns, edges.t_j_ns, edges.T, edges.ok, R0, None)


def sequence_rows(params, seq: str, seed: int) -> list[dict]:
    import _stage
    import evaluate as ev
    import layout
    from dataclasses import replace

    from kiss_imu.eval.metrics import ground_truth_states
    from kiss_imu.eval.lidar_only import chain_poses
    from kiss_imu.graph.scan_errors import _whitened
    from kiss_imu.graph.sequence import _block_scaled
    from kiss_imu.graph.variance import scale_vector

    t_imu, imu, edges, gt = ev.sequence_inputs(params, seq)
    if gt is None or edges.info is None:
        return []
    noise, max_diff = _stage.imu_noise(params, seq), params.evaluate.max_time_diff_s
    res, chain = _solve_and_chain(params, seq, t_imu, imu, edges, noise)
    sc = res.summary
    if "scan_split" not in sc:  # pgo.icp_errors: edge
        return []
    # per-row variance factors (the rotation's groups may split it: pgo.icp_rotation_groups)
    factors = {k[len("variance_scale_"):]: v for k, v in sc.items() if k.startswith("variance_scale_")}
    groups = [(a, np.array(rows)) for a, rows in sc["variance_groups"].items()]
    scale = {pre: scale_vector(factors, pre, groups) for pre in ("icp", "scan")}
    # truth: the errors of the edges the graph uses, whitened with their registration information
    gt_nodes = ground_truth_states(gt, edges.t_nodes)
    T_gt = np.tile(np.eye(4), (len(edges.t_nodes), 1, 1))
    T_gt[:, :3, :3], T_gt[:, :3, 3] = gt_nodes.R, gt_nodes.p
    from kiss_imu import lie
    from kiss_imu.lidar.transforms import invert
    use = edges.in_graph & np.isfinite(edges.info).all((1, 2))
    eps = np.asarray(lie.se3_log(invert(edges.T) @ invert(T_gt[:-1]) @ T_gt[1:]))
    rows = []
    for name, blk in AXES:
        w = _whitened(eps[use], edges.info[use], blk)  # as the graph whitens its residuals
        ratios = sum_variance_ratios(w)
        s = float((w * w).mean())
        L_max = max(ratios)
        a, b = w[:-1], w[1:]
        rows.append({"sequence": seq, "block": name, "edges": int(use.sum()), "s_truth": s,
                     "lag1_truth": float((a * b).sum() / (0.5 * ((a * a).sum() + (b * b).sum()))),
                     **{f"V{L}/Ls": r for L, r in ratios.items()},
                     "s_w_model": float(scale["icp"][blk].mean()), "s_n_model": float(scale["scan"][blk].mean()),
                     "lag1_model": sc["scan_split"][name]["lag1"],
                     "drift_ratio": float(scale["icp"][blk].mean()) / (ratios[L_max] * s)})
    # synthetic edges at the graph's own final variances
    cov = np.linalg.inv(np.where(use[:, None, None], edges.info, np.eye(6)))
    pg = params.pgo  # edges without an information: the graph's fallback sigmas
    cov[~use] = np.diag(np.repeat([pg.icp_fallback_sigma_rot ** 2, pg.icp_fallback_sigma_trans ** 2], 3))
    cov_edge = _block_scaled(cov, 1.0 / scale["icp"])
    cov_scan = _block_scaled(np.concatenate([cov[:1], cov]), 1.0 / scale["scan"])
    drift = None
    if "drift_trans" in factors:  # the graph found persistent errors: the model edges carry them too
        drift = (cov[:, 3:, 3:] * factors["drift_trans"], sc["drift"]["rho"])  # as graph/scan_errors.drift_information
    synth = replace(edges, T=model_edges(T_gt, cov_scan, cov_edge, np.random.default_rng(seed), drift))
    res_s, chain_s = _solve_and_chain(params, seq, t_imu, imu, synth, noise)
    # the real errors without their drift: the chain's own pose errors, less their running mean over
    # LOCAL_S, put back on the ground truth (a chain that cannot drift, with the real local errors)
    local = replace(edges, T=local_error_edges(T_gt, chain_poses(edges.T), LOCAL_S / np.median(
        (edges.t_j_ns - edges.t_i_ns) * 1e-9)))
    res_l, chain_l = _solve_and_chain(params, seq, t_imu, imu, local, noise)
    res_g, _ = _solve_and_chain(params, seq, t_imu, imu, edges, noise, w_rot=GYRO_OFF)
    truth_file = layout.raw_dir(seq) / "truth.parquet"  # the simulator's, where the sequence is simulated
    ape_ideal = ape_noise_free = float("nan")
    if truth_file.exists():
        truth = pd.read_parquet(truth_file)
        if set(TRUTH_IMU) <= set(truth.columns):
            imu_i = ideal_imu(truth, t_imu, noise.gyro_noise_density, noise.accel_noise_density,
                              np.random.default_rng(seed))
            res_i, _ = _solve_and_chain(params, seq, t_imu, imu_i, edges, noise)
            ape_ideal = _ape(gt, res_i.t_ns, res_i.R, res_i.p, max_diff)
            imu_f = ideal_imu(truth, t_imu, 0.0, 0.0, np.random.default_rng(seed), biases=False)
            res_f, _ = _solve_and_chain(params, seq, t_imu, imu_f, edges, noise)
            ape_noise_free = _ape(gt, res_f.t_ns, res_f.R, res_f.p, max_diff)
    p_true_att = gt_nodes.p[0] + np.vstack([np.zeros((1, 3)), np.cumsum(
        np.einsum("nij,nj->ni", gt_nodes.R[:-1], edges.T[:, :3, 3]), axis=0)])
    apes = {"ape_chain_real_m": _ape(gt, chain.t_ns, chain.R, chain.p, max_diff),
            "ape_graph_real_m": _ape(gt, res.t_ns, res.R, res.p, max_diff),
            "ape_graph_real_gyro_off_m": _ape(gt, res_g.t_ns, res_g.R, res_g.p, max_diff),
            "ape_graph_real_ideal_imu_m": ape_ideal,
            "ape_graph_real_noise_free_imu_m": ape_noise_free,
            "ape_true_attitude_m": _ape(gt, edges.t_nodes, gt_nodes.R, p_true_att, max_diff),
            "ape_chain_model_m": _ape(gt, chain_s.t_ns, chain_s.R, chain_s.p, max_diff),
            "ape_graph_model_m": _ape(gt, res_s.t_ns, res_s.R, res_s.p, max_diff),
            "ape_chain_local_m": _ape(gt, chain_l.t_ns, chain_l.R, chain_l.p, max_diff),
            "ape_graph_local_m": _ape(gt, res_l.t_ns, res_l.R, res_l.p, max_diff)}
    return [{**r, **apes} for r in rows]


def publish(name: str, md: str, frame, args: str = "") -> None:
    """Print the benchmark's markdown with its reproduce line (`args`: the command-line arguments it
    ran with) and write it and `frame` as reports/<name>.md and .csv; the benchmarks share it."""
    from kiss_imu.io.artifacts import write_text

    md += f"\n\nReproduce: `.venv/bin/python benchmarks/{name}.py{' ' + args if args else ''}`\n"
    print(md)
    write_text(md, ROOT / "reports" / f"{name}.md")
    write_text(frame.to_csv(index=False), ROOT / "reports" / f"{name}.csv")


def rows_per_sequence(keys, rows_of, missing: str) -> pd.DataFrame:
    """The rows rows_of(key) gives for every sequence key, as one frame (progress on stderr); a clear
    exit naming what is `missing` where no sequence gave any. The ground-truth benchmarks share it."""
    rows = []
    for k in keys:
        print(f"{k} ...", file=sys.stderr, flush=True)
        rows += rows_of(k)
    if not rows:
        raise SystemExit(f"no sequence with {missing}: run `dvc repro` first")
    return pd.DataFrame(rows)


def params_and_sequences(given: list[str] | None, default=None):
    """(params of params.yaml, the sequence keys to run: `given` or default(params), else all), with a clear
    error for a key params.yaml lacks; the ground-truth benchmarks share it."""
    from kiss_imu.config import load_params

    params = load_params(ROOT / "params.yaml")
    keys = given or (default(params) if default else list(params.sequences))
    unknown = [k for k in keys if k not in params.sequences]
    if unknown:
        raise SystemExit(f"--sequences {unknown}: not in params.yaml (it has {list(params.sequences)})")
    return params, keys


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sequences", nargs="*", help="sequence keys of params.yaml (default: all with ground truth)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the synthetic edges' errors")
    args = ap.parse_args()

    params, keys = params_and_sequences(args.sequences)
    rows = []
    for k in keys:
        print(f"{k} ...", file=sys.stderr, flush=True)
        rows += sequence_rows(params, k, args.seed)
    if not rows:
        raise SystemExit("no sequence with ground truth, refined edges with information and pgo.icp_errors: scan: "
                         "run `dvc repro` first")
    df = pd.DataFrame(rows)
    truth = df[["sequence", "block", "edges", "s_truth", "lag1_truth"] + [c for c in df if c.startswith("V")]
               + ["lag1_model", "s_w_model", "s_n_model", "drift_ratio"]]
    ape = df[df.block == "rot"][["sequence"] + [c for c in df if c.startswith("ape_")]]
    md = ("# ICP edge errors along the chain against the pose graph's scan-error model\n\n"
          "Whitened with each edge's registration information. V(L)/Ls: variance of a sum of L edges' errors over "
          "L times one edge's (independent edges 1; the model f + (1 - f)/L). s_w / s_n: the graph's edge (drift) "
          "and scan variances at the end of its variance estimation; drift_ratio: s_w over the truth's drift per "
          "edge at the longest L.\n\n" + truth.to_markdown(index=False, floatfmt=".3g")
          + "\n\nAPE (m, first pose aligned): LiDAR-only chain and baseline graph on the real edges (real), "
          f"on edges drawn from the graph's own model (model, seed {args.seed}) and on the real errors' local part "
          f"(local: the chain's pose error less its {LOCAL_S:g} s running mean, on the ground truth); gyro_off: the "
          f"real edges with the IMU rotation information times {GYRO_OFF:g}; ideal_imu: the real edges, the "
          "simulator's true rate, specific force and biases plus the model's white noise; noise_free_imu: the real "
          "edges, the true rate and specific force alone; true_attitude: no graph, the real edges' translations "
          "chained with the true attitude (above the chain: the chain's attitude error cancels part of its "
          "translation error).\n\n"
          + ape.to_markdown(index=False, floatfmt=".3f"))
    publish("bench_icp_drift", md, df)


if __name__ == "__main__":
    main()
