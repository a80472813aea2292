"""evaluate@<seq>: fused trajectories of every variant and the paper's metrics (Section III-D, IV).

For every variant in params.variants (kiss_imu.eval.variants): lidar_only, the ICP edges chained with
no IMU, the reference every row is read against; the others correct the IMU with the variant's
network and solve the sequence's bias-aware graph with fixed or adaptive eq. 11 weights. With
outage spans for the sequence (sequences.<seq>.outages, or evaluate.auto_outages' rule on a test
sequence without them), each is solved again with the ICP edges in those spans withheld. Whether
the edges carry a persistent error (pgo.icp_drift) is decided once per run, nominal and outage, by
baseline's graph (the first fused one), and the other variants' graphs of that run follow it.

Writes layout.eval_dir(params, seq)/: <variant>.tum, outage/<variant>.tum, gt.tum, metrics.json.
"""

from __future__ import annotations

import _stage  # first: it pins the numeric libraries' CPU paths before they load

import logging

import numpy as np

import layout
from kiss_imu.errors import ParamsError
from kiss_imu.eval.fusion import Edges
from kiss_imu.eval.metrics import Trajectory
from kiss_imu.eval.outages import AUTO_RULE, OutagePlan, plan_outages, spans_ns, withheld_edges
from kiss_imu.eval.variants import (VARIANTS, drift_found, fused_entry, imu_only_metrics, json_safe, lidar_only_entry,
                                    lidar_reference)
from kiss_imu.io.artifacts import atomic_dir, read_frame_checked, write_json
from kiss_imu.io.tum import write_tum
from kiss_imu.model.device import pick_device
from kiss_imu.model.network import infer_stream, load_model

log = logging.getLogger("kiss_imu.stage.evaluate")

IMU_COLUMNS = ["t_ns", "gx", "gy", "gz", "ax", "ay", "az"]
EDGE_COLUMNS = ["t_i_ns", "t_j_ns", "x", "y", "z", "qx", "qy", "qz", "qw", "overlap", "ok"]
POSE_COLUMNS = ["t_ns", "x", "y", "z", "qx", "qy", "qz", "qw"]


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
    noise = _stage.imu_noise(params, seq)
    # what every outage run is scored against on any recording: the LiDAR the spans withhold
    lidar_ref = lidar_reference(t_imu, edges) if len(spans) else None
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
        # Whether the edges' errors persist is decided once per run (nominal, outage) by the first
        # fused graph, baseline's where it runs (no learned part): every variant shares the run's
        # edges, and each deciding alone put variants on both sides of the evidence bound
        # (docs/math.md). The outage run decides without its spans' edges, as a recording with
        # those gaps would.
        found: dict = {}
        for variant in sorted(params.variants, key=lambda v: v != "baseline"):
            if variant == "lidar_only":
                result["variants"][variant] = lidar_only_entry(out, t_imu, imu, edges, withheld, spans, gt, params,
                                                               lidar_ref)
                continue
            network = VARIANTS[variant][0]
            if network is not None and network not in params.trained_variants:
                result["variants"][variant] = {"status": "skipped",
                                               "reason": f"network {network!r} is not in trained_variants"}
                log.warning("%s: %s skipped (network %s not trained)", seq, variant, network)
                continue
            gyro, acc, eta = corrected_imu(info.dataset, network, imu, cache, params.train.device)

            def imu_metrics(network=network, gyro=gyro, acc=acc):
                if network not in imu_cache:
                    imu_cache[network] = imu_only_metrics(gt, gyro, acc, t_imu, e, params.pgo.gravity,
                                                              params.pgo.integration)
                return imu_cache[network]

            entry = fused_entry(out, seq, variant, gyro, acc, eta, t_imu, edges, withheld, spans, gt, noise,
                                params, imu_metrics, found, lidar_ref)
            for name, run in (("", entry), ("outage", entry.get("outage"))):
                if found.get(name) is None:
                    found[name] = drift_found(run)
            result["variants"][variant] = entry
        write_json(json_safe(result), out / "metrics.json")


if __name__ == "__main__":
    _stage.run(main)
