"""Training samples: scan intervals (or segments of several) with their IMU windows and
supervisory states.

A sample is the time span [t_i, t_j] between two scans (or `segment_intervals` chained
ones), the IMU steps inside it (cut by `kiss_imu.imu.cut_intervals`), the `context` samples
before it that the network sees too, the state at t_i it is propagated from and the state
at t_j it is scored against (paper eq. 4, 8-10), and its GMM weight (eq. 13).

All sequences' IMU streams are stacked into one padded tensor so a batch of samples from
any sequences is one gather: window b is stream[win_start[b] : win_start[b] + W].
"""

from __future__ import annotations

import hashlib
import logging
from collections import Counter
from dataclasses import dataclass, field, fields, replace

import numpy as np
import torch

from kiss_imu import imu as imu_math
from kiss_imu.errors import InputError
from kiss_imu.lie import quat_to_matrix

log = logging.getLogger(__name__)

LABEL_COLUMNS = ("edge", "t_i_ns", "t_j_ns", "source", "x", "y", "z", "qx", "qy", "qz", "qw",
                 "px", "py", "pz", "rqx", "rqy", "rqz", "rqw", "vx", "vy", "vz", "valid")
NODE_COLUMNS = ("node", "t_ns", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "vz")
GT_COLUMNS = ("t_ns", "x", "y", "z", "qx", "qy", "qz", "qw")
IMU_COLUMNS = ("t_ns", "gx", "gy", "gz", "ax", "ay", "az")


@dataclass
class EdgeStates:
    """Per scan interval e: times and the supervisory states at both ends (float64)."""

    t_i_ns: np.ndarray  # (E,) int64
    t_j_ns: np.ndarray
    R_i: np.ndarray  # (E, 3, 3)
    v_i: np.ndarray  # (E, 3)
    p_i: np.ndarray
    R_j: np.ndarray
    v_j: np.ndarray
    p_j: np.ndarray
    usable: np.ndarray  # (E,) bool
    dropped: Counter = field(default_factory=Counter)  # reason -> count

    def __len__(self) -> int:
        return len(self.t_i_ns)

    def take(self, idx: np.ndarray) -> "EdgeStates":
        kw = {f.name: getattr(self, f.name)[idx] for f in fields(self) if f.name != "dropped"}
        return EdgeStates(**kw, dropped=Counter(self.dropped))


def _rot(q: np.ndarray) -> np.ndarray:
    return quat_to_matrix(np.asarray(q, dtype=np.float64))


def pseudo_label_states(labels, nodes, where: str = "labels", anchor: str = "chain") -> EdgeStates:
    """States from the select stage's labels and the PGO nodes.

    anchor = "chain" (the paper): the state at t_j is the label row's. The state at t_i is
    the previous edge's t_j state where that edge is valid and ends at t_i; otherwise (the
    first edge, or after an invalid edge) the PGO node state at t_i, where the select
    stage restarts its chain too.
    anchor = "pgo": every interval starts at the PGO node state at t_i, and ends at that
    pose composed with the label's chosen relative pose (columns x..qw), with the PGO
    node's velocity at t_j. The chained world attitude drifts by degrees over a sequence
    (relative rotations only), which the loss would read as a gravity leak into the
    accelerometer; the PGO's attitude is held to gravity by the IMU factors.
    An edge is usable when its label is valid and finite and a start state exists.
    """
    if anchor == "pgo":
        return _pgo_anchored_states(labels, nodes, where)
    if anchor != "chain":
        raise ValueError(f"anchor = {anchor!r}: expected 'chain' or 'pgo'")
    n = len(labels)
    t_i = labels["t_i_ns"].to_numpy(np.int64)
    t_j = labels["t_j_ns"].to_numpy(np.int64)
    if n and np.any(t_j <= t_i):
        bad = int(np.argmax(t_j <= t_i))
        raise InputError(f"{where}: edge {bad} has t_j_ns {t_j[bad]} <= t_i_ns {t_i[bad]}; expected t_j > t_i")
    p_j = labels[["px", "py", "pz"]].to_numpy(np.float64)
    q_j = labels[["rqx", "rqy", "rqz", "rqw"]].to_numpy(np.float64)
    v_j = labels[["vx", "vy", "vz"]].to_numpy(np.float64)
    valid = labels["valid"].to_numpy(bool) & np.isfinite(np.hstack([p_j, q_j, v_j])).all(1)
    valid &= np.abs(np.linalg.norm(np.nan_to_num(q_j), axis=1) - 1) < 1e-3

    chained = np.zeros(n, bool)  # start state from the previous label
    if n > 1:
        chained[1:] = valid[:-1] & (t_i[1:] == t_j[:-1])
    p_i, q_i, v_i = np.full((n, 3), np.nan), np.full((n, 4), np.nan), np.full((n, 3), np.nan)
    p_i[1:], q_i[1:], v_i[1:] = p_j[:-1], q_j[:-1], v_j[:-1]
    # The others start at the PGO node at t_i (when there is one).
    t_n = nodes["t_ns"].to_numpy(np.int64)
    k = np.clip(np.searchsorted(t_n, t_i), 0, max(len(t_n) - 1, 0))
    has_node = (t_n[k] == t_i) if len(t_n) else np.zeros(n, bool)
    node_p = nodes[["x", "y", "z"]].to_numpy(np.float64)[k] if len(t_n) else p_i
    node_q = nodes[["qx", "qy", "qz", "qw"]].to_numpy(np.float64)[k] if len(t_n) else q_i
    node_v = nodes[["vx", "vy", "vz"]].to_numpy(np.float64)[k] if len(t_n) else v_i
    anchor = ~chained
    p_i[anchor], q_i[anchor], v_i[anchor] = node_p[anchor], node_q[anchor], node_v[anchor]
    start_ok = chained | (has_node & np.isfinite(np.hstack([node_p, node_q, node_v])).all(1))
    dropped = Counter({"label_invalid": int((~valid).sum()), "no_start_state": int((valid & ~start_ok).sum())})
    # Unusable rows keep finite placeholders (identity, zeros) so no NaN reaches a tensor.
    return EdgeStates(t_i, t_j, _rot(_finite_quat(q_i)), np.nan_to_num(v_i), np.nan_to_num(p_i),
                      _rot(_finite_quat(q_j)), np.nan_to_num(v_j), np.nan_to_num(p_j), valid & start_ok, dropped)


