"""Inference-time PGO over a whole sequence: ICP edges + (corrected) IMU, fixed or adaptive weights.

Nodes are the ICP scan times (the first edge's t_i, then every edge's t_j). IMU factors
join consecutive nodes; ICP factors join them where the edge is usable (ok, not withheld
by an outage, non-zero information). The solver is kiss_imu.graph.solve_chain.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from kiss_imu.errors import InputError
from kiss_imu.eval.adaptive import (Repairs, adaptive_icp_information, adaptive_imu_information,
                                    fixed_icp_information, fixed_imu_information)
from kiss_imu.graph import ImuFactors, PoseFactors, Prior, initial_states, solve_chain
from kiss_imu.imu import cut_intervals, density_to_variance, preintegrate

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Edges:
    """Consecutive ICP edges: times (E,), relative poses (E,4,4) of j in i, overlap (E,), ok (E,)."""

    t_i_ns: np.ndarray
    t_j_ns: np.ndarray
    T: np.ndarray
    overlap: np.ndarray
    ok: np.ndarray

    @classmethod
    def from_table(cls, df, source: str = "ICP edges") -> "Edges":
        t_i = df["t_i_ns"].to_numpy(np.int64)
        t_j = df["t_j_ns"].to_numpy(np.int64)
        if len(t_i) == 0:
            raise InputError(f"{source}: no edges")
        if np.any(t_i[1:] != t_j[:-1]):
            k = int(np.flatnonzero(t_i[1:] != t_j[:-1])[0])
            raise InputError(f"{source}: edge {k + 1} starts at {t_i[k + 1]} ns but edge {k} ends at {t_j[k]} ns; "
                             "expected a chain of consecutive scans")
        T = np.tile(np.eye(4), (len(t_i), 1, 1))
        T[:, :3, :3] = Rotation.from_quat(df[["qx", "qy", "qz", "qw"]].to_numpy(np.float64)).as_matrix()
        T[:, :3, 3] = df[["x", "y", "z"]].to_numpy(np.float64)
        return cls(t_i, t_j, T, df["overlap"].to_numpy(np.float64), df["ok"].to_numpy(bool))

    @property
    def t_nodes(self) -> np.ndarray:
        return np.concatenate([self.t_i_ns[:1], self.t_j_ns])


@dataclass(frozen=True)
class Weights:
    """How information is built: 'fixed' uses w_*; 'adaptive' eq. 11 with kappa/tau.

    icp / imu override the mode for one sensor (None: as mode), e.g. adaptive IMU information
    with fixed ICP weights, to tell which half of eq. 11 helps (benchmarks/weights_ablation.py).
    """

    mode: Literal["fixed", "adaptive"]
    w_icp: float = 1.0
    w_rot: float = 1.0
    w_vel: float = 1.0
    w_pos: float = 1.0
    kappa_r: float = 1.0
    kappa_p: float = 1.0
    tau_R: float = 1.0
    tau_v: float = 1.0
    tau_p: float = 1.0
    imu_information: Literal["block", "full"] = "block"
    min_variance: float = 1e-12
    icp: Literal["fixed", "adaptive"] | None = None
    imu: Literal["fixed", "adaptive"] | None = None


@dataclass(frozen=True)
class Solver:
    """Solver settings shared with the training-time PGO (the `pgo` section)."""

    prior_rot: float = 1e4
    prior_vel: float = 1e2
    prior_pos: float = 1e6
    robust: str = "none"
    robust_scale: float = 3.0
    max_iterations: int = 20
    rel_tol: float = 1e-6
    window: int = 0  # 0: the whole sequence at once
    window_prior: float = 1e8
    gravity: float = 9.81
    init_duration: float = 1.0


@dataclass
class FusionResult:
    t_ns: np.ndarray
    R: np.ndarray
    p: np.ndarray
    v: np.ndarray
    icp_used: int
    icp_withheld: int
    converged: bool
    iterations: int
    repairs: dict = field(default_factory=dict)


def fuse(t_imu_ns: np.ndarray, gyro: np.ndarray, acc: np.ndarray, eta: np.ndarray | None, edges: Edges,
         weights: Weights, withheld: np.ndarray | None = None, solver: Solver = Solver()) -> FusionResult:
    """Solve the whole-sequence pose graph; eta (N, 6) noise densities [gyro, acc] for adaptive weights."""
    withheld = np.zeros(len(edges.t_i_ns), bool) if withheld is None else np.asarray(withheld, bool)
    iv = cut_intervals(t_imu_ns, edges.t_i_ns, edges.t_j_ns)
    g_steps, a_steps = iv.gather(gyro), iv.gather(acc)
    icp_mode, imu_mode = weights.icp or weights.mode, weights.imu or weights.mode
    for name, m in (("mode", weights.mode), ("icp", icp_mode), ("imu", imu_mode)):
        if m not in ("fixed", "adaptive"):
            raise ValueError(f"weights.{name} = {m!r}: expected 'fixed' or 'adaptive'")
    r_icp, r_imu = Repairs(), Repairs()
    if imu_mode == "adaptive":
        if eta is None:
            raise InputError("adaptive weights need the network's noise densities eta; got none")
        e_steps = iv.gather(eta)
        pre = preintegrate(g_steps, a_steps, iv.dt, iv.mask,
                           density_to_variance(e_steps[..., :3], iv.dt), density_to_variance(e_steps[..., 3:], iv.dt))
        pre = pre.numpy()
        imu_info, r_imu = adaptive_imu_information(pre.cov, weights.tau_R, weights.tau_v, weights.tau_p,
                                                   weights.imu_information, weights.min_variance)
    else:
        pre = preintegrate(g_steps, a_steps, iv.dt, iv.mask).numpy()
        imu_info = fixed_imu_information(len(edges.t_i_ns), weights.w_rot, weights.w_vel, weights.w_pos)
    if icp_mode == "adaptive":
        icp_info, r_icp = adaptive_icp_information(edges.overlap, weights.kappa_r, weights.kappa_p)
    else:
        icp_info = fixed_icp_information(len(edges.t_i_ns), weights.w_icp)
    repairs = Repairs(r_icp.nan_overlap, r_imu.floored_covariances)
    n_edges = len(edges.t_i_ns)
    idx = np.arange(n_edges)
    usable = edges.ok & ~withheld & (np.linalg.eigvalsh(icp_info)[:, 0] > 0)
    t_nodes = edges.t_nodes
    gravity = (0.0, 0.0, -solver.gravity)
    init = initial_states(t_nodes, edges.T, edges.ok & ~withheld, pre, gravity, solver.init_duration)
    pose = PoseFactors(idx[usable], idx[usable] + 1, edges.T[usable], icp_info[usable])
    imu = ImuFactors.from_preintegrated(idx, idx + 1, pre, imu_info)
    # The first node is anchored where initialisation put it, as in the training-time graph.
    prior = Prior(init.R[0].copy(), init.p[0].copy(), init.v[0].copy(),
                  np.diag([solver.prior_rot] * 3 + [solver.prior_vel] * 3 + [solver.prior_pos] * 3), 0)
    res = solve_chain(t_nodes, init, pose if len(pose) else None, imu, prior, robust=solver.robust,
                      robust_scale=solver.robust_scale, gravity=gravity, max_iterations=solver.max_iterations,
                      rel_tol=solver.rel_tol,
                      window=solver.window or None, window_prior_info=np.eye(9) * solver.window_prior)
    log.info("PGO (ICP %s, IMU %s): %d nodes, %d ICP factors (%d withheld), cost %.4g -> %.4g in %d iterations",
             icp_mode, imu_mode, len(t_nodes), int(usable.sum()), int(withheld.sum()), res.cost_initial, res.cost,
             res.iterations)
    X = res.states
    return FusionResult(t_nodes, X.R, X.p, X.v, int(usable.sum()), int(withheld.sum()), bool(res.converged),
                        int(res.iterations), repairs.as_dict())
