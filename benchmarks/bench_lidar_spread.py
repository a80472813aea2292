"""How far the refinement's KISS-ICP moves the LiDAR-only reference, and the fused graphs with it.

    .venv/bin/python benchmarks/bench_lidar_spread.py [--sequences A B ...] [--draws 3] [--seed 0]
        [--sigma-rot 1.4e-5] [--sigma-trans 2.7e-4] [--sigma-vel 2.7e-3]     # after `dvc repro`

The refine stage deskews every sweep with the pgo stage's graph. A change of that graph far below its
own error (a pose-graph change between two runs moved quadruped_terrain's per-step motion by 0.02 mrad
and 0.39 mm, its velocities by 3.8 mm/s rms) moved the LiDAR-only APE by -25 to +36 %, because KISS-ICP
answers small deskew changes with different registrations and maps. This benchmark measures that
spread. Per draw the graph's node states are perturbed (seeded, white per node: rotation
R Exp(n_rot), position and velocity additive, at the sigmas above, the default ones that change's size
over sqrt(2)), the refinement is run again as stages/refine.py runs it (map warm-up included), and on
its edges the LiDAR-only chain and the `baseline` and `full` graphs (evaluate's settings and trained
networks, outage spans as evaluate plans them) are scored against the truth. Draw 0 is the
pipeline's own deskew: it reproduces the pipeline's figures. Per sequence the table gives each draw
and, below, each figure's range and how many draws keep `full` below LiDAR-only and `baseline`.

Writes reports/bench_lidar_spread.md and .csv. Nothing here feeds back into a default.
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

from bench_icp_drift import params_and_sequences, publish, rows_per_sequence  # noqa: E402
from bench_map_warmup import _registration  # noqa: E402

FUSED = ("baseline", "full")


def perturbed_nodes(nodes: pd.DataFrame, rng: np.random.Generator, sigma_rot: float, sigma_trans: float,
                    sigma_vel: float) -> pd.DataFrame:
    """The pgo nodes with white per-node errors: R Exp(n), n ~ N(0, sigma_rot^2 I); p and v additive."""
    from scipy.spatial.transform import Rotation

    out = nodes.copy()
    n = len(out)
    q = ["qx", "qy", "qz", "qw"]
    R = Rotation.from_quat(out[q].to_numpy(np.float64)) * Rotation.from_rotvec(rng.normal(size=(n, 3)) * sigma_rot)
    out[q] = R.as_quat()
    for cols, sigma in ((["x", "y", "z"], sigma_trans), (["vx", "vy", "vz"], sigma_vel)):
        out[cols] = out[cols].to_numpy(np.float64) + rng.normal(size=(n, 3)) * sigma
    return out


def _scores(params, seq: str, table: pd.DataFrame) -> dict[str, float]:
    """LiDAR-only, `baseline` and `full` APE (first pose aligned) and in-span APE on the edge table."""
    import _stage
    import evaluate as ev
    from scipy.spatial.transform import Rotation

    from kiss_imu.eval.fusion import fuse
    from kiss_imu.eval.lidar_only import chain_poses
    from kiss_imu.eval.metrics import Trajectory, ape_errors
    from kiss_imu.eval.outages import in_outage_ape, spans_ns, withheld_edges
    from kiss_imu.eval.variants import VARIANTS, drift_found, solver_for, weights_for
    from kiss_imu.graph.sequence import Edges

    t_imu, imu, _, gt = ev.sequence_inputs(params, seq)
    edges = Edges.from_table(table, f"{seq} (re-registered)")
    e = params.evaluate
    P = chain_poses(edges.T)
    chain = Trajectory(edges.t_nodes, P[:, :3, 3], Rotation.from_matrix(P[:, :3, :3]).as_quat(), "lidar_only")
    row = {"lidar_only_ape_m": ape_errors(gt, chain, "origin", e.max_time_diff_s).mean}
    plan = ev.outage_plan(params, seq, t_imu, edges)
    spans = spans_ns(plan.spans_s, int(t_imu[0]))
    runs = (("", None), ("outage", withheld_edges(edges.t_i_ns, edges.t_j_ns, spans))) if len(spans) else (("", None),)
    noise, solver, found, cache = _stage.imu_noise(params, seq), solver_for(params), {}, {}
    for variant in FUSED:  # baseline first: its graph decides on persistent errors, as in evaluate
        network, mode = VARIANTS[variant]
        gyro, acc, eta = ev.corrected_imu(params.sequences[seq].dataset, network, imu, cache, params.train.device)
        for name, mask in runs:
            r = fuse(t_imu, gyro, acc, edges, noise, weights_for(mode, params), eta=eta, withheld=mask, solver=solver,
                     bias_prior_scale=1.0 if network is None else params.train.learned_bias_prior_scale,
                     drift_found=found.get(name), source=f"{seq} {variant} {name}")
            if found.get(name) is None:
                found[name] = drift_found({"graph": {"drift": r.summary.get("drift")}})
            err = ape_errors(gt, Trajectory(r.t_ns, r.p, Rotation.from_matrix(r.R).as_quat(), variant), "origin",
                             e.max_time_diff_s)
            if name:
                row[f"{variant}_in_span_m"] = in_outage_ape(err, spans)
            else:
                row[f"{variant}_ape_m"] = err.mean
    return row


def sequence_rows(params, seq: str, draws: int, seed: int, sigmas: tuple[float, float, float]) -> list[dict]:
    import layout

    from kiss_imu.graph.sequence import NODE_COLUMNS
    from kiss_imu.io.artifacts import read_frame_checked

    if not (layout.extract_dir(params, seq) / "gt.parquet").exists():
        return []
    nodes = read_frame_checked(layout.pgo_path(params, seq), NODE_COLUMNS, what="PGO nodes")
    rng = np.random.default_rng([seed, sum(map(ord, seq))])
    rows = []
    for d in range(draws + 1):
        given = nodes if d == 0 else perturbed_nodes(nodes, rng, *sigmas)
        print(f"{seq}: draw {d} of {draws} ...", file=sys.stderr, flush=True)
        table = _registration(params, seq, params.refine.map_warmup_s, given)
        rows.append({"sequence": seq, "draw": d, **_scores(params, seq, table)})
    return rows


def summary_rows(df: pd.DataFrame) -> pd.DataFrame:
    """Per sequence: each figure's min - max over the draws, and the draws `full` wins."""
    out = []
    for seq, g in df.groupby("sequence", sort=False):
        row = {"sequence": seq, "draws": len(g)}
        for c in [c for c in g.columns if c.endswith("_m")]:
            row[c] = f"{g[c].min():.4f} - {g[c].max():.4f}"
        row["full < lidar_only"] = int((g["full_ape_m"] < g["lidar_only_ape_m"]).sum())
        row["full < baseline"] = int((g["full_ape_m"] < g["baseline_ape_m"]).sum())
        if "full_in_span_m" in g:
            row["full in-span <= 0.7 baseline"] = int((g["full_in_span_m"] <= 0.7 * g["baseline_in_span_m"]).sum())
        out.append(row)
    return pd.DataFrame(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sequences", nargs="*", help="sequence keys of params.yaml (default: the unseen ones with ground truth)")
    ap.add_argument("--draws", type=int, default=3, help="perturbed re-registrations per sequence (besides the pipeline's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sigma-rot", type=float, default=1.4e-5, help="per-node rotation perturbation, rad")
    ap.add_argument("--sigma-trans", type=float, default=2.7e-4, help="per-node position perturbation, m")
    ap.add_argument("--sigma-vel", type=float, default=2.7e-3, help="per-node velocity perturbation, m/s")
    args = ap.parse_args()
    if args.draws < 1:
        raise SystemExit(f"--draws {args.draws}: expected at least one perturbed draw")
    if min(args.sigma_rot, args.sigma_trans, args.sigma_vel) < 0:
        raise SystemExit("--sigma-*: expected sigmas >= 0")

    params, keys = params_and_sequences(args.sequences,
                                        lambda p: [k for k, s in p.sequences.items() if s.role == "test"])
    if not params.refine.enabled:
        raise SystemExit("refine.enabled is false: the refined edges are the icp stage's, nothing to re-register")
    sigmas = (args.sigma_rot, args.sigma_trans, args.sigma_vel)
    df = rows_per_sequence(keys, lambda k: sequence_rows(params, k, args.draws, args.seed, sigmas), "ground truth")
    md = ("# The LiDAR-only reference's spread under tiny deskew changes\n\n"
          "The refinement re-run with the pgo graph's node states perturbed (rotation "
          f"{args.sigma_rot:g} rad, position {args.sigma_trans:g} m, velocity {args.sigma_vel:g} m/s per node, white; "
          f"seed {args.seed}); draw 0 is the pipeline's own deskew. APE m (first pose aligned) of the edges "
          "chained and of the `baseline` and `full` graphs on them; in-span: APE inside evaluate's outage spans.\n\n"
          + df.to_markdown(index=False, floatfmt=".4f") + "\n\nPer sequence:\n\n"
          + summary_rows(df).to_markdown(index=False))
    publish("bench_lidar_spread", md, df)


if __name__ == "__main__":
    main()
