"""train@<dataset>-<variant>: train the IMU network on a dataset's training sequences.

Variants: `plain` (pseudo-labels, no GMM weights), `gmm` (pseudo-labels with GMM
weights), `supervised` (ground-truth states from gt.parquet, with GMM weights). The
self-supervised variants never read ground truth; validation uses the held-out tail of
each sequence's own labels. Called as `train.py DATASET VARIANT` or `train.py DATASET-VARIANT`.

Writes layout.model_dir(dataset, variant)/: model.pt (weights + network config),
metrics.json and curves.csv. While training, checkpoint.pt there lets an interrupted
run resume; it is removed once the outputs are written.

With train.refresh_every = N > 0 (self-supervised variants), every N epochs the PGO and
the overlap selection are re-run with the current network (kiss_imu.train.refresh); the
ICP edges, their overlap scores and the scans' KD-trees are prepared once here.
"""

from __future__ import annotations

import _stage  # first: it pins the numeric libraries' CPU paths before they load

import logging

import numpy as np
import pandas as pd
import torch

import layout
from kiss_imu.config.params import TRAINED_VARIANTS
from kiss_imu.graph.sequence import Solver
from kiss_imu.imu import in_motion_densities
from kiss_imu.errors import InputError, ParamsError
from kiss_imu.io.artifacts import read_frame_checked, write_json, write_text
from kiss_imu.model.network import save_model
from kiss_imu.train import refresh as label_refresh
from kiss_imu.train.dataset import (GT_COLUMNS, IMU_COLUMNS, LABEL_COLUMNS, NODE_COLUMNS, SequenceSamples,
                                    build_interval_set, ground_truth_states, pseudo_label_states,
                                    split_segments)
from kiss_imu.train.loop import fit

log = logging.getLogger("kiss_imu.stage.train")


def parse_key(params, argv: list[str]) -> tuple[str, str]:
    if len(argv) == 2:
        dataset, variant = argv
    elif len(argv) == 1 and "-" in argv[0]:
        dataset, variant = argv[0].rsplit("-", 1)
    else:
        raise ParamsError(f"arguments {argv}: expected DATASET VARIANT or DATASET-VARIANT")
    if dataset not in params.datasets:
        raise ParamsError(f"dataset {dataset!r}: expected one of {sorted(params.datasets)}")
    if variant not in TRAINED_VARIANTS:
        raise ParamsError(f"variant {variant!r}: expected one of {list(TRAINED_VARIANTS)}")
    return dataset, variant


def sequence_states(params, seq: str, variant: str):
    """Supervisory states of one sequence's scan intervals, or None (supervised, no ground truth)."""
    labels_file = layout.labels_path(params, seq)
    labels = read_frame_checked(labels_file, LABEL_COLUMNS, what="labels")
    if variant == "supervised":
        gt_file = layout.extract_dir(params, seq) / "gt.parquet"
        if not gt_file.exists():
            log.warning("%s: no ground truth (%s); not used by the supervised variant", seq, gt_file)
            return None, labels_file
        gt = read_frame_checked(gt_file, GT_COLUMNS, what="ground truth")
        return ground_truth_states(gt, labels["t_i_ns"].to_numpy(np.int64), labels["t_j_ns"].to_numpy(np.int64),
                                   where=str(gt_file)), gt_file
    pgo_file = layout.refined_pgo_path(params, seq)
    nodes = read_frame_checked(pgo_file, NODE_COLUMNS, what="PGO nodes")
    if len(nodes) == 0:
        raise InputError(f"PGO nodes {pgo_file}: empty; expected one state per scan")
    nodes = nodes.sort_values("t_ns")
    return (pseudo_label_states(labels, nodes, where=str(labels_file), anchor=params.train.label_anchor),
            labels_file)


