"""The `select` stage's library half: score both candidates of every edge, choose, chain."""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd

from kiss_imu.errors import InputError
from kiss_imu.graph.sequence import edges_to_poses
from kiss_imu.labels.selection import label_table, pgo_relative_poses, score_edge, score_margin

log = logging.getLogger(__name__)

__all__ = ["select_sequence", "edge_scans", "TimedScans"]


def edge_scans(reader, ti: np.ndarray, tj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scan index of every edge's two ends (edges are stamped with their scans' t_end_ns)."""
    t_end = reader.index["t_end_ns"].to_numpy(np.int64)
    si, sj = np.searchsorted(t_end, ti), np.searchsorted(t_end, tj)
    bad = (si >= len(t_end)) | (sj >= len(t_end))
    bad |= (t_end[np.minimum(si, len(t_end) - 1)] != ti) | (t_end[np.minimum(sj, len(t_end) - 1)] != tj)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f"ICP edge {k}: times {ti[k]} -> {tj[k]} ns match no scan's t_end_ns "
                         "(the ICP artifact is from other scans: rerun icp)")
    return si, sj


class TimedScans:
    """``reader.scan(k)`` as (xyz, absolute point times ns, t_end ns), the form ``score_edge``
    takes; keeps the last few scans, since consecutive edges share one."""

    def __init__(self, reader, keep: int = 3):
        self.reader, self.keep, self.cache = reader, keep, {}
        self.t_start = reader.index["t_start_ns"].to_numpy(np.int64)
        self.t_end = reader.index["t_end_ns"].to_numpy(np.int64)

    def __getitem__(self, k: int) -> tuple:
        k = int(k)
        if k not in self.cache:
            if len(self.cache) >= self.keep:
                self.cache.pop(min(self.cache))
            xyz, dt_s = self.reader.scan(k)
            self.cache[k] = (xyz, self.t_start[k] + np.round(dt_s * 1e9).astype(np.int64), self.t_end[k])
        return self.cache[k]


def select_sequence(reader, edges: pd.DataFrame, nodes: pd.DataFrame, T_imu_lidar: np.ndarray,
                    voxel_size: float, distance: float, max_range: float, deskew: bool, z: float = 2.0,
                    progress: callable = lambda it, **kw: it, source: str = "select") -> tuple[pd.DataFrame, dict]:
    """reader: ``ScanReader``-like (``index`` with t_start_ns/t_end_ns, ``scan(i)`` -> (xyz, dt_s));
    z: standard errors ICP's score must lead by (``selection.score_margin``); source: labels.source.
    Only the overlap rule (``select``) reads the scores: with one source named the candidates are
    not scored (s_* columns NaN), which was a tenth of the default pipeline's stage time."""
    ti, tj = edges["t_i_ns"].to_numpy(np.int64), edges["t_j_ns"].to_numpy(np.int64)
    si, sj = edge_scans(reader, ti, tj)
    icp_ok = edges["ok"].to_numpy(bool)
    T_icp = edges_to_poses(edges)
    T_icp[~icp_ok] = np.nan
    T_pgo, pgo_ok, anchors = pgo_relative_poses(nodes, ti, tj)
    s_icp = np.full(len(edges), np.nan)
    s_pgo = np.full(len(edges), np.nan)
    n_icp = np.zeros(len(edges), np.int64)
    n_pgo = np.zeros(len(edges), np.int64)
    scans = TimedScans(reader)
    scored = source == "select"
    if not scored:
        log.info("select: labels.source %s: every edge takes that source; overlap not scored", source)
    for e in progress(range(len(edges)) if scored else (), total=len(edges), desc="select", unit="edge"):
        a, b = scans[si[e]], scans[sj[e]]
        if icp_ok[e]:
            s_icp[e], n_icp[e] = score_edge(a, b, T_icp[e], T_imu_lidar, voxel_size, distance, max_range, deskew)
        if pgo_ok[e]:
            s_pgo[e], n_pgo[e] = score_edge(a, b, T_pgo[e], T_imu_lidar, voxel_size, distance, max_range, deskew)
    margin = score_margin(s_icp, n_icp, s_pgo, n_pgo, z) if scored else np.full(len(edges), np.nan)
    labels = label_table(edges, T_icp, icp_ok, T_pgo, pgo_ok, s_icp, s_pgo, margin, anchors, mode=source)
    summary = {"source": source, "edges": int(len(labels)), "valid": int(labels["valid"].sum()),
               "pgo_selected": int((labels["source"] == "pgo").sum()),
               "icp_failed": int((~icp_ok).sum()), "pgo_missing": int((~pgo_ok).sum()),
               "mean_s_icp": float(np.nanmean(s_icp)) if np.isfinite(s_icp).any() else None,
               "mean_s_pgo": float(np.nanmean(s_pgo)) if np.isfinite(s_pgo).any() else None,
               "median_s_margin": float(np.median(margin)) if len(margin) else None, "z": float(z)}
    log.info("select: %d edges, PGO chosen on %d, %d valid", summary["edges"], summary["pgo_selected"],
             summary["valid"])
    return labels, summary
