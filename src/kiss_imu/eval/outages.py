"""LiDAR outages: time spans in which ICP edges are withheld from the PGO."""

from __future__ import annotations

import numpy as np

from kiss_imu.errors import ParamsError
from kiss_imu.eval.metrics import PoseErrors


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


def auto_spans(key: str, t0_ns: int, lo_ns: int, hi_ns: int, init_s: float, n: int,
               duration_s: float) -> list[tuple[float, float]]:
    """n spans of duration_s, (start_s, duration_s) relative to t0, placed by rule.

    The window is [lo + init_s, hi] (lo, hi: where both IMU and ICP edges exist), so the
    gravity window at the start keeps its LiDAR. It is cut into n equal slots and each span is
    centred in its slot: spans lie inside the recording and are separated by the slack of a slot.
    Integer nanoseconds, so the placement is exact and deterministic.
    """
    if n == 0:
        return []
    a = lo_ns + round(init_s * 1e9)
    d = round(duration_s * 1e9)
    slot = (hi_ns - a) // n
    if slot <= d:
        raise ParamsError(
            f"evaluate.auto_outages: sequence {key} has {(hi_ns - lo_ns) * 1e-9:.3f} s of IMU and ICP edges, "
            f"{max(hi_ns - a, 0) * 1e-9:.3f} s after pgo.init_duration = {init_s:g} s; {n} spans of "
            f"{duration_s:g} s need more than {n * duration_s:g} s there. Lower evaluate.auto_outages.spans "
            f"or duration_s, or give evaluate.outages.{key} explicitly ([] for none)")
    starts = [a + k * slot + (slot - d) // 2 for k in range(n)]
    return [((s - t0_ns) * 1e-9, duration_s) for s in starts]


AUTO_RULE = ("equal slots of [first IMU-and-ICP time + pgo.init_duration, last IMU-and-ICP time], "
             "one span centred in each")


def plan_outages(e, key: str, role: str, t0_ns: int, lo_ns: int, hi_ns: int,
                 init_s: float) -> tuple[list[tuple[float, float]], str]:
    """(spans, source) of one sequence from the evaluate params e: explicit evaluate.outages.<key>
    win (also [] for none); a test (unseen) sequence without them gets auto_outages' rule."""
    if key in e.outages:
        return [(s.start_s, s.duration_s) for s in e.outages[key]], "explicit"
    if role != "test" or e.auto_outages.spans == 0:
        return [], "none"
    return auto_spans(key, t0_ns, lo_ns, hi_ns, init_s, e.auto_outages.spans, e.auto_outages.duration_s), "auto"


def in_outage_ape(errors: PoseErrors, spans: np.ndarray) -> float:
    """Mean of the per-pose APE over the poses inside the spans (the alignment is the whole
    trajectory's, so this is the error the outage leaves in the full trajectory); NaN if none."""
    inside = in_spans(errors.t_ns, spans)
    return float(errors.errors[inside].mean()) if inside.any() else float("nan")
