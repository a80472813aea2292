"""Pseudo-label refresh (paper Fig. 2a): re-run the PGO and the overlap selection with the
current network's corrected IMU and learned covariance.

Per sequence, the parts that do not depend on the network are computed once and reused
for every refresh: the ICP edges and their overlap scores s_ICP, and the scans' voxelised
clouds with their KD-trees (`kiss_imu.lidar.prepare`). A refresh then
1. corrects the IMU stream with the network (`infer_stream`) and preintegrates it between
   the PGO nodes with the learned densities (eq. 2, 3, 5);
2. solves the chain graph (`kiss_imu.graph.solve_chain`): ICP between-pose factors with
   information w_icp I, IMU factors with the inverse propagated covariance, node 0 held
   by a prior at the previous PGO solution, warm-started there;
3. scores each PGO relative pose with the symmetric overlap (eq. 7) and keeps, per edge,
   the source by the select stage's rule and builds the label table with its own function
   (`kiss_imu.labels.label_table`: `choose` with the `selection_z` margin, then the chained
   supervisory states, restarting at the PGO state after an invalid edge), and turns it into
   training states with `pseudo_label_states`, exactly as for the select stage's labels.
The share of edges whose source changed is reported (curves.csv: label_switch_share).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from kiss_imu import graph
from kiss_imu import imu as imu_math
from kiss_imu.graph.sequence import nodes_frame
from kiss_imu.labels.selection import label_table, score_margin
from kiss_imu.lidar import PreparedScan, lidar_pose_from_imu, overlap
from kiss_imu.model.network import ImuNet, infer_stream
from kiss_imu.train.dataset import EdgeStates, pseudo_label_states

log = logging.getLogger(__name__)


@dataclass
class RefreshInputs:
    """What one sequence's refresh needs; built once per training run."""

    name: str
    t_imu_ns: np.ndarray  # (N,) int64
    imu: np.ndarray  # (N, 6) raw gx..az
    node_t_ns: np.ndarray  # (E+1,) int64 PGO node (scan) times
    icp_T: np.ndarray  # (E, 4, 4) ICP relative poses, IMU frame (node k+1 in node k)
    icp_ok: np.ndarray  # (E,) bool
    s_icp: np.ndarray  # (E,) overlap score of each ICP pose (fixed)
    scans: list[PreparedScan]  # (E+1) voxelised scans with KD-trees, LiDAR frame
    T_imu_lidar: np.ndarray  # (4, 4)
    pgo: graph.States  # current PGO solution: warm start and node-0 anchor
    sources: np.ndarray  # (E,) 'icp' | 'pgo' of the labels in use


@dataclass(frozen=True)
class RefreshSettings:
    w_icp: float  # ICP factor information (paper's w1), per dimension
    overlap_distance: float  # eq. 7 neighbour distance, m
    max_iterations: int = 20
    rel_tol: float = 1e-6
    selection_z: float = 2.0  # as pgo.selection_z
    prior_information: tuple[float, float, float] = (1e8, 1e8, 1e8)  # node-0 prior [rot, vel, pos]
    gravity: float = 9.81
    label_anchor: str = "chain"  # as train.label_anchor: how training states are formed


@dataclass
class RefreshResult:
    states: EdgeStates
    sources: np.ndarray
    s_pgo: np.ndarray
    switched: int
    pgo: graph.States


def refresh_sequence(net: ImuNet, inp: RefreshInputs, s: RefreshSettings) -> RefreshResult:
    """New pseudo-labels of one sequence with the network's IMU; see the module docstring."""
    sigma, eta = infer_stream(net, inp.imu)
    corrected = inp.imu + sigma
    t = np.asarray(inp.node_t_ns, np.int64)
    cut = imu_math.cut_intervals(inp.t_imu_ns, t[:-1], t[1:])
    m = torch.from_numpy(cut.gather(corrected))
    var = imu_math.density_to_variance(torch.from_numpy(cut.gather(eta)), torch.from_numpy(cut.dt))
    pre = imu_math.preintegrate(m[..., :3], m[..., 3:], cut.dt, cut.mask, var[..., :3], var[..., 3:])
    pre_np = pre.numpy()
    cov = 0.5 * (pre_np.cov + np.swapaxes(pre_np.cov, 1, 2))
    info = np.linalg.inv(cov)
    info = 0.5 * (info + np.swapaxes(info, 1, 2))
    n_edges = len(t) - 1
    idx = np.arange(n_edges)
    imu_f = graph.ImuFactors.from_preintegrated(idx, idx + 1, pre_np, info)
    ok = np.flatnonzero(np.asarray(inp.icp_ok, bool))
    pose_f = graph.PoseFactors(ok, ok + 1, np.asarray(inp.icp_T)[ok],
                               np.repeat((s.w_icp * np.eye(6))[None], len(ok), 0))
    prior = graph.Prior(inp.pgo.R[0].copy(), inp.pgo.p[0].copy(), inp.pgo.v[0].copy(),
                        np.diag(np.repeat(np.asarray(s.prior_information, np.float64), 3)))
    res = graph.solve_chain(t, inp.pgo, pose_f, imu_f, prior, gravity=(0.0, 0.0, -s.gravity),
                            max_iterations=s.max_iterations, rel_tol=s.rel_tol)
    rel_pgo = graph.relative_poses(res.states)
    s_pgo = np.array([overlap(inp.scans[k], inp.scans[k + 1], lidar_pose_from_imu(rel_pgo[k], inp.T_imu_lidar),
                              s.overlap_distance) for k in range(n_edges)])
    icp_ok = np.asarray(inp.icp_ok, bool)
    pgo_ok = np.isfinite(rel_pgo).all((1, 2))
    n_vox = np.array([inp.scans[k].n + inp.scans[k + 1].n for k in range(n_edges)])
    margin = score_margin(np.asarray(inp.s_icp, np.float64), n_vox, s_pgo, n_vox, s.selection_z)
    X = res.states
    edges = pd.DataFrame({"edge": idx.astype(np.int32), "t_i_ns": t[:-1], "t_j_ns": t[1:]})
    labels = label_table(edges, np.asarray(inp.icp_T), icp_ok, rel_pgo, pgo_ok, np.asarray(inp.s_icp, np.float64),
                         s_pgo, margin, X.select(slice(0, n_edges)))
    sources = labels["source"].to_numpy(str)
    use_pgo = sources == "pgo"
    states = pseudo_label_states(labels, nodes_frame(t, X), where=inp.name, anchor=s.label_anchor)
    switched = int((sources != np.asarray(inp.sources)).sum())
    log.info("refresh %s: %d of %d labels switched source (%d now from PGO), PGO cost %.4g -> %.4g",
             inp.name, switched, n_edges, int(use_pgo.sum()), res.cost_initial, res.cost)
    return RefreshResult(states, sources, s_pgo, switched, X)
