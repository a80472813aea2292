"""Pseudo-label refresh (paper Fig. 2a): re-run the PGO and the overlap selection with the
current network's corrected IMU and learned covariance.

Per sequence, the parts that do not depend on the network are computed once and reused
for every refresh: the ICP edges and their overlap scores s_ICP, and the scorer of the select
stage (`kiss_imu.labels.sequence.EdgeScorer`: the same scans, deskewing and voxels, so a source
cannot switch from how it was scored). A refresh then
1. corrects the IMU stream with the network (`infer_stream`) and preintegrates it between
   the PGO nodes with the learned densities (eq. 2, 3, 5);
2. solves the sequence's graph (`kiss_imu.graph.sequence.solve_sequence`, the one every stage
   uses): ICP between-pose factors with each edge's registration information times w_icp,
   bias-aware IMU factors with the inverse propagated covariance of the learned densities,
   the residual bias with the tighter prior of learned variants, warm-started at the previous
   PGO solution;
3. scores each PGO relative pose with the symmetric overlap (eq. 7; only for the overlap rule)
   and keeps, per edge, the source by the select stage's rule (or the one source `labels.source`
   names) and builds
   the label table with its own function (`kiss_imu.labels.label_table`: `choose` with the
   `selection_z` margin, then the chained supervisory states, restarting at the PGO state after
   an invalid edge), and turns it into
   training states with `pseudo_label_states`, exactly as for the select stage's labels.
The share of edges whose source changed is reported (curves.csv: label_switch_share).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pandas as pd

from kiss_imu import graph
from kiss_imu.graph.sequence import Edges, Solver, Weights, nodes_frame, solve_sequence
from kiss_imu.information import ImuNoise
from kiss_imu.labels.selection import label_table, score_margin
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
    s_icp: np.ndarray  # (E,) overlap score of each ICP pose (fixed; NaN when labels.source names one source)
    n_icp: np.ndarray  # (E,) voxels each s_icp was computed over
    score: Callable[[int, np.ndarray], tuple[float, int]]  # (edge, IMU-frame pose) -> (overlap, voxels)
    pgo: graph.States  # current PGO solution: warm start and node-0 anchor
    sources: np.ndarray  # (E,) 'icp' | 'pgo' of the labels in use
    noise: ImuNoise  # the dataset's IMU noise model (bias random walk and prior)
    icp_info: np.ndarray | None = None  # (E, 6, 6) each edge's registration information (None: fallback)
    icp_degenerate: np.ndarray | None = None  # (E,) flagged for a degenerate scene only (kept in the graph)


@dataclass(frozen=True)
class RefreshSettings:
    w_icp: float = 1.0  # the paper's w1: multiplier on each edge's ICP information
    solver: Solver = Solver()  # the pgo section's solver settings
    selection_z: float = 2.0  # as labels.selection_z
    bias_prior_scale: float = 1.0  # as train.learned_bias_prior_scale
    label_anchor: str = "chain"  # as train.label_anchor: how training states are formed
    label_source: str = "pgo"  # as labels.source: the refresh labels edges as the select stage does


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
    n_edges = len(t) - 1
    idx = np.arange(n_edges)
    edges = Edges(t[:-1], t[1:], np.asarray(inp.icp_T), np.asarray(inp.s_icp, np.float64),
                  np.asarray(inp.icp_ok, bool), inp.icp_info, inp.icp_degenerate)
    warm = graph.States(inp.pgo.R, inp.pgo.p, inp.pgo.v)  # the corrected IMU carries (almost) no bias
    res = solve_sequence(inp.t_imu_ns, corrected[:, :3], corrected[:, 3:], edges, inp.noise,
                         Weights("adaptive", icp="fixed", w_icp=s.w_icp), eta=eta, solver=s.solver, init=warm,
                         bias_prior_scale=s.bias_prior_scale, source=f"refresh {inp.name}")
    rel_pgo = graph.relative_poses(res.states)
    icp_ok = np.asarray(inp.icp_ok, bool)
    pgo_ok = np.isfinite(rel_pgo).all((1, 2))
    s_pgo, margin = np.full(n_edges, np.nan), np.full(n_edges, np.nan)
    if s.label_source == "select":  # only the overlap rule reads scores
        n_pgo = np.zeros(n_edges, np.int64)
        for k in np.flatnonzero(pgo_ok):
            s_pgo[k], n_pgo[k] = inp.score(int(k), rel_pgo[k])
        margin = score_margin(np.asarray(inp.s_icp, np.float64), inp.n_icp, s_pgo, n_pgo, s.selection_z)
    X = res.states
    edges = pd.DataFrame({"edge": idx.astype(np.int32), "t_i_ns": t[:-1], "t_j_ns": t[1:]})
    labels = label_table(edges, np.asarray(inp.icp_T), icp_ok, rel_pgo, pgo_ok, np.asarray(inp.s_icp, np.float64),
                         s_pgo, margin, X.select(slice(0, n_edges)), mode=s.label_source)
    sources = labels["source"].to_numpy(str)
    use_pgo = sources == "pgo"
    states = pseudo_label_states(labels, nodes_frame(t, X), where=inp.name, anchor=s.label_anchor)
    switched = int((sources != np.asarray(inp.sources)).sum())
    log.info("refresh %s: %d of %d labels switched source (%d now from PGO), PGO cost %.4g",
             inp.name, switched, n_edges, int(use_pgo.sum()), res.summary["cost"])
    return RefreshResult(states, sources, s_pgo, switched, X)
