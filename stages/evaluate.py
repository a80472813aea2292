"""evaluate@<seq>: fused trajectories of every variant and the paper's metrics (Section III-D, IV).

lidar_only, the reference every row is read against: the ICP edges chained, no IMU
(kiss_imu.eval.lidar_only). For every other variant in params.variants: correct the IMU with the
variant's network (none for baseline), solve the sequence's bias-aware graph
(kiss_imu.graph.sequence.solve_sequence) with fixed (baseline, plain, gmm) or adaptive eq. 11
weights (adaptive, full, supervised), write <variant>.tum; where ground truth exists,
measure APE (first pose aligned), APE after SE3 alignment with evo as cross-check, RPE
(0.2 s protocol) and IMU-only drift. With outage spans for the sequence (sequences.<seq>.outages, or
evaluate.auto_outages' rule on a test sequence without them), the PGO is solved again with
the ICP edges in those spans withheld (outage/<variant>.tum).

Writes layout.eval_dir(params, seq)/: <variant>.tum, outage/<variant>.tum, gt.tum, metrics.json.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial.transform import Rotation

import _stage
import layout
from kiss_imu.errors import ParamsError
from kiss_imu.eval.evo_check import evo_ape
from kiss_imu.eval.fusion import Edges, Solver, Weights, fuse
from kiss_imu.eval.lidar_only import lidar_only, start_attitude
from kiss_imu.eval.metrics import Trajectory, ape_errors, interval_errors
from kiss_imu.eval.outages import (AUTO_RULE, OutagePlan, in_outage_ape, outage_drift, plan_outages, spans_ns,
                                   withheld_edges)
from kiss_imu.io.artifacts import atomic_dir, read_frame_checked, write_json
from kiss_imu.io.tum import read_tum, write_tum
from kiss_imu.model.device import pick_device
from kiss_imu.model.network import infer_stream, load_model

log = logging.getLogger("kiss_imu.stage.evaluate")

# variant -> (network it uses, weights)
VARIANTS = {"lidar_only": (None, "none"),  # the ICP edges chained, no IMU (kiss_imu.eval.lidar_only)
            "baseline": (None, "fixed"), "plain": ("plain", "fixed"), "gmm": ("gmm", "fixed"),
            "adaptive": ("plain", "adaptive"), "full": ("gmm", "adaptive"), "supervised": ("supervised", "adaptive")}
IMU_COLUMNS = ["t_ns", "gx", "gy", "gz", "ax", "ay", "az"]
EDGE_COLUMNS = ["t_i_ns", "t_j_ns", "x", "y", "z", "qx", "qy", "qz", "qw", "overlap", "ok"]
POSE_COLUMNS = ["t_ns", "x", "y", "z", "qx", "qy", "qz", "qw"]


def solver_for(params) -> Solver:
    """The training-time PGO's solver settings (pgo section), so fixed-weight variants match it."""
    return Solver.from_params(params.pgo)


def weights_for(mode: str, params) -> Weights:
    e = params.evaluate
    if mode == "fixed":  # the paper's w1..w4 of the training-time graph
        return Weights("fixed", w_icp=params.pgo.w_icp, w_rot=params.pgo.w_rot, w_vel=params.pgo.w_vel,
                       w_pos=params.pgo.w_pos)
    return Weights("adaptive", kappa_r=e.kappa_r, kappa_p=e.kappa_p, tau_R=e.tau_R, tau_v=e.tau_v, tau_p=e.tau_p,
                   imu_information=e.imu_information, min_variance=e.min_variance)


def corrected_imu(dataset: str, network: str | None, imu: np.ndarray, cache: dict, device: str = "cpu"):
    """(gyro, acc, eta or None) with the variant's network applied (eq. 2) on ``device`` (train.device);
    cached per network."""
    if network is None:
        return imu[:, :3], imu[:, 3:], None
    if network not in cache:
        net, _ = load_model(layout.model_dir(dataset, network) / "model.pt", device=pick_device(device))
        sigma, eta = infer_stream(net, imu)
        m = imu + sigma
        cache[network] = (m[:, :3], m[:, 3:], eta)
    return cache[network]


def trajectory_metrics(gt_tum, est_tum, gt: Trajectory, e, imu_metrics: dict[str, float]) -> dict[str, float]:
    est = Trajectory(*read_tum(est_tum), name=str(est_tum))
    out = {"ape_m": ape_errors(gt, est, "origin", e.max_time_diff_s).mean,
           "ape_se3_m": ape_errors(gt, est, "se3", e.max_time_diff_s).mean}
    # evo on the same files, both alignments: the reported APE and the SE3-aligned one.
    out["ape_evo_m"] = evo_ape(gt_tum, est_tum, "origin", e.max_time_diff_s)
    out["ape_se3_evo_m"] = evo_ape(gt_tum, est_tum, "se3", e.max_time_diff_s)
    out["evo_abs_diff_m"] = max(abs(out["ape_m"] - out["ape_evo_m"]), abs(out["ape_se3_m"] - out["ape_se3_evo_m"]))
    out.update(imu_metrics)
    return out


