"""Fixed-weight PGO of one sequence: ICP edges + raw-IMU preintegration -> node states.

This is the `pgo` stage's library half (the stage only reads and writes artifacts). With
the raw IMU it is also the `baseline` variant's trajectory. Nodes are the ICP scan
times (first edge's t_i, then every edge's t_j); edge e joins nodes e and e+1.
Edges the IMU stream does not cover (a recording whose IMU starts late or stops early)
are trimmed at the ends, logged and counted; ICP edges with ok = False get an IMU factor
only.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import torch

from kiss_imu import lie
from kiss_imu.errors import InputError
from kiss_imu.graph.factors import ImuFactors, PoseFactors, Prior, States
from kiss_imu.graph.init import initial_states
from kiss_imu.graph.lm import SolveResult, solve_chain
from kiss_imu.imu import cut_intervals, preintegrate

log = logging.getLogger(__name__)

__all__ = ["EDGE_COLUMNS", "NODE_COLUMNS", "PgoOutput", "edges_to_poses", "run_pgo", "nodes_frame",
           "states_from_nodes"]

EDGE_COLUMNS = ["edge", "t_i_ns", "t_j_ns", "x", "y", "z", "qx", "qy", "qz", "qw", "ok"]
NODE_COLUMNS = ["node", "t_ns", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "vz"]
IMU_COLUMNS = ["t_ns", "gx", "gy", "gz", "ax", "ay", "az"]


@dataclass
class PgoOutput:
    nodes: pd.DataFrame
    result: SolveResult
    summary: dict = field(default_factory=dict)


def edges_to_poses(df: pd.DataFrame, prefix: str = "") -> np.ndarray:
    """(E,4,4) relative poses from the `<prefix>x..qw` columns; a row with a NaN stays NaN."""
    cols = [prefix + c for c in ["x", "y", "z", "qx", "qy", "qz", "qw"]]
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise InputError(f"pose table lacks column(s) {missing}; it has {list(df.columns)}")
    v = df[cols].to_numpy(np.float64)
    T = np.full((len(df), 4, 4), np.nan)
    ok = np.isfinite(v).all(1)
    T[ok] = np.eye(4)
    T[ok, :3, :3] = lie.quat_to_matrix(v[ok, 3:])
    T[ok, :3, 3] = v[ok, :3]
    return T


def nodes_frame(t_ns: np.ndarray, X: States) -> pd.DataFrame:
    q = lie.matrix_to_quat(X.R)
    return pd.DataFrame({
        "node": np.arange(len(t_ns), dtype=np.int32), "t_ns": np.asarray(t_ns, dtype=np.int64),
        "x": X.p[:, 0], "y": X.p[:, 1], "z": X.p[:, 2],
        "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3],
        "vx": X.v[:, 0], "vy": X.v[:, 1], "vz": X.v[:, 2]})


def states_from_nodes(nodes: pd.DataFrame) -> States:
    R = lie.quat_to_matrix(nodes[["qx", "qy", "qz", "qw"]].to_numpy(np.float64))
    return States(R, nodes[["x", "y", "z"]].to_numpy(np.float64), nodes[["vx", "vy", "vz"]].to_numpy(np.float64))


def _check_edges(edges: pd.DataFrame, source: str) -> None:
    if len(edges) == 0:
        raise InputError(f"{source}: no ICP edges; expected at least one scan pair")
    ti, tj = edges["t_i_ns"].to_numpy(), edges["t_j_ns"].to_numpy()
    if np.any(tj <= ti):
        k = int(np.flatnonzero(tj <= ti)[0])
        raise InputError(f"{source}: edge {k} has t_j_ns {tj[k]} <= t_i_ns {ti[k]}; expected increasing times")
    gap = np.flatnonzero(ti[1:] != tj[:-1])
    if gap.size:
        k = int(gap[0])
        raise InputError(f"{source}: edges {k} and {k + 1} do not chain (t_j_ns {tj[k]} != next t_i_ns "
                         f"{ti[k + 1]}); expected one row per consecutive scan pair")
    bad = edges["ok"].to_numpy(bool) & ~np.isfinite(edges[["x", "y", "z", "qx", "qy", "qz", "qw"]].to_numpy()).all(1)
    if bad.any():
        raise InputError(f"{source}: edge {int(np.flatnonzero(bad)[0])} has ok = True but a NaN pose "
                         f"({int(bad.sum())} such edges)")


def run_pgo(imu: pd.DataFrame, edges: pd.DataFrame, params, source: str = "ICP edges") -> PgoOutput:
    """Solve the fixed-weight graph of one sequence (params: a ``PgoParams``)."""
    _check_edges(edges, source)
    t_imu = imu["t_ns"].to_numpy(np.int64)
    ti, tj = edges["t_i_ns"].to_numpy(np.int64), edges["t_j_ns"].to_numpy(np.int64)
    covered = (ti >= t_imu[0]) & (tj <= t_imu[-1])
    if not covered.any():
        raise InputError(f"{source}: no edge lies inside the IMU stream [{t_imu[0]}, {t_imu[-1]}] ns")
    first, last = int(np.argmax(covered)), len(covered) - int(np.argmax(covered[::-1])) - 1
    if not covered[first:last + 1].all():
        raise InputError(f"{source}: the IMU stream has a gap inside the scans (edge "
                         f"{first + int(np.argmin(covered[first:last + 1]))} is not covered)")
    trimmed = len(edges) - (last - first + 1)
    if trimmed:
        log.warning("pgo: %d edges outside the IMU stream trimmed (%d at the start, %d at the end)",
                    trimmed, first, len(edges) - 1 - last)
    edges = edges.iloc[first:last + 1].reset_index(drop=True)
    ti, tj = ti[first:last + 1], tj[first:last + 1]
    t_nodes = np.concatenate([ti[:1], tj])
    g = np.array([0.0, 0.0, -params.gravity])

    iv = cut_intervals(t_imu, ti, tj)
    gyro = imu[["gx", "gy", "gz"]].to_numpy(np.float64)
    acc = imu[["ax", "ay", "az"]].to_numpy(np.float64)
    with torch.no_grad():
        pre = preintegrate(iv.gather(gyro), iv.gather(acc), iv.dt, iv.mask).numpy()

    ok = edges["ok"].to_numpy(bool)
    T_icp = edges_to_poses(edges)
    T_icp[~ok] = np.eye(4)  # failed registrations are not used; keep the arrays finite
    init = initial_states(t_nodes, T_icp, ok, pre, gravity=g, duration=params.init_duration)
    e = np.arange(len(edges))
    n_ok = int(ok.sum())
    from kiss_imu.eval.adaptive import fixed_icp_information, fixed_imu_information  # eval imports graph

    pose_f = PoseFactors(e[ok], e[ok] + 1, T_icp[ok], fixed_icp_information(n_ok, params.w_icp))
    imu_f = ImuFactors(e, e + 1, pre.dR, pre.dv, pre.dp, pre.dt_total,
                       fixed_imu_information(len(e), params.w_rot, params.w_vel, params.w_pos))
    prior_info = np.diag([params.prior_rot] * 3 + [params.prior_vel] * 3 + [params.prior_pos] * 3)
    prior = Prior(init.R[0], init.p[0], init.v[0], prior_info)
    window = params.window or None
    res = solve_chain(t_nodes, init, pose_f, imu_f, prior, robust=params.robust,
                      robust_scale=params.robust_scale, gravity=g, max_iterations=params.max_iterations,
                      rel_tol=params.rel_tol,
                      window=window, window_prior_info=np.eye(9) * params.window_prior)
    log.info("pgo: %d nodes, %d ICP + %d IMU factors, cost %.6g -> %.6g in %d iterations (%s)",
             len(t_nodes), n_ok, len(e), res.cost_initial, res.cost, res.iterations,
             "converged" if res.converged else "not converged")
    summary = {"nodes": int(len(t_nodes)), "icp_factors": n_ok, "icp_failed": int((~ok).sum()),
               "imu_factors": int(len(e)), "edges_trimmed": int(trimmed), "cost_initial": res.cost_initial,
               "cost": res.cost, "iterations": res.iterations, "converged": bool(res.converged),
               "windows": res.windows, "costs": res.costs}
    return PgoOutput(nodes_frame(t_nodes, res.states), res, summary)