def _node_rows(nodes, t: np.ndarray):
    """Rows of `nodes` at times t (and whether each exists), as (has, p, q, v)."""
    t_n = nodes["t_ns"].to_numpy(np.int64)
    if len(t_n) == 0:
        z = np.full((len(t), 3), np.nan)
        return np.zeros(len(t), bool), z, np.full((len(t), 4), np.nan), z
    k = np.clip(np.searchsorted(t_n, t), 0, len(t_n) - 1)
    p = nodes[["x", "y", "z"]].to_numpy(np.float64)[k]
    q = nodes[["qx", "qy", "qz", "qw"]].to_numpy(np.float64)[k]
    v = nodes[["vx", "vy", "vz"]].to_numpy(np.float64)[k]
    has = (t_n[k] == t) & np.isfinite(np.hstack([p, q, v])).all(1)
    return has, p, q, v


def _pgo_anchored_states(labels, nodes, where: str) -> EdgeStates:
    t_i = labels["t_i_ns"].to_numpy(np.int64)
    t_j = labels["t_j_ns"].to_numpy(np.int64)
    if len(t_i) and np.any(t_j <= t_i):
        bad = int(np.argmax(t_j <= t_i))
        raise InputError(f"{where}: edge {bad} has t_j_ns {t_j[bad]} <= t_i_ns {t_i[bad]}; expected t_j > t_i")
    missing = [c for c in ("x", "y", "z", "qx", "qy", "qz", "qw") if c not in labels.columns]
    if missing:
        raise InputError(f"{where}: lacks relative-pose column(s) {missing} needed by train.label_anchor = 'pgo'")
    d_p = labels[["x", "y", "z"]].to_numpy(np.float64)
    d_q = labels[["qx", "qy", "qz", "qw"]].to_numpy(np.float64)
    valid = labels["valid"].to_numpy(bool) & np.isfinite(np.hstack([d_p, d_q])).all(1)
    valid &= np.abs(np.linalg.norm(np.nan_to_num(d_q), axis=1) - 1) < 1e-3
    has_i, p_i, q_i, v_i = _node_rows(nodes, t_i)
    has_j, _, _, v_j = _node_rows(nodes, t_j)
    R_i = _rot(_finite_quat(q_i))
    dR = _rot(_finite_quat(d_q))
    p_i, v_i, v_j = np.nan_to_num(p_i), np.nan_to_num(v_i), np.nan_to_num(v_j)
    p_j = p_i + np.einsum("nij,nj->ni", R_i, np.nan_to_num(d_p))
    dropped = Counter({"label_invalid": int((~valid).sum()),
                       "no_start_state": int((valid & ~(has_i & has_j)).sum())})
    return EdgeStates(t_i, t_j, R_i, v_i, p_i, R_i @ dR, v_j, p_j, valid & has_i & has_j, dropped)


