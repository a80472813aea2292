"""The `select` stage's library half: score both candidates of every edge, choose, chain."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd

from kiss_imu.errors import InputError
from kiss_imu.graph.sequence import edges_to_poses
from kiss_imu.labels.selection import label_table, pgo_relative_poses, score_edge, score_margin

log = logging.getLogger(__name__)

__all__ = ["select_sequence", "edge_scans", "TimedScans", "EdgeScorer"]


def edge_scans(reader, ti: np.ndarray, tj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scan index of every edge's two ends (edges are stamped with their scans' t_end_ns)."""
    t_end = reader.index["t_end_ns"].to_numpy(np.int64)
    si, sj = np.searchsorted(t_end, ti), np.searchsorted(t_end, tj)
    bad = (si >= len(t_end)) | (sj >= len(t_end))
    bad |= (t_end[np.minimum(si, len(t_end) - 1)] != ti) | (t_end[np.minimum(sj, len(t_end) - 1)] != tj)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        where = getattr(reader, "extract_dir", None)
        raise InputError(f"ICP edge {k}: times {ti[k]} -> {tj[k]} ns match no scan's t_end_ns"
                         + (f" in {Path(where) / 'scans.parquet'}" if where is not None else "")
                         + " (the ICP artifact is from other scans: rerun icp)")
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


class EdgeScorer:
    """``score_edge`` of edge e's two scans under a candidate relative pose (IMU frame), deskewed with
    that candidate's motion when ``deskew``: the one scoring path of the select stage and of the
    training-time refresh, so a source cannot switch from how it was scored."""

    def __init__(self, reader, t_i_ns: np.ndarray, t_j_ns: np.ndarray, T_imu_lidar: np.ndarray,
                 voxel_size: float, distance: float, max_range: float, deskew: bool):
        self.si, self.sj = edge_scans(reader, np.asarray(t_i_ns, np.int64), np.asarray(t_j_ns, np.int64))
        self.scans = TimedScans(reader)
        self.args = (T_imu_lidar, voxel_size, distance, max_range, deskew)

    def __len__(self) -> int:
        return len(self.si)

    def __call__(self, e: int, T_imu_ij: np.ndarray) -> tuple[float, int]:
        """(symmetric overlap, voxels it was computed over) of edge e under T_imu_ij."""
        return score_edge(self.scans[self.si[e]], self.scans[self.sj[e]], T_imu_ij, *self.args)

    def score_all(self, candidates: dict, progress=lambda it, **kw: it,
                  desc: str = "score") -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """{name: (scores, voxel counts)} of every edge's pose T[e] for candidates {name: (T, ok)},
        where ok (NaN, 0 elsewhere). Edge-major: each scan pair is read once for all candidates."""
        out = {name: (np.full(len(self), np.nan), np.zeros(len(self), np.int64)) for name in candidates}
        for e in progress(range(len(self)), total=len(self), desc=desc, unit="edge"):
            for name, (T, ok) in candidates.items():
                if ok[e]:
                    out[name][0][e], out[name][1][e] = self(e, T[e])
        return out


def select_sequence(reader, edges: pd.DataFrame, nodes: pd.DataFrame, T_imu_lidar: np.ndarray,
                    voxel_size: float, distance: float, max_range: float, deskew: bool, z: float = 2.0,
                    progress: callable = lambda it, **kw: it, source: str = "select") -> tuple[pd.DataFrame, dict]:
    """reader: ``ScanReader``-like (``index`` with t_start_ns/t_end_ns, ``scan(i)`` -> (xyz, dt_s));
    z: standard errors ICP's score must lead by (``selection.score_margin``); source: labels.source.
    Only the overlap rule (``select``) reads the scores: with one source named the candidates are
    not scored (s_* columns NaN), which was a tenth of the default pipeline's stage time."""
    ti, tj = edges["t_i_ns"].to_numpy(np.int64), edges["t_j_ns"].to_numpy(np.int64)
    score = EdgeScorer(reader, ti, tj, T_imu_lidar, voxel_size, distance, max_range, deskew)
    icp_ok = edges["ok"].to_numpy(bool)
    T_icp = edges_to_poses(edges)
    T_icp[~icp_ok] = np.nan
    T_pgo, pgo_ok, anchors = pgo_relative_poses(nodes, ti, tj)
    nan = np.full(len(edges), np.nan)
    s_icp, s_pgo, margin = nan, nan.copy(), nan.copy()
    if source == "select":
        scored = score.score_all({"icp": (T_icp, icp_ok), "pgo": (T_pgo, pgo_ok)}, progress, "select")
        (s_icp, n_icp), (s_pgo, n_pgo) = scored["icp"], scored["pgo"]
        margin = score_margin(s_icp, n_icp, s_pgo, n_pgo, z)
    else:
        log.info("select: labels.source %s: every edge takes that source; overlap not scored", source)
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