def sequence_samples(seq, states, imu, weight_fn, p):
    """Train and validation samples of one sequence (split by edge, then segments) and their counts."""
    fit, tr, val, va = split_segments(states, p.segment_intervals, p.val_fraction, p.data_ratio)
    t_ns, m = imu
    parts = [SequenceSamples(seq, t_ns, m, segs.take(idx), weight_fn(segs.t_i_ns, segs.t_j_ns)[idx])
             for segs, idx in ((fit, tr), (val, va))]
    counts = {"samples": len(fit) + len(val), "usable": int(fit.usable.sum() + val.usable.sum()),
              "train": len(tr), "val": len(va), "dropped": dict(states.dropped)}
    return parts[0], parts[1], counts


def refresh_inputs(params, seq: str, imu) -> label_refresh.RefreshInputs:
    """Everything a refresh of `seq` reuses: ICP edges and scores, the select stage's scorer, PGO states."""
    from kiss_imu.graph.sequence import edges_to_poses, states_from_nodes
    from kiss_imu.information.table import has_information, information_from_table
    from kiss_imu.io.scans import ScanReader, read_extrinsic
    from kiss_imu.labels.sequence import EdgeScorer

    ext = layout.extract_dir(params, seq)
    icp_file, pgo_file = layout.refined_icp_path(params, seq), layout.refined_pgo_path(params, seq)
    icp = read_frame_checked(icp_file, ("t_i_ns", "t_j_ns", "x", "y", "z", "qx", "qy", "qz", "qw", "ok"),
                             what="ICP edges", all_columns=True)
    nodes = read_frame_checked(pgo_file, NODE_COLUMNS, what="PGO nodes").sort_values("node")
    t = nodes["t_ns"].to_numpy(np.int64)
    labels = read_frame_checked(layout.labels_path(params, seq), ("t_i_ns", "source"), what="labels")
    # The pgo stage trims edges outside the IMU stream: refresh the edges it kept.
    icp = icp[np.isin(icp["t_i_ns"].to_numpy(np.int64), t[:-1])].reset_index(drop=True)
    labels = labels[np.isin(labels["t_i_ns"].to_numpy(np.int64), t[:-1])].reset_index(drop=True)
    if (len(t) != len(icp) + 1 or len(labels) != len(icp) or np.any(t[:-1] != icp["t_i_ns"].to_numpy())
            or np.any(t[1:] != icp["t_j_ns"].to_numpy())):
        raise InputError(f"{pgo_file}: node times do not match the edges of {icp_file} "
                         f"({len(t)} nodes, {len(icp)} edges); expected edge k from node k to node k+1")
    T = edges_to_poses(icp)
    ok = icp["ok"].to_numpy(bool) & np.isfinite(T).all((1, 2))
    T[~ok] = np.eye(4)
    o = params.overlap
    # the select stage's scorer (same scans, deskewing, voxels); it names a node without a scan
    score = EdgeScorer(ScanReader(ext), t[:-1], t[1:], read_extrinsic(ext), o.voxel_size, o.distance, o.max_range,
                       params.labels.deskew_overlap)
    s_icp, n_icp = np.full(len(T), np.nan), np.zeros(len(T), np.int64)
    if params.labels.source == "select":
        s_icp, n_icp = score.score_all({"icp": (T, ok)})["icp"]
    pgo = states_from_nodes(nodes)
    return label_refresh.RefreshInputs(seq, imu[0], imu[1], t, T, ok, s_icp, n_icp, score, pgo,
                                       labels["source"].to_numpy(str), _stage.imu_noise(params, seq),
                                       information_from_table(icp) if has_information(icp) else None,
                                       icp["fail_reason"].to_numpy(str) == "degenerate" if "fail_reason" in icp else None)