def _finite_quat(q: np.ndarray) -> np.ndarray:
    ok = np.isfinite(q).all(1) & (np.linalg.norm(np.nan_to_num(q), axis=1) > 0.5)
    return np.where(ok[:, None], q, np.array([0.0, 0.0, 0.0, 1.0]))


def ground_truth_states(gt, t_i_ns: np.ndarray, t_j_ns: np.ndarray, where: str = "gt") -> EdgeStates:
    """States from ground-truth poses (the supervised variant) at the same scan times.

    Poses are interpolated (linear position, slerp rotation); the velocity is the
    central difference of the ground-truth positions, interpolated likewise. Edges outside
    the ground truth's time span are unusable.
    """
    from scipy.spatial.transform import Rotation, Slerp

    t = gt["t_ns"].to_numpy(np.int64)
    if len(t) < 3 or np.any(np.diff(t) <= 0):
        raise InputError(f"{where}: expected at least 3 poses with strictly increasing t_ns, got {len(t)}")
    ts = (t - t[0]) * 1e-9
    p = gt[["x", "y", "z"]].to_numpy(np.float64)
    v = np.gradient(p, ts, axis=0)
    rots = Rotation.from_quat(gt[["qx", "qy", "qz", "qw"]].to_numpy(np.float64))
    slerp = Slerp(ts, rots)

    def at(tq):
        inside = (tq >= t[0]) & (tq <= t[-1])
        s = (np.clip(tq, t[0], t[-1]) - t[0]) * 1e-9
        P = np.stack([np.interp(s, ts, p[:, k]) for k in range(3)], 1)
        V = np.stack([np.interp(s, ts, v[:, k]) for k in range(3)], 1)
        return slerp(s).as_matrix(), V, P, inside

    R_i, v_i, p_i, in_i = at(np.asarray(t_i_ns, np.int64))
    R_j, v_j, p_j, in_j = at(np.asarray(t_j_ns, np.int64))
    usable = in_i & in_j
    return EdgeStates(np.asarray(t_i_ns, np.int64), np.asarray(t_j_ns, np.int64), R_i, v_i, p_i, R_j, v_j,
                      p_j, usable, Counter({"outside_ground_truth": int((~usable).sum())}))


def chain_segments(edges: EdgeStates, length: int) -> EdgeStates:
    """Segments of `length` consecutive edges: start state of the first, end of the last.

    A segment is usable when all its edges are usable and each ends where the next starts.
    length 1 returns the edges themselves.
    """
    if length == 1 or len(edges) == 0:
        return edges
    n = len(edges) - length + 1
    if n <= 0:
        return edges.take(np.zeros(0, dtype=np.int64))
    s = np.arange(n)
    e = s + length - 1
    ok = np.ones(n, bool)
    for k in range(length):
        ok &= edges.usable[s + k]
        if k:
            ok &= edges.t_j_ns[s + k - 1] == edges.t_i_ns[s + k]
    out = EdgeStates(edges.t_i_ns[s], edges.t_j_ns[e], edges.R_i[s], edges.v_i[s], edges.p_i[s],
                     edges.R_j[e], edges.v_j[e], edges.p_j[e], ok, Counter(edges.dropped))
    return out


