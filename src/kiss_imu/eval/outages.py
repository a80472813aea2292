"""LiDAR outages: time spans in which ICP edges are withheld from the PGO."""

from __future__ import annotations

import numpy as np


def spans_ns(spans_s: list[tuple[float, float]], t0_ns: int) -> np.ndarray:
    """(start_s, duration_s) relative to t0 -> (k, 2) int64 [start_ns, end_ns)."""
    out = np.array([[t0_ns + round(s * 1e9), t0_ns + round((s + d) * 1e9)] for s, d in spans_s],
                   dtype=np.int64)
    return out.reshape(-1, 2)


def withheld_edges(t_i_ns: np.ndarray, t_j_ns: np.ndarray, spans: np.ndarray) -> np.ndarray:
    """Bool mask of edges [t_i, t_j] that intersect any span [start, end).

    An edge that only partly falls into the outage is withheld too: the sensor produced
    no scan for part of its interval, so the registration would not exist.
    """
    t_i = np.asarray(t_i_ns, dtype=np.int64)[:, None]
    t_j = np.asarray(t_j_ns, dtype=np.int64)[:, None]
    if len(spans) == 0:
        return np.zeros(len(t_i), dtype=bool)
    s, e = spans[None, :, 0], spans[None, :, 1]
    return ((t_j > s) & (t_i < e)).any(axis=1)


def in_spans(t_ns: np.ndarray, spans: np.ndarray) -> np.ndarray:
    """Bool mask of times inside any span [start, end)."""
    t = np.asarray(t_ns, dtype=np.int64)[:, None]
    if len(spans) == 0:
        return np.zeros(len(t), dtype=bool)
    return ((t >= spans[None, :, 0]) & (t < spans[None, :, 1])).any(axis=1)