class LabelRefresher:
    """fit()'s refresh callback: new labels for every training sequence from the network. Each
    refresh starts from the previous one's PGO solution and sources; state() / restore() carry
    them through a checkpoint (kiss_imu.train.loop.fit)."""

    def __init__(self, params, imus, weight_fns):
        p, g = params.train, params.pgo
        self.p, self.integration, self.imus, self.weight_fns = p, g.integration, imus, weight_fns
        self.settings = label_refresh.RefreshSettings(
            w_icp=g.w_icp, solver=Solver.from_params(g), selection_z=params.labels.selection_z,
            bias_prior_scale=p.learned_bias_prior_scale, label_anchor=p.label_anchor,
            label_source=params.labels.source)
        self.inputs = {seq: refresh_inputs(params, seq, imus[seq]) for seq in imus}

    def __call__(self, net, epoch):
        p = self.p
        train_parts, val_parts, switched, total = [], [], 0, 0
        for seq, inp in self.inputs.items():
            res = label_refresh.refresh_sequence(net, inp, self.settings)
            inp.pgo, inp.sources = res.pgo, res.sources
            switched += res.switched
            total += len(res.sources)
            tr, va, _ = sequence_samples(seq, res.states, self.imus[seq], self.weight_fns[seq], p)
            train_parts.append(tr)
            val_parts.append(va)
        log.info("epoch %d: labels refreshed, %d of %d switched source", epoch, switched, total)
        ctx = p.network.context
        return (build_interval_set(train_parts, ctx, self.integration),
                build_interval_set(val_parts, ctx, self.integration), switched / max(total, 1))

    def state(self) -> dict:
        return {seq: (inp.pgo, inp.sources) for seq, inp in self.inputs.items()}

    def restore(self, state: dict) -> None:
        if set(state) != set(self.inputs):
            raise InputError(f"checkpoint's label refresh covers sequences {sorted(state)}; this run trains on "
                             f"{sorted(self.inputs)}")
        for seq, (pgo, sources) in state.items():
            self.inputs[seq].pgo, self.inputs[seq].sources = pgo, sources


def train_params_for(params, dataset: str, imus: dict | None = None, intervals_s=None):
    """The train section with the network's densities starting where the fixed-weight graphs' are,
    and the correction heads' units at least the unit's turn-on bias spread.

    Densities: the dataset unit's noise model, raised (pgo.imu_noise: recording) to the largest
    in-motion densities of the training recordings `imus` ({seq: (t_ns, m)}) over their median label
    interval (`intervals_s`, seconds; imu/in_motion.py): the measurement the fixed-weight graphs
    make, no ground truth. Started at the datasheet's instead, the quadruped's eta was still climbing
    when training ended (the validation NLL falling 0.4-0.7 nats an epoch at the end, velocity NEES
    15-37 against the truth; docs/training.md, "Where the densities start").

    Units: Adam moves an output by about lr units per weight and step, so a training run of ~80
    steps reaches some 8 units: at 0.1 m/s^2 a consumer unit's 1.5 m/s^2 bias is out of reach, and
    the loss then bought velocity with a wrong roll rate instead (docs/training.md, "Correction units")."""
    p, noise = params.train, params.datasets[dataset].imu_noise
    gyro_density, acc_density = noise.gyro_noise_density, noise.accel_noise_density
    if params.pgo.imu_noise == "recording" and imus and intervals_s is not None and len(intervals_s):
        window_s = float(np.median(intervals_s))
        for seq, (t_ns, m) in sorted(imus.items()):
            measured = in_motion_densities(t_ns, m[:, :3], m[:, 3:], window_s)
            if measured is None:
                log.warning("%s: too short to measure its in-motion IMU densities; eta starts at the model's", seq)
                continue
            gyro_density, acc_density = max(gyro_density, measured.gyro), max(acc_density, measured.accel)
        log.info("%s: eta starts at gyro %.3g rad/s/sqrt(Hz), accel %.3g m/s^2/sqrt(Hz) (model %.3g, %.3g)",
                 dataset, gyro_density, acc_density, noise.gyro_noise_density, noise.accel_noise_density)
    net_cfg = p.network.model_copy(update={
        "gyro_eta_init": p.network.gyro_eta_init or gyro_density ** 2,
        "acc_eta_init": p.network.acc_eta_init or acc_density ** 2,
        "gyro_scale": max(p.network.gyro_scale, noise.gyro_bias_sigma),
        "acc_scale": max(p.network.acc_scale, noise.accel_bias_sigma)})
    return p.model_copy(update={"network": net_cfg})