def imu_only_metrics(gt: Trajectory, gyro, acc, t_imu, e, gravity: float) -> dict[str, float]:
    """RPE (paper protocol) and drift: they depend on the network only, not on the PGO weights."""
    out = {"rpe_m": interval_errors(t_imu, gyro, acc, gt, e.rpe_interval_s, gravity, e.max_imu_gap_s).mean}
    for h in e.drift_horizons_s:
        out[f"drift_{h:g}s_m"] = interval_errors(t_imu, gyro, acc, gt, h, gravity, e.max_imu_gap_s).mean
    return out


def _json_safe(obj):
    """NaN/inf -> None: metrics.json stays strict JSON (a metric that cannot be computed is null)."""
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def sequence_inputs(params, seq: str):
    """(t_imu ns, raw IMU (N, 6), ICP Edges, ground truth Trajectory or None) of one sequence."""
    ext = layout.extract_dir(params, seq)
    imu_df = read_frame_checked(ext / "imu.parquet", IMU_COLUMNS, what="IMU")
    icp_file = layout.refined_icp_path(params, seq)
    edges = Edges.from_table(read_frame_checked(icp_file, EDGE_COLUMNS, what="ICP edges", all_columns=True),
                             str(icp_file))
    gt_file = ext / "gt.parquet"
    gt = None
    if gt_file.exists():
        g = read_frame_checked(gt_file, POSE_COLUMNS, what="ground truth")
        gt = Trajectory(g["t_ns"].to_numpy(np.int64), g[["x", "y", "z"]].to_numpy(), g[["qx", "qy", "qz", "qw"]].to_numpy(),
                        str(gt_file))
    return imu_df["t_ns"].to_numpy(np.int64), imu_df[IMU_COLUMNS[1:]].to_numpy(np.float64), edges, gt


IMU_ONLY_NOT_APPLICABLE = ("not applicable: lidar_only uses no IMU (beyond its start attitude); "
                           "RPE and drift dead-reckon the variant's IMU")


def lidar_only_entry(out, t_imu, imu, edges: Edges, withheld, spans, gt, params) -> dict:
    """lidar_only: every ICP edge chained from the graph's initial pose; the outage run bridges the
    withheld edges at constant velocity (kiss_imu.eval.lidar_only)."""
    e = params.evaluate
    entry = {"status": "ok", "network": "none", "weights": "none",
             "imu": "start attitude only (kiss_imu.graph.initial_states); APE aligns the first pose"}
    runs = [("", None)] + ([("outage", withheld)] if len(spans) else [])
    for name, mask in runs:
        usable = edges.in_graph if mask is None else edges.in_graph & ~mask
        g = params.pgo
        R0 = start_attitude(t_imu, imu[:, :3], imu[:, 3:], edges.t_i_ns, edges.t_j_ns, edges.T, usable,
                            g.gravity, g.init_duration, g.static_speed, g.static_rate, g.integration)
        lo = lidar_only(edges.t_i_ns, edges.t_j_ns, edges.T, edges.ok, R0, mask)
        path = (out / name if name else out) / "lidar_only.tum"
        write_tum(path, lo.t_ns, lo.p, Rotation.from_matrix(lo.R).as_quat())
        counts = {"nodes": len(lo.t_ns), "icp_edges_used": lo.edges_chained,
                  "icp_edges_failed_used": lo.failed_edges_chained,
                  "icp_edges_withheld": int(len(edges.ok) - lo.edges_chained)}
        if not name:
            entry["counts"] = counts
            if gt is not None:
                nulls = {"rpe_m": float("nan"), **{f"drift_{h:g}s_m": float("nan") for h in e.drift_horizons_s}}
                entry["metrics"] = trajectory_metrics(out / "gt.tum", path, gt, e, nulls)
                entry["null_reasons"] = {k: IMU_ONLY_NOT_APPLICABLE for k in nulls}
        else:
            o = {"icp_edges_withheld": counts["icp_edges_withheld"], "counts": counts,
                 "bridge": {"method": "constant_velocity", "edges_bridged": lo.edges_bridged,
                            "edges_held_still": lo.edges_held_still,
                            "note": "no LiDAR in the span: each withheld edge repeats the twist of the last edge "
                                    "before it, scaled to its duration"}}
            if gt is not None:
                est = Trajectory(*read_tum(path), name=str(path))
                errs = ape_errors(gt, est, "origin", e.max_time_diff_s)
                o["metrics"] = {"ape_m": errs.mean, "ape_in_outage_m": in_outage_ape(errs, spans),
                                "drift_in_outage_m": outage_drift(gt, est, spans, e.max_time_diff_s)}
            entry["outage"] = o
    return entry


