"""Selective pseudo-labels (paper Sec. III-B): per edge, the relative pose (ICP or PGO)
with the higher symmetric overlap score, and the supervisory states chained from it.

Scores come from ``kiss_imu.lidar.overlap``. Scans are not deskewed in the extract
artifact, so each scan pair is deskewed with the candidate's own motion (constant
velocity over the pair, the model KISS-ICP uses) before scoring: a hypothesis is
judged with the geometry it implies.

"Higher" means resolvably higher: ICP wins only if its score leads PGO's by at least
``z`` standard errors of the difference (``score_margin``); a difference inside the score's
sampling noise is a tie and goes to PGO, the estimate that fuses both sensors. z = 0 is the
paper's plain comparison. Why: on the simulator the two candidates' scores differ by about
0.001 (the noise of a 0.97 score over ~13k voxels is 0.002) while PGO's pose is the more
accurate on almost every edge; the plain comparison then picks ICP on 40-60 % of edges by chance.
"""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd

from kiss_imu import lie
from kiss_imu.errors import InputError
from kiss_imu.graph import relative_poses
from kiss_imu.graph.factors import States

log = logging.getLogger(__name__)

__all__ = ["choose", "choose_source", "score_margin", "supervisory_states", "score_edge", "LABEL_COLUMNS"]

LABEL_COLUMNS = ["edge", "t_i_ns", "t_j_ns", "s_icp", "s_pgo", "s_margin", "source",
                 "x", "y", "z", "qx", "qy", "qz", "qw",
                 "px", "py", "pz", "rqx", "rqy", "rqz", "rqw", "vx", "vy", "vz", "valid"]


def score_margin(s_icp, n_icp, s_pgo, n_pgo, z: float) -> np.ndarray:
    """z standard errors of s_icp - s_pgo. A symmetric score averages two proportions over the
    voxels of both scans (n = n_a + n_b in all), so its variance is about s (1 - s) / n; the two
    candidates' scores are treated as independent (conservative: they share the scans)."""
    if z < 0:
        raise InputError(f"selection z = {z}: expected >= 0 standard errors")
    s_icp, s_pgo = np.nan_to_num(np.asarray(s_icp, np.float64)), np.nan_to_num(np.asarray(s_pgo, np.float64))
    var = (s_icp * (1 - s_icp) / np.maximum(np.asarray(n_icp, np.float64), 1.0)
           + s_pgo * (1 - s_pgo) / np.maximum(np.asarray(n_pgo, np.float64), 1.0))
    return z * np.sqrt(np.clip(var, 0.0, None))


def choose(s_icp: np.ndarray, s_pgo: np.ndarray, icp_ok: np.ndarray, pgo_ok: np.ndarray,
           margin: np.ndarray | float = 0.0) -> np.ndarray:
    """Source per edge: 'icp' when its score leads PGO's by at least ``margin`` (so with no margin
    an exact tie keeps the measurement; NaN scores lose), else 'pgo'. A failed candidate never
    wins unless both failed (then ICP's pose is kept)."""
    icp_usable = icp_ok & np.isfinite(s_icp)
    pgo_usable = pgo_ok & np.isfinite(s_pgo)
    icp_wins = np.where(icp_usable & pgo_usable, np.nan_to_num(s_icp) >= np.nan_to_num(s_pgo) + margin, ~pgo_usable)
    return np.where(icp_wins, "icp", "pgo")


def choose_source(mode: str, s_icp: np.ndarray, s_pgo: np.ndarray, icp_ok: np.ndarray, pgo_ok: np.ndarray,
                  margin: np.ndarray | float = 0.0) -> np.ndarray:
    """Source per edge under ``labels.source``: 'select' is ``choose`` (the overlap rule); 'pgo' and
    'icp' take that candidate on every edge, so an edge where it is missing or failed becomes an
    invalid label instead of falling back to the other one."""
    if mode == "select":
        return choose(s_icp, s_pgo, icp_ok, pgo_ok, margin)
    if mode in ("pgo", "icp"):
        return np.full(len(np.asarray(s_icp)), mode)
    raise InputError(f"labels.source = {mode!r}: expected one of ['select', 'pgo', 'icp']")


def supervisory_states(t_i_ns, t_j_ns, T_rel: np.ndarray, valid: np.ndarray, anchors: States):
    """World states at every t_j from the chosen relative poses (paper: T_{i+1} = T_i dT,
    v_{i+1} = (p_{i+1} - p_i) / dt). The chain starts at ``anchors`` (the PGO states at t_i,
    (E,) entries) on the first edge and again after every invalid edge."""
    E = len(T_rel)
    R = np.empty((E, 3, 3))
    p = np.empty((E, 3))
    v = np.empty((E, 3))
    dt = (np.asarray(t_j_ns) - np.asarray(t_i_ns)) * 1e-9
    Rc, pc, restart = None, None, True
    for e in range(E):
        if not valid[e]:
            R[e], p[e], v[e] = np.nan, np.nan, np.nan
            restart = True
            continue
        if restart:
            Rc, pc, restart = anchors.R[e], anchors.p[e], False
        p_new = pc + Rc @ T_rel[e, :3, 3]
        Rc = Rc @ T_rel[e, :3, :3]
        v[e] = (p_new - pc) / dt[e]
        pc = p_new
        R[e], p[e] = Rc, pc
    return R, p, v