def split_indices(n: int, val_fraction: float, data_ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Chronological split of one sequence's n samples: the tail `val_fraction` is held out
    (validation), and the first `data_ratio` share of the rest is trained on."""
    n_val = int(round(n * val_fraction))
    n_fit = n - n_val
    n_train = int(np.ceil(n_fit * data_ratio - 1e-9))
    return np.arange(n_train), np.arange(n_fit, n)


def split_segments(edges: EdgeStates, length: int, val_fraction: float, data_ratio: float):
    """Chronological split by edge, then segments inside each part: no training segment shares an
    edge (or its label) with a validation one, whatever `length` is.

    The tail `val_fraction` of the usable edges is held out; segments of `length` edges are built on
    either side of that boundary separately, and the first `data_ratio` share of the usable
    training segments is kept. Returns (train segments, train indices, validation segments,
    validation indices), indices into each part's segments. With length 1 this is split_indices
    over the usable edges.
    """
    usable = np.flatnonzero(edges.usable)
    _, va = split_indices(len(usable), val_fraction, 1.0)
    boundary = int(usable[va[0]]) if len(va) else len(edges)
    fit = chain_segments(edges.take(np.arange(boundary)), length)
    val = chain_segments(edges.take(np.arange(boundary, len(edges))), length)
    fit_ok = np.flatnonzero(fit.usable)
    n_train = int(np.ceil(len(fit_ok) * data_ratio - 1e-9))
    return fit, fit_ok[:n_train], val, np.flatnonzero(val.usable)


@dataclass
class SequenceSamples:
    """One sequence's IMU stream and its samples (edges or segments) to train on."""

    name: str
    t_ns: np.ndarray  # (N,) int64 IMU times
    imu: np.ndarray  # (N, 6) float64 gx gy gz ax ay az
    states: EdgeStates  # only the samples to use (their `usable` is all True)
    weight: np.ndarray  # (len(states),) GMM weight, ones for the plain variant


@dataclass
class IntervalSet:
    """Batched tensors of many samples; `stream` is shared by all subsets."""

    names: list[str]
    seq: torch.Tensor  # (B,) int64 index into names
    t_start_ns: torch.Tensor  # (B,) int64
    t_end_ns: torch.Tensor
    stream: torch.Tensor  # (S, 6) float64, all sequences stacked with padding
    win_start: torch.Tensor  # (B,) int64 window start in stream
    window: int  # W
    index: torch.Tensor  # (B, K) int64 stream row held over each step (masked steps: win_start)
    dt: torch.Tensor  # (B, K) float64 s
    mask: torch.Tensor  # (B, K) bool
    R_i: torch.Tensor
    v_i: torch.Tensor
    p_i: torch.Tensor
    R_j: torch.Tensor
    v_j: torch.Tensor
    p_j: torch.Tensor
    weight: torch.Tensor  # (B,) float64
    dropped: dict[str, int] = field(default_factory=dict)
    # (B, K) float64: where each step's midpoint lies between its sample and the next (0..1), with
    # the midpoint IMU step; None with the zero-order hold (kiss_imu.imu.cut_intervals)
    frac: torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.seq.shape[0])

    def subset(self, ids: torch.Tensor | np.ndarray) -> "IntervalSet":
        ids = torch.as_tensor(ids, dtype=torch.int64, device=self.seq.device)
        kw = {}
        for f in fields(self):
            v = getattr(self, f.name)
            kw[f.name] = v[ids] if isinstance(v, torch.Tensor) and f.name != "stream" else v
        return IntervalSet(**kw)

    def to(self, device: torch.device | str) -> "IntervalSet":
        return replace(self, **{f.name: getattr(self, f.name).to(device) for f in fields(self)
                                if isinstance(getattr(self, f.name), torch.Tensor)})

    def describe(self, b: int) -> str:
        """'sequence at t = ... s' of sample b, for reports."""
        return f"{self.names[int(self.seq[b])]} at t = {int(self.t_start_ns[b]) * 1e-9:.3f} s"

    def fingerprint(self) -> str:
        """Digest of everything the loss sees: a checkpoint only resumes on the same data."""
        h = hashlib.sha256("|".join(self.names).encode())
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, torch.Tensor):
                h.update(f.name.encode())
                h.update(v.detach().cpu().contiguous().numpy().tobytes())
        return h.hexdigest()