def outage_plan(params, seq: str, t_imu: np.ndarray, edges: Edges) -> OutagePlan:
    """The sequence's outage spans and where they come from (kiss_imu.eval.outages.plan_outages),
    over the time both the IMU and the ICP edges cover."""
    t0 = int(t_imu[0])
    lo, hi = max(t0, int(edges.t_i_ns.min())), min(int(t_imu[-1]), int(edges.t_j_ns.max()))
    info = params.sequences[seq]
    plan = plan_outages(params.evaluate, seq, info.role, info.outages, t0, lo, hi, params.pgo.init_duration)
    if plan.shrunk:
        log.warning("%s: %.3f s of IMU and ICP edges is too short for %d outage spans of %g s: shrunk to %.3f s",
                    seq, (hi - lo) * 1e-9, len(plan.spans_s), params.evaluate.auto_outages.duration_s,
                    plan.spans_s[0][1])
    if plan.source == "auto":
        log.info("%s: outages by rule at %s", seq, ", ".join(f"{a:.3f}+{d:g} s" for a, d in plan.spans_s))
    return plan


def main(params, argv):
    seq = _stage.one_key(argv, params.sequences, "sequences")
    e = params.evaluate
    info = params.sequences[seq]
    for span in info.outages or []:
        # The initial attitude comes from the first pgo.init_duration seconds of ICP + IMU.
        if span.start_s < params.pgo.init_duration:
            raise ParamsError(f"sequences.{seq}.outages: span start_s = {span.start_s}; expected >= "
                              f"pgo.init_duration = {params.pgo.init_duration} s (the gravity window needs ICP)")
    t_imu, imu, edges, gt = sequence_inputs(params, seq)
    plan = outage_plan(params, seq, t_imu, edges)
    spans = spans_ns(plan.spans_s, int(t_imu[0]))
    withheld = withheld_edges(edges.t_i_ns, edges.t_j_ns, spans)
    solver = solver_for(params)
    noise = _stage.imu_noise(params, seq)
    cache: dict = {}
    imu_cache: dict = {}
    result = {"sequence": seq, "dataset": info.dataset, "role": info.role, "ground_truth": gt is not None,
              "outage_spans_s": [list(x) for x in plan.spans_s], "outage_spans_ns": spans.tolist(),
              "outage_source": plan.source, "variants": {}}
    if plan.source == "auto":
        result["outage_rule"] = {**e.auto_outages.model_dump(), "init_duration_s": params.pgo.init_duration,
                                 "placement": AUTO_RULE, "shrunk": plan.shrunk}
    with atomic_dir(layout.eval_dir(params, seq)) as out:
        if gt is not None:
            write_tum(out / "gt.tum", gt.t_ns, gt.xyz, gt.quat)
        for variant in params.variants:
            if variant == "lidar_only":
                result["variants"][variant] = lidar_only_entry(out, t_imu, imu, edges, withheld, spans, gt, params)
                continue
            network, mode = VARIANTS[variant]
            if network is not None and network not in params.trained_variants:
                result["variants"][variant] = {"status": "skipped",
                                               "reason": f"network {network!r} is not in trained_variants"}
                log.warning("%s: %s skipped (network %s not trained)", seq, variant, network)
                continue
            gyro, acc, eta = corrected_imu(info.dataset, network, imu, cache, params.train.device)
            w = weights_for(mode, params)
            entry = {"status": "ok", "network": network or "none", "weights": mode}
            runs = [("", None)] + ([("outage", withheld)] if len(spans) else [])
            for name, mask in runs:
                fused = fuse(t_imu, gyro, acc, edges, noise, w, eta=eta, withheld=mask, solver=solver,
                             bias_prior_scale=1.0 if network is None else params.train.learned_bias_prior_scale,
                             source=f"{seq} {variant}{' ' + name if name else ''}")
                path = (out / name if name else out) / f"{variant}.tum"
                write_tum(path, fused.t_ns, fused.p, Rotation.from_matrix(fused.R).as_quat())
                counts = {"nodes": len(fused.t_ns), "icp_edges_used": fused.icp_used,
                          "icp_edges_withheld": fused.icp_withheld, "pgo_iterations": fused.iterations,
                          "pgo_converged": fused.converged}
                if not name:
                    entry.update(counts=counts, repairs=fused.repairs,
                                 graph={k: v for k, v in fused.summary.items()
                                        if k.startswith("variance_scale_") or k in ("repreintegrated", "static_start_s",
                                                                                     "icp_degenerate_used")})
                    if gt is not None:
                        if network not in imu_cache:
                            imu_cache[network] = imu_only_metrics(gt, gyro, acc, t_imu, e, params.pgo.gravity)
                        entry["metrics"] = trajectory_metrics(out / "gt.tum", path, gt, e, imu_cache[network])
                else:
                    o = {"icp_edges_withheld": fused.icp_withheld, "counts": counts}
                    if gt is not None:
                        est = Trajectory(*read_tum(path), name=str(path))
                        errs = ape_errors(gt, est, "origin", e.max_time_diff_s)
                        o["metrics"] = {"ape_m": errs.mean, "ape_in_outage_m": in_outage_ape(errs, spans),
                                        "drift_in_outage_m": outage_drift(gt, est, spans, e.max_time_diff_s)}
                    entry["outage"] = o
            result["variants"][variant] = entry
        write_json(_json_safe(result), out / "metrics.json")


if __name__ == "__main__":
    _stage.run(main)
