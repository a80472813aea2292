"""What any IMU correction could buy in the LiDAR outages: the outage scenario with better IMUs.

    .venv/bin/python benchmarks/bench_outage_ceiling.py [--sequences A B ...] [--seed 0]   # after `dvc repro`

Needs the simulator's truth (data/raw/<seq>/truth.parquet); nothing here feeds back into a
default. For every test sequence with outage spans (sequences.<seq>.outages or evaluate.auto_outages) it
solves the evaluate stage's outage run (the same spans, edges withheld, solver and noise model)
with three IMUs and two graphs:

- IMUs: `recording` (the bag's), `ideal` (exactly its noise model: the simulator's true rate,
  specific force and biases plus white noise at the model's densities, one draw, `--seed`) and
  `noise_free` (the true rate and specific force alone: no bias, no noise, no scale error), the
  best a network could ever make of the IMU.
- graphs: `fixed` (the baseline variant's: fixed weights, the recording's noise model) and
  `adaptive` (the full variant's: eq. 11, with the unit's model densities as eta, since these
  IMUs have no network).

Beside them, the pipeline's own `baseline` and `full` from data/eval/.../metrics.json. The
issue's target is `full` at least 30 % below `baseline` inside the spans; `best any IMU` is the
lowest value any of these IMUs reaches in either graph, against `baseline`. Where even the
noise-free IMU stays above -30 %, what is left is on the LiDAR side, and a second table says what:
the along-track speed of the ICP edges and of the fixed graph with the noise-free IMU against the
truth over 2 s windows (p5-p95 of the ratio; 1 is exact), and that graph's body-velocity error at
the spans' entries, which the IMU carries through the span.

Writes reports/bench_outage_ceiling.md and .csv (docs/report.md, the outage items of 'Read against the
issue-13 and issue-15 claims').
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))

from bench_icp_drift import TRUTH_IMU, ideal_imu, params_and_sequences  # noqa: E402  (one ideal unit)

WINDOW_S = 2.0  # windows of the along-track speed ratio
MIN_WINDOW_M = 0.5  # windows shorter than this (standing, turning on the spot) are left out
GRAPHS = ("fixed", "adaptive")
TARGET = -0.30


def along_track_ratios(t_ns: np.ndarray, R_gt, p_gt, R_est, p_est, window_s: float = WINDOW_S) -> np.ndarray:
    """Per window of window_s: how far the estimate moved along the true direction of travel over how
    far the truth moved, with both motions summed from body-frame increments R_k^T (p_k+1 - p_k)."""
    inc = lambda R, p: np.einsum("nji,nj->ni", R[:-1], np.diff(p, axis=0))  # noqa: E731
    g, e = inc(R_gt, p_gt), inc(R_est, p_est)
    k = ((t_ns[:-1] - t_ns[0]) * 1e-9 // window_s).astype(np.int64)
    out = []
    for w in np.unique(k):
        sg, se = g[k == w].sum(0), e[k == w].sum(0)
        if np.linalg.norm(sg) >= MIN_WINDOW_M:
            out.append(float(se @ sg / (sg @ sg)))
    return np.asarray(out)


def entry_speed_error(t_ns, spans, R_gt, v_gt, R_est, v_est) -> float:
    """Mean norm of the body-frame velocity error at the last node before each span (m/s)."""
    errs = []
    for s, _ in np.asarray(spans, np.int64).reshape(-1, 2):
        before = np.flatnonzero(t_ns < s)
        if len(before):
            a = before[-1]
            errs.append(np.linalg.norm(R_est[a].T @ v_est[a] - R_gt[a].T @ v_gt[a]))
    return float(np.mean(errs)) if errs else float("nan")


def sequence_rows(params, seq: str, seed: int) -> tuple[list[dict], dict | None]:
    import _stage
    import evaluate as ev
    import layout
    from scipy.spatial.transform import Rotation

    from kiss_imu.eval.fusion import fuse
    from kiss_imu.eval.lidar_only import chain_poses
    from kiss_imu.eval.metrics import Trajectory, ape_errors, ground_truth_states
    from kiss_imu.eval.outages import in_outage_ape, outage_drift, spans_ns, withheld_edges
    from kiss_imu.eval.variants import solver_for, weights_for

    truth_file = layout.raw_dir(seq) / "truth.parquet"
    metrics_file = layout.eval_dir(params, seq) / "metrics.json"
    if params.sequences[seq].role != "test" or not truth_file.exists() or not metrics_file.exists():
        return [], None
    truth = pd.read_parquet(truth_file)
    if not set(TRUTH_IMU) <= set(truth.columns):
        return [], None
    t_imu, imu, edges, gt = ev.sequence_inputs(params, seq)
    spans = spans_ns(ev.outage_plan(params, seq, t_imu, edges).spans_s, int(t_imu[0]))
    if not len(spans):
        return [], None
    withheld = withheld_edges(edges.t_i_ns, edges.t_j_ns, spans)
    noise, e, solver = _stage.imu_noise(params, seq), params.evaluate, solver_for(params)
    imus = {"recording": imu,
            "ideal": ideal_imu(truth, t_imu, noise.gyro_noise_density, noise.accel_noise_density,
                               np.random.default_rng(seed)),
            "noise_free": ideal_imu(truth, t_imu, 0.0, 0.0, np.random.default_rng(seed), biases=False)}
    eta = np.broadcast_to(noise.eta, (len(t_imu), 6)).copy()
    rows, noise_free_fixed = [], None
    for name, m in imus.items():
        for graph in GRAPHS:
            r = fuse(t_imu, m[:, :3], m[:, 3:], edges, noise, weights_for(graph, params), eta=eta,
                     withheld=withheld, solver=solver, source=f"{seq} {name} {graph} outage")
            est = Trajectory(r.t_ns, r.p, Rotation.from_matrix(r.R).as_quat(), "est")
            errs = ape_errors(gt, est, "origin", e.max_time_diff_s)
            rows.append({"sequence": seq, "imu": name, "graph": graph,
                         "ape_in_outage_m": in_outage_ape(errs, spans),
                         "drift_in_outage_m": outage_drift(gt, est, spans, e.max_time_diff_s)})
            if (name, graph) == ("noise_free", "fixed"):
                noise_free_fixed = r
    pipeline = json.loads(metrics_file.read_text())["variants"]
    for v in ("baseline", "full"):
        o = (pipeline.get(v) or {}).get("outage", {}).get("metrics")
        if o:
            rows.append({"sequence": seq, "imu": "pipeline", "graph": v, "ape_in_outage_m": o["ape_in_outage_m"],
                         "drift_in_outage_m": o["drift_in_outage_m"]})
    # the LiDAR side: speed along the track of the ICP chain and of the noise-free graph without outage
    r = fuse(t_imu, imus["noise_free"][:, :3], imus["noise_free"][:, 3:], edges, noise,
             weights_for("fixed", params), solver=solver, source=f"{seq} noise_free fixed")
    chain, gc = chain_poses(edges.T), ground_truth_states(gt, edges.t_nodes)
    icp = along_track_ratios(edges.t_nodes, gc.R, gc.p, chain[:, :3, :3], chain[:, :3, 3])
    g = ground_truth_states(gt, r.t_ns)
    fused = along_track_ratios(r.t_ns, g.R, g.p, r.R, r.p)
    o = noise_free_fixed
    go = ground_truth_states(gt, o.t_ns)
    pct = lambda x, q: float(np.percentile(x, q)) if len(x) else float("nan")  # noqa: E731  (no window moved)
    speed = {"sequence": seq, "windows": len(icp), "icp_p5": pct(icp, 5), "icp_p95": pct(icp, 95),
             "graph_noise_free_p5": pct(fused, 5), "graph_noise_free_p95": pct(fused, 95),
             "entry_speed_error_mps": entry_speed_error(o.t_ns, spans, go.R, go.v, o.R, o.v)}
    return rows, speed


def summary(df: pd.DataFrame) -> pd.DataFrame:
    out = []
    for seq, d in df.groupby("sequence", sort=False):
        def pick(imu, graph, col):  # NaN where the pipeline skipped a variant
            x = d[(d.imu == imu) & (d.graph == graph)][col]
            return float(x.iloc[0]) if len(x) else float("nan")
        for col in ("ape_in_outage_m", "drift_in_outage_m"):
            base = pick("pipeline", "baseline", col)
            best = float(d[d.imu != "pipeline"][col].min())
            out.append({"sequence": seq, "metric": col, "baseline": base, "full": pick("pipeline", "full", col),
                        "full_vs_baseline": pick("pipeline", "full", col) / base - 1,
                        "noise_free_fixed": pick("noise_free", "fixed", col),
                        "noise_free_adaptive": pick("noise_free", "adaptive", col),
                        "best_any_imu_vs_baseline": best / base - 1,
                        "target_reachable": bool(best / base - 1 <= TARGET)})
    return pd.DataFrame(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sequences", nargs="*", help="sequence keys of params.yaml (default: every test sequence)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the ideal IMU's white noise")
    args = ap.parse_args()
    from kiss_imu.io.artifacts import write_text

    params, keys = params_and_sequences(args.sequences,
                                        lambda p: [k for k, s in p.sequences.items() if s.role == "test"])
    rows, speeds = [], []
    for k in keys:
        print(f"{k} ...", file=sys.stderr, flush=True)
        r, s = sequence_rows(params, k, args.seed)
        rows += r
        speeds += [s] if s else []
    if not rows:
        raise SystemExit("no test sequence with the simulator's truth, outage spans and evaluate metrics: "
                         "run `dvc repro` first")
    df = pd.DataFrame(rows)
    md = ("# What any IMU could buy in the LiDAR outages\n\n"
          "Mean inside the outage spans (m): APE (first pose aligned, the error carried into the span included) "
          "and drift (the motion since each span's entry). baseline / full: the pipeline's variants. "
          "noise_free: the simulator's true rate and specific force, in the baseline's graph (fixed) and the full "
          f"variant's (adaptive). best_any_imu_vs_baseline: the lowest of the recording's, the ideal ({args.seed}) and "
          f"the noise-free IMU in either graph, against baseline; the target is {TARGET:+.0%}.\n\n"
          + summary(df).to_markdown(index=False, floatfmt=".3f")
          + f"\n\nThe LiDAR side: along-track speed over {WINDOW_S:g} s windows against the truth (p5 / p95 of the "
          "ratio; windows under "
          f"{MIN_WINDOW_M:g} m left out) of the ICP chain and of the fixed graph with the noise-free IMU, and that "
          "graph's body-velocity error at the spans' entries (m/s, outage run).\n\n"
          + pd.DataFrame(speeds).to_markdown(index=False, floatfmt=".3f")
          + "\n\nEvery run:\n\n" + df.to_markdown(index=False, floatfmt=".3f")
          + "\n\nReproduce: `.venv/bin/python benchmarks/bench_outage_ceiling.py`\n")
    print(md)
    write_text(md, ROOT / "reports" / "bench_outage_ceiling.md")
    write_text(pd.concat([df, pd.DataFrame(speeds)]).to_csv(index=False), ROOT / "reports" / "bench_outage_ceiling.csv")


if __name__ == "__main__":
    main()
