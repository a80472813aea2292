"""LiDAR outages: time spans in which ICP edges are withheld from the PGO."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kiss_imu.errors import ParamsError
from kiss_imu.eval.metrics import PoseErrors, Trajectory, associate


def spans_ns(spans_s: list[tuple[float, float]], t0_ns: int) -> np.ndarray:
    """(start_s, duration_s) relative to t0 -> (k, 2) int64 [start_ns, end_ns)."""
    out = np.array([[t0_ns + round(s * 1e9), t0_ns + round((s + d) * 1e9)] for s, d in spans_s],
                   dtype=np.int64)
    return out.reshape(-1, 2)


def withheld_edges(t_i_ns: np.ndarray, t_j_ns: np.ndarray, spans: np.ndarray) -> np.ndarray:
    """Bool mask of edges [t_i, t_j] that intersect any span [start, end).

    An edge that only partly falls into the outage is withheld too: the sensor produced
    no scan for part of its interval, so the registration would not exist. That includes an
    edge ending exactly at a span's start, whose last scan lies in the span (as `in_spans` says).
    """
    t_i = np.asarray(t_i_ns, dtype=np.int64)[:, None]
    t_j = np.asarray(t_j_ns, dtype=np.int64)[:, None]
    if len(spans) == 0:
        return np.zeros(len(t_i), dtype=bool)
    s, e = spans[None, :, 0], spans[None, :, 1]
    return ((t_j >= s) & (t_i < e)).any(axis=1)


def in_spans(t_ns: np.ndarray, spans: np.ndarray) -> np.ndarray:
    """Bool mask of times inside any span [start, end)."""
    t = np.asarray(t_ns, dtype=np.int64)[:, None]
    if len(spans) == 0:
        return np.zeros(len(t), dtype=bool)
    return ((t >= spans[None, :, 0]) & (t < spans[None, :, 1])).any(axis=1)


def auto_spans(key: str, t0_ns: int, lo_ns: int, hi_ns: int, init_s: float, n: int,
               duration_s: float) -> list[tuple[float, float]]:
    """n spans, (start_s, duration_s) relative to t0, placed by rule.

    The window is [lo + init_s, hi] (lo, hi: where both IMU and ICP edges exist), so the
    gravity window at the start keeps its LiDAR. It is cut into n equal slots and each span is
    centred in its slot: spans lie inside the recording and are separated by the slack of a slot.
    A slot not longer than duration_s shrinks the spans to half a slot (the caller reports it:
    a short recording added as a test sequence must not stop the pipeline). Integer
    nanoseconds, so the placement is exact and deterministic.
    """
    if n == 0:
        return []
    a = lo_ns + round(init_s * 1e9)
    slot = (hi_ns - a) // n
    d = round(duration_s * 1e9)
    if slot <= d:
        d = slot // 2
    if d <= 0:
        raise ParamsError(
            f"evaluate.auto_outages: sequence {key} has {(hi_ns - lo_ns) * 1e-9:.3f} s of IMU and ICP edges, "
            f"{max(hi_ns - a, 0) * 1e-9:.3f} s after pgo.init_duration = {init_s:g} s; {n} spans of "
            f"{duration_s:g} s need more than {n * duration_s:g} s there, and spans shrunk to half a slot "
            f"still need some. Give sequences.{key}.outages explicitly ([] for none) or set "
            f"evaluate.auto_outages.spans: 0")
    starts = [a + k * slot + (slot - d) // 2 for k in range(n)]
    # ns / 1e9 is correctly rounded: 7250000000 ns gives 7.25, not 7.250000000000001
    return [((s - t0_ns) / 1e9, d / 1e9 if d != round(duration_s * 1e9) else duration_s) for s in starts]


AUTO_RULE = ("equal slots of [first IMU-and-ICP time + pgo.init_duration, last IMU-and-ICP time], "
             "one span centred in each; spans shrink to half a slot where a slot is not longer than duration_s")


@dataclass(frozen=True)
class OutagePlan:
    spans_s: list[tuple[float, float]]  # (start_s, duration_s) after the first IMU sample
    source: str  # explicit (sequences.<key>.outages), auto (evaluate.auto_outages' rule) or none
    shrunk: bool = False  # auto: the sequence was too short for auto_outages.duration_s


def plan_outages(e, key: str, role: str, explicit, t0_ns: int, lo_ns: int, hi_ns: int,
                 init_s: float) -> OutagePlan:
    """One sequence's outages: its explicit spans (sequences.<key>.outages, [] for none) win; a test
    (unseen) sequence without them (explicit None) gets the evaluate params e's auto_outages rule."""
    if explicit is not None:
        # Times count from the first IMU sample, the gravity window from where ICP edges begin too.
        first = (lo_ns - t0_ns) * 1e-9 + init_s
        for s in explicit:
            if s.start_s < first - 1e-9:
                raise ParamsError(
                    f"sequences.{key}.outages: span start_s = {s.start_s} s; expected >= {first:.3f} s: the ICP "
                    f"edges start {(lo_ns - t0_ns) * 1e-9:.3f} s after the first IMU sample, and the gravity "
                    f"window needs their first pgo.init_duration = {init_s:g} s")
        return OutagePlan([(s.start_s, s.duration_s) for s in explicit], "explicit")
    if role != "test" or e.auto_outages.spans == 0:
        return OutagePlan([], "none")
    spans = auto_spans(key, t0_ns, lo_ns, hi_ns, init_s, e.auto_outages.spans, e.auto_outages.duration_s)
    return OutagePlan(spans, "auto", any(d != e.auto_outages.duration_s for _, d in spans))


def outage_drift(gt: Trajectory, est: Trajectory, spans: np.ndarray, max_diff_s: float) -> float:
    """Mean position error inside the spans of the motion since each span's entry: per pose
    ||dp_est - dp_gt||, dp = the pose's translation in the frame of the span's entry pose (the last
    pose before the span, else its first). What the IMU had to bridge, without the drift the
    trajectory carried into the span (which in_outage_ape includes); NaN if no pose is inside."""
    i_gt, i_est = associate(gt.t_ns, est.t_ns, max_diff_s)
    t = est.t_ns[i_est]
    Rg, Re = gt.rotations()[i_gt], est.rotations()[i_est]
    pg, pe = gt.xyz[i_gt], est.xyz[i_est]
    errs = []
    for start, end in np.asarray(spans, np.int64).reshape(-1, 2):
        inside = np.flatnonzero((t >= start) & (t < end))
        if not len(inside):
            continue
        before = np.flatnonzero(t < start)
        a = before[-1] if len(before) else inside[0]
        dg = (pg[inside] - pg[a]) @ Rg[a]  # R_a^T (p - p_a), row-wise
        de = (pe[inside] - pe[a]) @ Re[a]
        errs.append(np.linalg.norm(de - dg, axis=1))
    return float(np.concatenate(errs).mean()) if errs else float("nan")


def in_outage_ape(errors: PoseErrors, spans: np.ndarray) -> float:
    """Mean of the per-pose APE over the poses inside the spans (the alignment is the whole
    trajectory's, so this is the error the outage leaves in the full trajectory); NaN if none.
    A pose is inside by its own stamp, as in outage_drift and withheld_edges: the reference pose
    it pairs with may lie across a span's boundary."""
    inside = in_spans(errors.t_est_ns, spans)
    return float(errors.errors[inside].mean()) if inside.any() else float("nan")