def score_edge(scan_i, scan_j, T_imu_ij: np.ndarray, T_imu_lidar: np.ndarray, voxel_size: float,
               distance: float, max_range: float, deskew: bool) -> tuple[float, int]:
    """Symmetric overlap of scans i, j under an IMU-frame relative pose, and the number of
    voxels it was computed over (both scans; for ``score_margin``).

    scan_*: (xyz LiDAR frame (N,3), point times in ns (N,) absolute, scan end time ns).
    """
    from kiss_imu.lidar.overlap import lidar_pose_from_imu, overlap, prepare
    from kiss_imu.lidar.transforms import deskew as deskew_points

    T_l = lidar_pose_from_imu(T_imu_ij, T_imu_lidar)
    pts = []
    if deskew:
        span = (scan_j[2] - scan_i[2]) * 1e-9
        for xyz, t_pt, t_end in (scan_i, scan_j):
            # s = 1 at the scan's last point; the pair's motion spans one scan period.
            s = 1.0 - (t_end - t_pt) * 1e-9 / span
            pts.append(deskew_points(xyz, s, T_l))
    else:
        pts = [scan_i[0], scan_j[0]]
    a, b = prepare(pts[0], voxel_size, max_range), prepare(pts[1], voxel_size, max_range)
    if a.n == 0 or b.n == 0:
        return float("nan"), 0
    return overlap(a, b, T_l, distance), a.n + b.n


def label_table(edges: pd.DataFrame, T_icp: np.ndarray, icp_ok: np.ndarray, T_pgo: np.ndarray,
                pgo_ok: np.ndarray, s_icp: np.ndarray, s_pgo: np.ndarray, margin: np.ndarray,
                anchors: States, mode: str = "select") -> pd.DataFrame:
    """The labels artifact (docs/architecture.md), plus both candidates' poses (icp_*, pgo_*)
    so that label errors can be computed from the artifact alone. ``mode``: labels.source."""
    source = choose_source(mode, s_icp, s_pgo, icp_ok, pgo_ok, margin)
    T = np.where((source == "pgo")[:, None, None], T_pgo, T_icp)
    valid = np.where(source == "pgo", pgo_ok, icp_ok) & np.isfinite(T).all(axis=(1, 2))
    ti, tj = edges["t_i_ns"].to_numpy(np.int64), edges["t_j_ns"].to_numpy(np.int64)
    R, p, v = supervisory_states(ti, tj, T, valid, anchors)
    q = _quat(T[:, :3, :3])
    rq = _quat(R)
    out = {"edge": edges["edge"].to_numpy(np.int32), "t_i_ns": ti, "t_j_ns": tj,
           "s_icp": s_icp.astype(np.float64), "s_pgo": s_pgo.astype(np.float64),
           "s_margin": np.broadcast_to(np.asarray(margin, np.float64), s_icp.shape).copy(), "source": source.astype(object)}
    for k, c in enumerate("xyz"):
        out[c] = T[:, k, 3]
    for k, c in enumerate(["qx", "qy", "qz", "qw"]):
        out[c] = q[:, k]
    for k, c in enumerate(["px", "py", "pz"]):
        out[c] = p[:, k]
    for k, c in enumerate(["rqx", "rqy", "rqz", "rqw"]):
        out[c] = rq[:, k]
    for k, c in enumerate(["vx", "vy", "vz"]):
        out[c] = v[:, k]
    out["valid"] = valid
    for name, TT in (("icp", T_icp), ("pgo", T_pgo)):
        qq = _quat(TT[:, :3, :3])
        for k, c in enumerate("xyz"):
            out[f"{name}_{c}"] = TT[:, k, 3]
        for k, c in enumerate(["qx", "qy", "qz", "qw"]):
            out[f"{name}_{c}"] = qq[:, k]
    return pd.DataFrame(out)


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.full(R.shape[:-2] + (4,), np.nan)
    ok = np.isfinite(R).all(axis=(-1, -2))
    if ok.any():
        q[ok] = lie.matrix_to_quat(R[ok])
    return q


def pgo_relative_poses(nodes: pd.DataFrame, t_i_ns: np.ndarray, t_j_ns: np.ndarray):
    """Relative poses of the PGO nodes at each edge's times; ok False where a node is missing."""
    from kiss_imu.graph.sequence import states_from_nodes

    t_nodes = nodes["t_ns"].to_numpy(np.int64)
    if np.any(np.diff(t_nodes) <= 0):
        raise InputError("PGO nodes: t_ns not strictly increasing")
    X = states_from_nodes(nodes)
    ki = np.searchsorted(t_nodes, t_i_ns)
    kj = np.searchsorted(t_nodes, t_j_ns)
    ki_c, kj_c = np.minimum(ki, len(t_nodes) - 1), np.minimum(kj, len(t_nodes) - 1)
    ok = (t_nodes[ki_c] == t_i_ns) & (t_nodes[kj_c] == t_j_ns)
    T = relative_poses(X, ki_c, kj_c)
    T[~ok] = np.nan
    return T, ok, X.select(ki_c)