def build_interval_set(sequences: list[SequenceSamples], context: int, integration: str = "midpoint") -> IntervalSet:
    """Cut every sample's IMU steps and window and stack all sequences into one set.

    Samples whose span is not covered by IMU samples, or that contain an IMU gap, are
    dropped and counted (reasons in `dropped`). integration: the IMU step the loss integrates
    with, the graph's (`pgo.integration`, whose default is the default here): with "midpoint" the
    set keeps each step's midpoint fraction and every window one sample more, the next sample a
    last step interpolates towards.
    """
    if integration not in imu_math.INTEGRATIONS:
        raise InputError(f"build_interval_set: integration = {integration!r}; expected one of "
                         f"{list(imu_math.INTEGRATIONS)}")
    midpoint = integration == "midpoint"
    dropped: Counter = Counter()
    parts = []  # per sequence: (offset-less arrays)
    for si, s in enumerate(sequences):
        st = s.states
        if len(s.t_ns) < 2:
            raise InputError(f"sequence {s.name}: {len(s.t_ns)} IMU samples; expected at least 2")
        covered = (st.t_i_ns >= s.t_ns[0]) & (st.t_j_ns <= s.t_ns[-1])
        dropped["outside_imu"] += int((~covered).sum())
        keep = np.flatnonzero(covered)
        if len(keep) == 0:
            continue
        cut = imu_math.cut_intervals(s.t_ns, st.t_i_ns[keep], st.t_j_ns[keep])
        index = np.asarray(cut.index, dtype=np.int64)
        dt = np.asarray(cut.dt, dtype=np.float64)
        frac = np.asarray(cut.frac, dtype=np.float64)
        mask = np.asarray(cut.mask, dtype=bool) & (index >= 0)
        # a held sample over a dropout would feed the loss a wrong prediction: dropped, counted
        gap = imu_math.gap_steps(cut, s.t_ns) | ~mask.any(1)
        dropped["imu_gap"] += int(gap.sum())
        good = ~gap
        keep, index, dt, mask, frac = keep[good], index[good], dt[good], mask[good], frac[good]
        parts.append((si, keep, index, dt, mask, frac))
    n_total = sum(len(p[1]) for p in parts)
    if n_total == 0:
        return _empty_set([s.name for s in sequences], dropped)

    k_max = max(p[2].shape[1] for p in parts)
    span = max(int((np.where(p[4], p[2], -1).max(1) - _first(p[2], p[4])).max()) + 1 for p in parts)
    window = context + span + int(midpoint)
    stream_parts, offset = [], 0
    cols: dict[str, list] = {k: [] for k in ("seq", "t0", "t1", "win", "index", "dt", "mask", "frac", "R_i",
                                             "v_i", "p_i", "R_j", "v_j", "p_j", "w")}
    for si, keep, index, dt, mask, frac in parts:
        s = sequences[si]
        # Repeat the first/last sample so early windows have full context and late ones full span.
        padded = np.concatenate([np.repeat(s.imu[:1], context, 0), s.imu,
                                 np.repeat(s.imu[-1:], span + int(midpoint), 0)])
        stream_parts.append(padded)
        first = _first(index, mask)
        win = offset + first  # = offset + context + first - context
        g_index = np.where(mask, index + offset + context, win[:, None])
        pad = k_max - index.shape[1]
        cols["index"].append(np.pad(g_index, ((0, 0), (0, pad)), mode="edge"))
        cols["dt"].append(np.pad(np.where(mask, dt, 0.0), ((0, 0), (0, pad))))
        cols["mask"].append(np.pad(mask, ((0, 0), (0, pad))))
        cols["frac"].append(np.pad(np.where(mask, frac, 0.0), ((0, 0), (0, pad))))
        cols["seq"].append(np.full(len(keep), si))
        cols["win"].append(win)
        st = s.states
        cols["t0"].append(st.t_i_ns[keep])
        cols["t1"].append(st.t_j_ns[keep])
        for k in ("R_i", "v_i", "p_i", "R_j", "v_j", "p_j"):
            cols[k].append(getattr(st, k)[keep])
        cols["w"].append(np.asarray(s.weight, np.float64)[keep])
        offset += len(padded)
    cat = {k: np.concatenate(v) for k, v in cols.items()}
    t = torch.from_numpy
    return IntervalSet(
        names=[s.name for s in sequences], seq=t(cat["seq"].astype(np.int64)),
        t_start_ns=t(cat["t0"].astype(np.int64)), t_end_ns=t(cat["t1"].astype(np.int64)),
        stream=t(np.concatenate(stream_parts)), win_start=t(cat["win"].astype(np.int64)), window=window,
        index=t(cat["index"]), dt=t(cat["dt"]), mask=t(cat["mask"]),
        R_i=t(cat["R_i"]), v_i=t(cat["v_i"]), p_i=t(cat["p_i"]), R_j=t(cat["R_j"]), v_j=t(cat["v_j"]),
        p_j=t(cat["p_j"]), weight=t(cat["w"]), dropped=dict(dropped), frac=t(cat["frac"]) if midpoint else None)


def _first(index: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Stream row of each sample's first valid step (rows are increasing along a sample)."""
    return np.where(mask, index, np.iinfo(np.int64).max).min(1)


def _empty_set(names: list[str], dropped: Counter) -> IntervalSet:
    z = torch.zeros
    return IntervalSet(names=names, seq=z(0, dtype=torch.int64), t_start_ns=z(0, dtype=torch.int64),
                       t_end_ns=z(0, dtype=torch.int64), stream=z(0, 6, dtype=torch.float64),
                       win_start=z(0, dtype=torch.int64), window=1, index=z(0, 1, dtype=torch.int64),
                       dt=z(0, 1, dtype=torch.float64), mask=z(0, 1, dtype=torch.bool),
                       R_i=z(0, 3, 3, dtype=torch.float64), v_i=z(0, 3, dtype=torch.float64),
                       p_i=z(0, 3, dtype=torch.float64), R_j=z(0, 3, 3, dtype=torch.float64),
                       v_j=z(0, 3, dtype=torch.float64), p_j=z(0, 3, dtype=torch.float64),
                       weight=z(0, dtype=torch.float64), dropped=dict(dropped))