def main(params, argv):
    dataset, variant = parse_key(params, argv)
    p = params.train
    torch.set_num_threads(p.threads)
    seqs = params.sequences_of(dataset, "train")
    weighted = variant in ("gmm", "supervised")
    weights_df = None
    if weighted:
        from kiss_imu.motion.weights import window_weights_at
        weights_df = read_frame_checked(layout.gmm_dir(dataset) / "weights.parquet",
                                        ("sequence", "t_start_ns", "t_end_ns", "weight"), what="GMM weights")
    if p.refresh_every > 0 and variant == "supervised":
        raise ParamsError(f"train.refresh_every = {p.refresh_every} with variant 'supervised': ground-truth "
                          "labels are not refreshed; expected 0 (or train only plain/gmm with refresh)")
    train_parts, val_parts, counts, sources, imus, weight_fns, intervals = [], [], {}, [], {}, {}, []
    for seq in seqs:
        states, source = sequence_states(params, seq, variant)
        if states is None:
            continue
        sources.append(str(source))
        intervals.append((states.t_j_ns - states.t_i_ns) * 1e-9)
        imu = read_frame_checked(layout.extract_dir(params, seq) / "imu.parquet", IMU_COLUMNS, what="IMU table")
        imus[seq] = (imu["t_ns"].to_numpy(np.int64), imu[list(IMU_COLUMNS[1:])].to_numpy(np.float64))
        weight_fns[seq] = ((lambda a, b, seq=seq: window_weights_at(weights_df, a, b, sequence=seq)) if weighted
                           else (lambda a, b: np.ones(len(a))))
        tr, va, counts[seq] = sequence_samples(seq, states, imus[seq], weight_fns[seq], p)
        train_parts.append(tr)
        val_parts.append(va)
    if not train_parts:
        raise InputError(f"dataset {dataset!r}, variant {variant!r}: no training sequence has "
                         f"{'ground truth' if variant == 'supervised' else 'labels'} (sequences {seqs})")
    ctx = p.network.context
    train_set = build_interval_set(train_parts, ctx, params.pgo.integration)
    val_set = build_interval_set(val_parts, ctx, params.pgo.integration)
    if len(train_set) < p.min_intervals:
        raise InputError(f"dataset {dataset!r}, variant {variant!r}: {len(train_set)} usable training samples "
                         f"in {sources}; expected at least train.min_intervals = {p.min_intervals}. "
                         f"Per sequence: {counts}; IMU coverage drops: {train_set.dropped}")
    out = layout.model_dir(dataset, variant)
    ckpt = out / "checkpoint.pt"
    refresher = None
    if p.refresh_every > 0:
        refresher = LabelRefresher(params, imus, weight_fns)
    p = train_params_for(params, dataset, imus, np.concatenate(intervals))
    res = fit(train_set, val_set, p, checkpoint=ckpt, progress=True, refresh=refresher)
    metrics = {"dataset": dataset, "variant": variant, "sequences": counts, **res.metrics,
               "nonfinite_first": res.nonfinite[:20]}
    curves = pd.DataFrame(res.curves)
    write_json(metrics, out / "metrics.json")
    write_text(curves.to_csv(index=False, lineterminator="\n", float_format="%.9g"), out / "curves.csv")
    save_model(res.net, out / "model.pt", extra={"dataset": dataset, "variant": variant,
                                                 "gravity": p.gravity, "best_epoch": res.metrics["best_epoch"]})
    ckpt.unlink(missing_ok=True)


if __name__ == "__main__":
    _stage.run(main)
