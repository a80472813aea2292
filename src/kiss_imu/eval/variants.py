"""The evaluate stage's variants (paper Table I) and the metrics.json entry of each.

lidar_only is the reference: the ICP edges chained, no IMU (kiss_imu.eval.lidar_only). Every
other variant corrects the IMU with its network (none for baseline) and solves the sequence's
bias-aware graph with fixed or adaptive (eq. 11) weights. Where ground truth exists an entry
holds APE (first pose aligned), APE after SE3 alignment with evo as cross-check, RPE (0.2 s
protocol) and IMU-only drift; with outage spans, the same graph solved again without the ICP
edges in them, scored against the truth where there is one and, on any recording, against the
LiDAR it stood in for (`lidar_drift_in_outage_m`: the withheld edges' own registrations chained).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from kiss_imu.eval.evo_check import evo_ape
from kiss_imu.eval.fusion import Edges, Solver, Weights, fuse
from kiss_imu.eval.lidar_only import chain_poses, lidar_only, start_attitude
from kiss_imu.eval.metrics import Trajectory, ape_errors, interval_errors
from kiss_imu.eval.outages import in_outage_ape, outage_drift
from kiss_imu.imu import covered_span
from kiss_imu.io.tum import read_tum, write_tum

__all__ = ["VARIANTS", "solver_for", "weights_for", "trajectory_metrics", "imu_only_metrics", "lidar_only_entry",
           "fused_entry", "drift_found", "json_safe", "lidar_reference", "IMU_ONLY_NOT_APPLICABLE"]

# variant -> (network it uses, weights)
VARIANTS = {"lidar_only": (None, "none"),  # the ICP edges chained, no IMU (kiss_imu.eval.lidar_only)
            "baseline": (None, "fixed"), "plain": ("plain", "fixed"), "gmm": ("gmm", "fixed"),
            "adaptive": ("plain", "adaptive"), "full": ("gmm", "adaptive"), "supervised": ("supervised", "adaptive")}

IMU_ONLY_NOT_APPLICABLE = ("not applicable: lidar_only uses no IMU (beyond its start attitude); "
                           "RPE and drift dead-reckon the variant's IMU")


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


def imu_only_metrics(gt: Trajectory, gyro, acc, t_imu, e, gravity: float, integration: str = "midpoint"
                     ) -> tuple[dict[str, float], dict[str, dict[str, int]]]:
    """RPE (paper protocol) and drift: they depend on the network only, not on the PGO weights.
    integration: the IMU step (the graph's, pgo.integration). Also returns, per metric, the intervals
    it was averaged over and those it left out (metrics.json `imu_intervals`: nothing dropped unseen)."""
    metrics, intervals = {}, {}
    for key, h in [("rpe_m", e.rpe_interval_s)] + [(f"drift_{h:g}s_m", h) for h in e.drift_horizons_s]:
        r = interval_errors(t_imu, gyro, acc, gt, h, gravity, e.max_imu_gap_s, integration=integration)
        metrics[key], intervals[key] = r.mean, r.intervals.counts()
    return metrics, intervals


def _outage_metrics(gt: Trajectory | None, path: Path, spans: np.ndarray, e,
                    lidar_ref: Trajectory | None) -> dict[str, float]:
    """The outage run's drift since each span's entry against the LiDAR it stood in for (lidar_ref,
    any recording), and where there is ground truth its APE over the whole sequence and over the poses
    in the spans, and its drift against the truth."""
    est = Trajectory(*read_tum(path), name=str(path))
    out = {}
    if gt is not None:
        errs = ape_errors(gt, est, "origin", e.max_time_diff_s)
        out = {"ape_m": errs.mean, "ape_in_outage_m": in_outage_ape(errs, spans),
               "drift_in_outage_m": outage_drift(gt, est, spans, e.max_time_diff_s)}
    if lidar_ref is not None:
        out["lidar_drift_in_outage_m"] = outage_drift(lidar_ref, est, spans, e.max_time_diff_s)
    return out


def lidar_reference(t_imu: np.ndarray, edges: Edges) -> Trajectory:
    """The ICP edges the graphs keep (inside the IMU stream), all of them chained from the identity:
    what an outage run is scored against where no ground truth exists. Each span is read in the frame
    of its entry pose (outage_drift), so the start pose does not matter; the withheld edges' own
    registrations are the reference over the span."""
    kept = edges.subset(covered_span(t_imu, edges.t_i_ns, edges.t_j_ns, "LiDAR reference"))
    P = chain_poses(kept.T)
    return Trajectory(np.concatenate([kept.t_i_ns[:1], kept.t_j_ns]), P[:, :3, 3],
                      Rotation.from_matrix(P[:, :3, :3]).as_quat(), "ICP chain")


def _runs(withheld: np.ndarray, spans: np.ndarray) -> list[tuple[str, np.ndarray | None]]:
    """The nominal run, and the outage run where the sequence has spans: (subfolder, withheld edges)."""
    return [("", None)] + ([("outage", withheld)] if len(spans) else [])


def lidar_only_entry(out: Path, t_imu, imu, edges: Edges, withheld, spans, gt, params,
                     lidar_ref: Trajectory | None = None) -> dict:
    """lidar_only: the ICP edges chained from the graph's initial pose; the outage run bridges the
    withheld edges at constant velocity (kiss_imu.eval.lidar_only).

    Only the edges the graphs keep are chained: every graph trims the edges outside the IMU stream
    (an IMU that starts after the first scan), so the reference is scored over the same poses and
    aligned at the same first pose as every other row (trimmed edges counted)."""
    e = params.evaluate
    span = covered_span(t_imu, edges.t_i_ns, edges.t_j_ns, "lidar_only")
    trimmed = {"edges_trimmed_start": span.start, "edges_trimmed_end": len(edges) - span.stop}
    edges, withheld = edges.subset(span), np.asarray(withheld, bool)[span]
    entry = {"status": "ok", "network": "none", "weights": "none",
             "imu": "start attitude only (kiss_imu.graph.initial_states); APE aligns the first pose",
             "repairs": trimmed}
    for name, mask in _runs(withheld, spans):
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
            o["metrics"] = _outage_metrics(gt, path, spans, e, lidar_ref)
            entry["outage"] = o
    return entry


def drift_found(run: dict | None) -> bool | None:
    """Whether the graph of a fused entry's run (the entry itself, or its `outage`) found that the ICP
    edges' translation errors persist (None where it has no such estimate: pgo.icp_drift off, no
    variance estimation)."""
    drift = ((run or {}).get("graph") or {}).get("drift")
    return None if drift is None else drift["states"]


def fused_entry(out: Path, seq: str, variant: str, gyro, acc, eta, t_imu, edges: Edges, withheld, spans, gt,
                noise, params, imu_metrics, found: dict[str, bool | None] | None = None,
                lidar_ref: Trajectory | None = None) -> dict:
    """A fused variant's entry: its graph solved on the (corrected) IMU, then, with spans, without the
    ICP edges in them. imu_metrics() gives the variant's IMU-only metrics and their interval counts
    (they depend on its network only, so the caller caches them); it is called only where there is
    ground truth. found: per run ("" the nominal one, "outage"), the decision on persistent edge
    errors that another variant's graph of the same run made (drift_found); a run without one
    decides itself. lidar_ref: the ICP chain the outage run is scored against (lidar_reference)."""
    network, mode = VARIANTS[variant]
    e = params.evaluate
    w, solver = weights_for(mode, params), solver_for(params)
    entry = {"status": "ok", "network": network or "none", "weights": mode}
    for name, mask in _runs(withheld, spans):
        fused = fuse(t_imu, gyro, acc, edges, noise, w, eta=eta, withheld=mask, solver=solver,
                     bias_prior_scale=1.0 if network is None else params.train.learned_bias_prior_scale,
                     drift_found=(found or {}).get(name), source=f"{seq} {variant}{' ' + name if name else ''}")
        path = (out / name if name else out) / f"{variant}.tum"
        write_tum(path, fused.t_ns, fused.p, Rotation.from_matrix(fused.R).as_quat())
        counts = {"nodes": len(fused.t_ns), "icp_edges_used": fused.icp_used,
                  "icp_edges_withheld": fused.icp_withheld, "pgo_iterations": fused.iterations,
                  "pgo_converged": fused.converged}
        if not name:
            entry.update(counts=counts, repairs=fused.repairs,
                         graph={k: v for k, v in fused.summary.items()
                                if k.startswith("variance_scale_") or k in ("repreintegrated", "static_start_s",
                                                                             "icp_degenerate_used", "drift",
                                                                             "coupling")})
            if gt is not None:
                imu, intervals = imu_metrics()
                entry["metrics"] = trajectory_metrics(out / "gt.tum", path, gt, e, imu)
                entry["imu_intervals"] = intervals
        else:
            o = {"icp_edges_withheld": fused.icp_withheld, "counts": counts,
                 "graph": {"drift": fused.summary.get("drift"), "coupling": fused.summary.get("coupling")}}
            o["metrics"] = _outage_metrics(gt, path, spans, e, lidar_ref)
            entry["outage"] = o
    return entry


def json_safe(obj):
    """NaN/inf -> None: metrics.json stays strict JSON (a metric that cannot be computed is null)."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj
