"""Trajectory metrics of the paper (Section IV-A): APE, the RPE protocol, IMU-only drift.

- APE: mean position error over associated poses after aligning the estimate's first pose
  onto the ground truth's (evo's `align_origin`); the SE3-aligned variant (Umeyama, no
  scale; evo's `align`) is reported beside it as a cross-check.
- RPE (protocol of AirIMU, used by the paper): cut the IMU stream into intervals of
  `interval_s` (0.2 s), start each from the ground-truth pose and velocity, dead-reckon
  with the (corrected) IMU, and take the endpoint position error; RPE is the mean.
- Drift over h seconds: the same protocol with intervals of h seconds.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from kiss_imu.errors import InputError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Trajectory:
    """Poses of the IMU frame in world: t_ns int64 (N,), xyz (N, 3), quat xyzw (N, 4)."""

    t_ns: np.ndarray
    xyz: np.ndarray
    quat: np.ndarray
    name: str = "trajectory"

    def __post_init__(self) -> None:
        t = np.asarray(self.t_ns, dtype=np.int64)
        xyz = np.asarray(self.xyz, dtype=np.float64)
        q = np.asarray(self.quat, dtype=np.float64)
        object.__setattr__(self, "t_ns", t)
        object.__setattr__(self, "xyz", xyz)
        object.__setattr__(self, "quat", q)
        if t.ndim != 1 or xyz.shape != (len(t), 3) or q.shape != (len(t), 4):
            raise InputError(f"{self.name}: expected t (N,), xyz (N,3), quat (N,4); got "
                             f"{t.shape}, {xyz.shape}, {q.shape}")
        if len(t) == 0:
            raise InputError(f"{self.name}: trajectory is empty")
        if np.any(np.diff(t) <= 0):
            k = int(np.argmax(np.diff(t) <= 0))
            raise InputError(f"{self.name}: timestamps must increase strictly; t[{k + 1}] = {t[k + 1]} ns "
                             f"after t[{k}] = {t[k]} ns")
        if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(q))):
            raise InputError(f"{self.name}: non-finite position or quaternion values")
        norms = np.linalg.norm(q, axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-3):
            k = int(np.argmax(np.abs(norms - 1.0)))
            raise InputError(f"{self.name}: quaternion {k} has norm {norms[k]:.6f}, expected 1")

    def __len__(self) -> int:
        return len(self.t_ns)

    def rotations(self) -> np.ndarray:
        return Rotation.from_quat(self.quat).as_matrix()

    def subset(self, idx: np.ndarray) -> "Trajectory":
        return Trajectory(self.t_ns[idx], self.xyz[idx], self.quat[idx], self.name)


def associate(t_ref_ns: np.ndarray, t_est_ns: np.ndarray, max_diff_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Pair poses by nearest time within max_diff_s (evo's nearest-time rule).

    Like evo, each pose of the trajectory with fewer poses gets the nearest pose of the
    other one, ties going to the earlier stamp. Returns index arrays (i_ref, i_est).
    """
    t_ref = np.asarray(t_ref_ns, dtype=np.int64)
    t_est = np.asarray(t_est_ns, dtype=np.int64)
    max_diff = int(round(max_diff_s * 1e9))
    # evo starts from the shorter trajectory; the estimate when both are as long.
    est_short = len(t_est) <= len(t_ref)
    short, long_ = (t_est, t_ref) if est_short else (t_ref, t_est)
    ub = np.searchsorted(long_, short, side="right")
    hi = np.minimum(ub, len(long_) - 1)
    lo = np.maximum(ub - 1, 0)
    d_hi = np.abs(long_[hi] - short)
    d_lo = np.abs(short - long_[lo])
    pick = np.where(d_lo <= d_hi, lo, hi)  # ties go to the earlier stamp, as in evo
    ok = np.minimum(d_lo, d_hi) <= max_diff
    i_short = np.nonzero(ok)[0]
    i_long = pick[ok]
    return (i_long, i_short) if est_short else (i_short, i_long)


def umeyama_se3(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising sum ||dst - (R src + t)||^2 (Umeyama 1991, no scale)."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    cov = (dst - mu_d).T @ (src - mu_s) / len(src)
    U, _, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    return R, mu_d - R @ mu_s


@dataclass(frozen=True)
class PoseErrors:
    """Per-pose position errors after association and alignment."""

    t_ns: np.ndarray      # the reference's stamp of each pair (shared by every variant: paired tests)
    errors: np.ndarray
    n_ref: int
    n_est: int
    t_est_ns: np.ndarray  # the estimate's stamp of each pair (what says whether a pose is in a span)

    @property
    def mean(self) -> float:
        return float(np.mean(self.errors))


def ape_errors(ref: Trajectory, est: Trajectory, align: Literal["origin", "se3", "none"] = "origin",
               max_diff_s: float = 0.01) -> PoseErrors:
    """Position error of every associated pose after the chosen alignment."""
    i_ref, i_est = associate(ref.t_ns, est.t_ns, max_diff_s)
    if len(i_ref) < (3 if align == "se3" else 1):
        raise InputError(f"APE of {est.name} against {ref.name}: only {len(i_ref)} poses associate within "
                         f"{max_diff_s} s (times {est.t_ns[0]}..{est.t_ns[-1]} ns vs {ref.t_ns[0]}..{ref.t_ns[-1]} ns)")
    R, t = alignment(ref, est, i_ref, i_est, align)
    p_ref, p_est = ref.xyz[i_ref], est.xyz[i_est] @ R.T + t
    err = np.linalg.norm(p_est - p_ref, axis=1)
    return PoseErrors(ref.t_ns[i_ref], err, len(ref), len(est), est.t_ns[i_est])


def alignment(ref: Trajectory, est: Trajectory, i_ref: np.ndarray, i_est: np.ndarray,
              align: Literal["origin", "se3", "none"]) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) that maps estimate positions onto the reference: p' = R p + t."""
    if align == "origin":
        # evo's align_origin: T = T_ref0 T_est0^-1 over the first associated pair.
        R_ref0 = Rotation.from_quat(ref.quat[i_ref[0]]).as_matrix()
        R_est0 = Rotation.from_quat(est.quat[i_est[0]]).as_matrix()
        R = R_ref0 @ R_est0.T
        return R, ref.xyz[i_ref[0]] - R @ est.xyz[i_est[0]]
    if align == "se3":
        return umeyama_se3(est.xyz[i_est], ref.xyz[i_ref])
    if align == "none":
        return np.eye(3), np.zeros(3)
    raise ValueError(f"align = {align!r}: expected 'origin', 'se3' or 'none'")


def aligned_positions(ref: Trajectory, est: Trajectory, align: Literal["origin", "se3", "none"] = "origin",
                      max_diff_s: float = 0.01) -> np.ndarray:
    """All estimate positions under the alignment APE uses (for plots)."""
    i_ref, i_est = associate(ref.t_ns, est.t_ns, max_diff_s)
    if len(i_ref) == 0:
        raise InputError(f"{est.name}: no pose associates with {ref.name} within {max_diff_s} s")
    R, t = alignment(ref, est, i_ref, i_est, align)
    return est.xyz @ R.T + t


def ape(ref: Trajectory, est: Trajectory, align: Literal["origin", "se3", "none"] = "origin",
        max_diff_s: float = 0.01) -> float:
    """Mean position error (m); the paper's APE with align='origin'."""
    return ape_errors(ref, est, align, max_diff_s).mean


@dataclass(frozen=True)
class Intervals:
    """IMU sample index ranges: interval m integrates samples start[m]..end[m]-1, ends at t[end[m]]."""

    start: np.ndarray
    end: np.ndarray
    skipped_gap: int
    skipped_coverage: int = 0
    skipped_short: int = 0

    def counts(self) -> dict[str, int]:
        """The intervals a metric was averaged over and those it left out, by reason."""
        return {"used": len(self.start), "skipped_gap": self.skipped_gap, "skipped_short": self.skipped_short,
                "skipped_coverage": self.skipped_coverage}


def cut_intervals(t_ns: np.ndarray, interval_s: float, max_gap_s: float) -> Intervals:
    """Consecutive, non-overlapping intervals of interval_s on the IMU time grid.

    Boundaries are the samples nearest to t0 + m * interval_s (the samples after the last whole
    interval are left out). Each boundary is within half a period of its target, so a whole
    interval is within one period of interval_s, or a little more with stamp jitter: at any rate,
    not only at one that divides interval_s. Shorter pieces (next to an IMU gap, where boundaries
    collapse onto its edges) and intervals containing a gap > max_gap_s are skipped and counted.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    if len(t) < 2:
        return Intervals(np.zeros(0, np.int64), np.zeros(0, np.int64), 0)
    step = int(round(interval_s * 1e9))
    targets = np.arange(t[0], t[-1] + 1, step, dtype=np.int64)
    ub = np.clip(np.searchsorted(t, targets), 0, len(t) - 1)
    lb = np.maximum(ub - 1, 0)
    bounds = np.where(np.abs(t[lb] - targets) <= np.abs(t[ub] - targets), lb, ub)
    bounds = np.unique(bounds)
    start, end = bounds[:-1], bounds[1:]
    period = int(np.median(np.diff(t)))
    full = (t[end] - t[start]) >= step - (3 * period) // 2  # one period of rounding, half of jitter
    n_short = int((~full).sum())
    start, end = start[full], end[full]
    gaps = np.diff(t)
    big = np.concatenate([[0], np.cumsum(gaps > int(round(max_gap_s * 1e9)))])
    has_gap = big[end] - big[start] > 0
    if has_gap.any() or n_short:
        log.info("skipped %d of %d intervals of %.3g s that span an IMU gap > %.3g s, and %d shorter pieces",
                 int(has_gap.sum()), len(start), interval_s, max_gap_s, n_short)
    return Intervals(start[~has_gap], end[~has_gap], int(has_gap.sum()), skipped_short=n_short)


@dataclass(frozen=True)
class GroundTruthStates:
    """Ground-truth rotation, velocity and position interpolated at query times."""

    R: np.ndarray
    v: np.ndarray
    p: np.ndarray


def ground_truth_states(gt: Trajectory, t_query_ns: np.ndarray,
                        velocity: np.ndarray | None = None) -> GroundTruthStates:
    """Interpolate gt at t_query (linear position/velocity, slerp rotation).

    Without a velocity column (gt.parquet has none), velocity is the central difference of
    the ground-truth positions (np.gradient, second order on non-uniform stamps).
    """
    tq = np.asarray(t_query_ns, dtype=np.int64)
    if len(gt) < 2:
        raise InputError(f"{gt.name}: needs at least 2 poses to interpolate, has {len(gt)}")
    if tq.size and (tq.min() < gt.t_ns[0] or tq.max() > gt.t_ns[-1]):
        raise InputError(f"{gt.name}: query times {tq.min()}..{tq.max()} ns fall outside the ground truth "
                         f"{gt.t_ns[0]}..{gt.t_ns[-1]} ns")
    # Relative seconds keep float64 interpolation exact to well below a nanosecond.
    ts = (gt.t_ns - gt.t_ns[0]).astype(np.float64) * 1e-9
    tqs = (tq - gt.t_ns[0]).astype(np.float64) * 1e-9
    if velocity is None:
        velocity = np.gradient(gt.xyz, ts, axis=0, edge_order=2)
    velocity = np.asarray(velocity, dtype=np.float64)
    p = np.stack([np.interp(tqs, ts, gt.xyz[:, i]) for i in range(3)], axis=1)
    v = np.stack([np.interp(tqs, ts, velocity[:, i]) for i in range(3)], axis=1)
    R = Slerp(ts, Rotation.from_quat(gt.quat))(tqs).as_matrix()
    return GroundTruthStates(R, v, p)


@dataclass(frozen=True)
class IntervalErrors:
    """Endpoint position error of each dead-reckoned interval."""

    t_start_ns: np.ndarray
    errors: np.ndarray
    intervals: Intervals
    interval_s: float

    @property
    def mean(self) -> float:
        return float(np.mean(self.errors)) if len(self.errors) else float("nan")


def interval_errors(t_ns: np.ndarray, gyro: np.ndarray, acc: np.ndarray, gt: Trajectory, interval_s: float,
                    gravity_mps2: float = 9.81, max_gap_s: float = 0.05,
                    gt_velocity: np.ndarray | None = None, integration: str = "midpoint") -> IntervalErrors:
    """The paper's RPE protocol over intervals of interval_s (RPE: 0.2 s; drift: 1, 5, 10 s).

    Each interval starts from the ground-truth pose and velocity at its first IMU sample and
    is integrated with the given (raw or corrected) gyro/acc; the error is the distance
    between the integrated and the ground-truth position at its last sample. Intervals
    outside the ground truth's time span are skipped and counted. integration: the IMU step,
    "midpoint" (the graph's, pgo.integration's default: the evaluate stage passes the setting, so
    the metric scores the IMU and not a step the pipeline does not take) or "zoh" (eq. 3 as printed).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    gyro = np.asarray(gyro, dtype=np.float64)
    acc = np.asarray(acc, dtype=np.float64)
    if gyro.shape != (len(t), 3) or acc.shape != (len(t), 3):
        raise InputError(f"IMU arrays: expected ({len(t)}, 3), got gyro {gyro.shape}, acc {acc.shape}")
    iv = cut_intervals(t, interval_s, max_gap_s)
    inside = (t[iv.start] >= gt.t_ns[0]) & (t[iv.end] <= gt.t_ns[-1])
    n_out = int((~inside).sum())
    if n_out:
        log.info("skipped %d intervals of %.3g s outside the ground truth's time span", n_out, interval_s)
    iv = Intervals(iv.start[inside], iv.end[inside], iv.skipped_gap, n_out, iv.skipped_short)
    if len(iv.start) == 0:
        return IntervalErrors(np.zeros(0, np.int64), np.zeros(0), iv, interval_s)
    s0 = ground_truth_states(gt, t[iv.start], gt_velocity)
    s1 = ground_truth_states(gt, t[iv.end], gt_velocity)
    p_end = integrate_from(t, gyro, acc, t[iv.start], t[iv.end], s0, gravity_mps2, integration)
    return IntervalErrors(t[iv.start], np.linalg.norm(p_end - s1.p, axis=1), iv, interval_s)


def integrate_from(t: np.ndarray, gyro: np.ndarray, acc: np.ndarray, t_start_ns: np.ndarray,
                   t_end_ns: np.ndarray, s0: "GroundTruthStates", gravity_mps2: float,
                   integration: str = "midpoint") -> np.ndarray:
    """End positions of IMU-only integration over each [t_start, t_end] from states s0.

    Uses the method's own preintegration (eq. 3) and propagation (eq. 4), the one IMU
    implementation of the project; tests/test_metrics.py checks it against an
    independent step-by-step integrator and closed forms.
    """
    import torch

    from kiss_imu.imu import cut_intervals as cut_steps
    from kiss_imu.imu import preintegrate, propagate

    steps = cut_steps(t, t_start_ns, t_end_ns)
    with torch.no_grad():
        mid = integration == "midpoint"
        pre = preintegrate(steps.gather(gyro, mid), steps.gather(acc, mid), steps.dt, steps.mask,
                           integration=integration)
        _, _, p_end = propagate(torch.as_tensor(s0.R), torch.as_tensor(s0.v), torch.as_tensor(s0.p), pre,
                                g=(0.0, 0.0, -gravity_mps2))
    return p_end.numpy()
