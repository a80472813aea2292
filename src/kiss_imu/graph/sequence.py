"""The pose graph of one sequence: ICP edges + (corrected) IMU, bias states, information from models.

One function builds and solves every graph of the pipeline: the pgo stage's (raw IMU, fixed
multipliers: the `baseline` trajectory), the training-time label refresh's and every variant
of the evaluate stage (``solve_sequence``). Nodes are the ICP scan times (the first edge's t_i,
then every edge's t_j); edge e joins nodes e and e+1. Per edge:
- an IMU factor, bias-aware: preintegrated (midpoint steps by default) at a bias estimate with
  first-order bias Jacobians, integrated again when the estimate moves past a tolerance; its
  information from the covariance propagated from the unit's noise densities, their white noise
  raised to what the recording measures in motion (fixed variants, `pgo.imu_noise: recording`),
  or from the network's (adaptive variants), times w2..w4 or tau;
- a bias random-walk factor from the unit's random-walk densities and the interval length;
- an ICP between-pose factor where the edge is usable (ok, not withheld by an outage, with a
  finite positive-definite information): each edge's registration information times w1, or
  eq. 11's overlap times kappa; Huber-robust by default.
The first node has a prior on its state (its yaw fixes the gauge; its roll and pitch only as well as
the accelerometer's turn-on bias allows) and on its biases (the gyro's measured over a static start
where there is one, else zero with the unit's turn-on spread). Then, per recording,
variance-component estimation (graph/variance.py) rescales the ICP information per group (tilt,
yaw about the vertical IMU axis, translation; `pgo.icp_rotation_groups`) so that each group's
residuals match its redundancy, and the graph is solved again.
Edges the IMU stream does not cover (a recording whose IMU starts late or stops early) are
trimmed at the ends, logged and counted.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field, replace
from typing import Literal, get_args, get_origin, get_type_hints

import numpy as np
import pandas as pd

from kiss_imu import lie
from kiss_imu.errors import InputError
from kiss_imu.graph.chain_errors import IcpErrorModel
from kiss_imu.graph.coupling import recoloured, rot_trans_correlation
from kiss_imu.graph.factors import BiasFactors, DriftFactors, ImuFactors, PoseFactors, Prior, ScanFactors, States
from kiss_imu.graph.init import initial_states, static_edges
from kiss_imu.graph.lm import Repreintegration, solve_chain
from kiss_imu.graph.scan_errors import (MIN_SHARE, drift_information, drift_split, scan_error_information, scan_error_rms,
                                        split_edge_variance, with_fallback)
from kiss_imu.graph.variance import icp_groups, scale_vector
from kiss_imu.imu import GAP_FACTOR, covered_span, gap_intervals, in_motion_densities, preintegrate_stream
from kiss_imu.information import (ImuNoise, Repairs, adaptive_icp_information, icp_information, imu_information,
                                  positive_definite)
from kiss_imu.information.table import has_information, information_from_table

log = logging.getLogger(__name__)

__all__ = ["EDGE_COLUMNS", "NODE_COLUMNS", "Edges", "Weights", "Solver", "SequenceResult", "start_attitude_information",
           "PgoOutput", "edges_to_poses", "solve_sequence", "run_pgo", "nodes_frame", "states_from_nodes"]

EDGE_COLUMNS = ["edge", "t_i_ns", "t_j_ns", "x", "y", "z", "qx", "qy", "qz", "qw", "ok"]
NODE_COLUMNS = ["node", "t_ns", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "vz",
                "bgx", "bgy", "bgz", "bax", "bay", "baz"]
IMU_COLUMNS = ["t_ns", "gx", "gy", "gz", "ax", "ay", "az"]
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


@dataclass(frozen=True)
class Edges:
    """Consecutive ICP edges: times (E,), relative poses (E,4,4) of j in i, overlap (E,), ok (E,),
    registration information (E,6,6) [rot, trans] or None (then the fallback sigmas apply)."""

    t_i_ns: np.ndarray
    t_j_ns: np.ndarray
    T: np.ndarray
    overlap: np.ndarray
    ok: np.ndarray
    info: np.ndarray | None = None
    degenerate: np.ndarray | None = None  # (E,) flagged for a degenerate scene only

    @classmethod
    def from_table(cls, df, source: str = "ICP edges") -> "Edges":
        _check_edges(df, source)
        T = edges_to_poses(df)
        ok = df["ok"].to_numpy(bool)
        T[~ok & ~np.isfinite(T).all((1, 2))] = np.eye(4)  # a failed edge without a pose: keep arrays finite
        overlap = df["overlap"].to_numpy(np.float64) if "overlap" in df else np.full(len(df), np.nan)
        degenerate = (df["fail_reason"].to_numpy(str) == "degenerate") if "fail_reason" in df else None
        info = information_from_table(df) if has_information(df) else None
        if info is None:
            log.warning("%s: no registration information columns (an older icp artifact?): ICP factors use "
                        "pgo.icp_fallback_sigma_rot/trans", source)
        return cls(df["t_i_ns"].to_numpy(np.int64), df["t_j_ns"].to_numpy(np.int64), T, overlap, ok, info, degenerate)

    @property
    def in_graph(self) -> np.ndarray:
        """Edges that may carry an ICP factor: ok ones, and those flagged only for a degenerate scene
        when the edge has its own information (weak along the free directions, firm elsewhere:
        dropping them would throw away what ICP still measures)."""
        if self.info is None or self.degenerate is None:
            return self.ok
        return self.ok | self.degenerate

    def __len__(self) -> int:
        return len(self.t_i_ns)

    def subset(self, sl: slice) -> "Edges":
        cut = lambda x: None if x is None else x[sl]  # noqa: E731
        return Edges(self.t_i_ns[sl], self.t_j_ns[sl], self.T[sl], self.overlap[sl], self.ok[sl], cut(self.info),
                     cut(self.degenerate))

    @property
    def t_nodes(self) -> np.ndarray:
        return np.concatenate([self.t_i_ns[:1], self.t_j_ns])


@functools.cache
def _choices(cls) -> dict[str, tuple]:
    """Field -> the values its Literal (or optional Literal) annotation allows, for a dataclass."""
    out = {}
    for name, hint in get_type_hints(cls).items():
        parts = (hint,) if get_origin(hint) is Literal else get_args(hint)
        values = tuple(v for a in parts if get_origin(a) is Literal for v in get_args(a))
        if values:
            out[name] = values + ((None,) if type(None) in parts else ())
    return out


def _check_choices(obj, section: str) -> None:
    """A direct API caller's mode string gets the error params.yaml's validation would give, not
    silently another branch."""
    for name, values in _choices(type(obj)).items():
        if getattr(obj, name) not in values:
            raise InputError(f"{section}.{name} = {getattr(obj, name)!r}; expected one of {list(values)}")


@dataclass(frozen=True)
class Weights:
    """How information is built: 'fixed' uses the multipliers w_*; 'adaptive' eq. 11 with kappa/tau
    (module docstring). icp / imu override the mode for one sensor (None: as mode), e.g. adaptive IMU
    information with fixed ICP weights, to tell which half of eq. 11 helps (benchmarks/weights_ablation.py)."""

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
    imu_information: Literal["block", "full"] = "full"
    min_variance: float = 1e-12
    icp: Literal["fixed", "adaptive"] | None = None
    imu: Literal["fixed", "adaptive"] | None = None

    def __post_init__(self):
        _check_choices(self, "weights")


@dataclass(frozen=True)
class Solver:
    """Solver settings shared by every graph (the `pgo` section; ``from_params``)."""

    prior_rot: float = 1e4
    prior_vel: float = 1e2
    prior_pos: float = 1e6
    robust: Literal["none", "huber", "cauchy"] = "huber"
    robust_scale: float = 3.0
    max_iterations: int = 20
    rel_tol: float = 1e-6
    window: int = 0  # 0: the whole sequence at once
    window_prior: float = 1e8
    gravity: float = 9.81
    init_duration: float = 1.0
    integration: Literal["midpoint", "zoh"] = "midpoint"
    icp_fallback_sigma_rot: float = 2e-3
    icp_fallback_sigma_trans: float = 2e-2
    variance_estimation: int = 3
    repreintegrate_gyro: float = 1e-3
    repreintegrate_acc: float = 1e-2
    static_speed: float = 0.05
    static_rate: float = 0.02
    imu_noise: Literal["recording", "model"] = "recording"
    icp_errors: Literal["scan", "edge"] = "scan"
    icp_rotation_groups: Literal["tilt_yaw", "one"] = "tilt_yaw"
    icp_drift: Literal["auto", "off"] = "auto"
    icp_coupling: Literal["residuals", "registration"] = "residuals"

    def __post_init__(self):
        _check_choices(self, "pgo")

    @classmethod
    def from_params(cls, p) -> "Solver":
        return cls(**{k: getattr(p, k) for k in cls.__dataclass_fields__})


@dataclass
class SequenceResult:
    t_ns: np.ndarray
    states: States
    icp_used: int
    icp_withheld: int
    converged: bool
    iterations: int
    repairs: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)
    icp_model: IcpErrorModel | None = None  # the ICP errors' model at the final scales (graph/chain_errors.py)

    # the fields evaluate reads under their old names
    @property
    def R(self):
        return self.states.R

    @property
    def p(self):
        return self.states.p

    @property
    def v(self):
        return self.states.v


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


def _block_scaled(info: np.ndarray, variance_factors) -> np.ndarray:
    """S^-1/2 Omega S^-1/2 with S = diag(variance_factors): each block's information divided by its
    variance factor, the couplings by the geometric mean."""
    d = 1.0 / np.sqrt(np.asarray(variance_factors, np.float64))
    return d[:, None] * info * d[None, :]


def start_attitude_information(R0: np.ndarray, prior_rot: float, gravity: float, accel_bias_sigma: float) -> np.ndarray:
    """3x3 prior information on the first node's attitude (body-frame tangent, Log(R0^T R)).

    Yaw is the gauge: `prior_rot` about world z. Roll and pitch come from gravity, which the
    accelerometer measures only up to its bias: a horizontal bias b reads as a tilt of b / g, and
    only later rotations tell the two apart. So the tilt's information is (g / sigma_b)^2 from the
    unit's turn-on spread (at most prior_rot); pinning it tighter at a start estimate that carries
    the bias held the whole graph at a wrong tilt (docs/math.md)."""
    u = np.asarray(R0, np.float64).T @ np.array([0.0, 0.0, 1.0])
    uu = np.outer(u, u)
    tilt = min(prior_rot, (gravity / accel_bias_sigma) ** 2)
    return prior_rot * uu + tilt * (np.eye(3) - uu)


def solve_sequence(t_imu_ns: np.ndarray, gyro: np.ndarray, acc: np.ndarray, edges: Edges, noise: ImuNoise,
                   weights: Weights, *, eta: np.ndarray | None = None, withheld: np.ndarray | None = None,
                   solver: Solver = Solver(), bias_prior_scale: float = 1.0, init: States | None = None,
                   drift_found: bool | None = None, source: str = "sequence") -> SequenceResult:
    """Build and solve the graph of one sequence (module docstring).

    gyro, acc (N,3): the IMU stream (raw, or corrected by a network); eta (N,6): the network's
    noise densities, needed for adaptive IMU information; withheld (E,): ICP edges left out (an
    outage); bias_prior_scale: the first node's bias prior is the unit's turn-on spread times this
    (a learned correction leaves a smaller residual bias); init: warm start (nodes of the
    trimmed edges), else the ICP chain with gravity-aligned attitude; drift_found: whether another
    graph on the same edges found that their translation errors persist (its summary's drift):
    this graph then fits that part from its own residuals but does not decide again (None: it
    decides, graph/scan_errors.drift_split).
    """
    if solver.icp_errors == "scan" and solver.window:
        # Measured on a simulated chain: windows lose the scan errors' coupling across boundaries
        # (5x the independent model's windowed error), so the combination is refused.
        raise InputError(f"pgo.window = {solver.window} with pgo.icp_errors = 'scan': windowed solves do not "
                         "support scan errors; set pgo.window: 0 (the default) or pgo.icp_errors: edge")
    t_imu = np.asarray(t_imu_ns, np.int64)
    withheld = np.zeros(len(edges), bool) if withheld is None else np.asarray(withheld, bool)
    icp_mode, imu_mode = weights.icp or weights.mode, weights.imu or weights.mode
    if imu_mode == "adaptive" and eta is None:
        raise InputError("adaptive weights need the network's noise densities eta; got none")
    span = covered_span(t_imu, edges.t_i_ns, edges.t_j_ns, source)
    trimmed = (span.start, len(edges) - span.stop)
    if sum(trimmed):
        log.warning("%s: %d edges outside the IMU stream trimmed (%d at the start, %d at the end)",
                    source, sum(trimmed), *trimmed)
    edges, withheld = edges.subset(span), withheld[span]
    n_edges = len(edges)
    t_nodes = edges.t_nodes
    g = np.array([0.0, 0.0, -solver.gravity])
    measured = None
    if imu_mode == "fixed" and solver.imu_noise == "recording":
        # What one interval cannot resolve (vibration, impacts) is noise to this graph: the model's
        # white-noise densities, raised to the recording's in-motion ones (imu/in_motion.py).
        measured = in_motion_densities(t_imu, gyro, acc, float(np.median((edges.t_j_ns - edges.t_i_ns) * 1e-9)))
    graph_noise = noise if measured is None else noise.at_least(measured.gyro, measured.accel)
    if measured is not None:
        log.info("%s: IMU white noise in motion gyro %.3g (model %.3g) rad/s/sqrt(Hz), accel %.3g (model %.3g) "
                 "m/s^2/sqrt(Hz): the graph uses gyro %.3g, accel %.3g", source, measured.gyro,
                 noise.gyro_noise_density, measured.accel, noise.accel_noise_density,
                 graph_noise.gyro_noise_density, graph_noise.accel_noise_density)
    eta_used = eta if imu_mode == "adaptive" else graph_noise.eta
    integrate = lambda k, bias, with_cov: preintegrate_stream(  # noqa: E731
        t_imu, gyro, acc, edges.t_i_ns[k], edges.t_j_ns[k], eta=eta_used if with_cov else None, bias=bias,
        integration=solver.integration)
    every = np.arange(n_edges)
    pre = integrate(every, None, False)
    if init is None:
        init = initial_states(t_nodes, edges.T, edges.in_graph & ~withheld, pre, g, solver.init_duration,
                              solver.static_speed, solver.static_rate)
    n_still = static_edges(edges.T, edges.in_graph & ~withheld, pre.dt_total, solver.static_speed, solver.static_rate)
    b0 = np.concatenate([init.bg[0], init.ba[0]])
    pre = integrate(every, b0, True)  # at the first bias estimate, with the covariance

    imu_info, r_imu = imu_information(pre.cov, *((weights.tau_R, weights.tau_v, weights.tau_p) if imu_mode == "adaptive"
                                                 else (weights.w_rot, weights.w_vel, weights.w_pos)),
                                      mode=weights.imu_information if imu_mode == "adaptive" else "full",
                                      min_variance=weights.min_variance, source=f"{source}: IMU covariance")
    edge_info = edges.info
    if edge_info is None:
        edge_info = np.broadcast_to(np.diag(np.repeat([solver.icp_fallback_sigma_rot ** -2,
                                                       solver.icp_fallback_sigma_trans ** -2], 3)),
                                    (n_edges, 6, 6)).copy()
    r_icp = Repairs()
    if icp_mode == "adaptive":
        icp_info, r_icp = adaptive_icp_information(edge_info, edges.overlap, weights.kappa_r, weights.kappa_p, source)
    else:
        icp_info = icp_information(edge_info, weights.w_icp)
    has_info = positive_definite(icp_info)
    missing = int((edges.in_graph & ~withheld & ~has_info).sum())
    if missing:
        log.warning("%s: %d usable ICP edges have no positive-definite information; no ICP factor there",
                    source, missing)
    usable = edges.in_graph & ~withheld & has_info
    ui = np.flatnonzero(usable)
    pose_f = PoseFactors(ui, ui + 1, edges.T[ui], icp_info[ui])
    scan_f, scan_info = None, None
    if solver.icp_errors == "scan":
        scan_info = scan_error_information(icp_info, has_info, solver.icp_fallback_sigma_rot,
                                           solver.icp_fallback_sigma_trans)
        scan_f = ScanFactors(np.arange(n_edges + 1), scan_info)
    imu_f = ImuFactors.from_preintegrated(every, every + 1, pre, imu_info)
    # An edge over an IMU dropout gets no IMU factor: a held sample is not a measurement of it.
    imu_edges = np.flatnonzero(~gap_intervals(t_imu, edges.t_i_ns, edges.t_j_ns))
    n_gap = n_edges - len(imu_edges)
    if n_gap:
        stranded = np.setdiff1d(every, np.union1d(imu_edges, ui))
        if stranded.size:
            raise InputError(f"{source}: edge {int(stranded[0])} ({stranded.size} in all) spans an IMU gap and has "
                             "no usable ICP factor either: nothing links its two nodes")
        log.warning("%s: %d edges span an IMU gap (a step over %g median sample periods): no IMU factor there, "
                    "their ICP factors bridge it", source, n_gap, GAP_FACTOR)
        imu_f = imu_f.select(imu_edges)
    bias_f = BiasFactors(every, every + 1, noise.bias_walk_information(pre.dt_total))
    T_static = float(pre.dt_total[:n_still].sum())
    gyro_sigma = None
    if n_still:  # the static start measured the gyro bias: its sigma is the noise averaged over it
        gyro_sigma = float(np.hypot(noise.gyro_noise_density / np.sqrt(T_static), noise.gyro_random_walk * np.sqrt(T_static)))
    prior_info = np.diag([solver.prior_rot] * 3 + [solver.prior_vel] * 3 + [solver.prior_pos] * 3)
    prior_info[:3, :3] = start_attitude_information(init.R[0], solver.prior_rot, solver.gravity,
                                                    noise.accel_bias_sigma * bias_prior_scale)
    prior = Prior(init.R[0].copy(), init.p[0].copy(), init.v[0].copy(), prior_info, 0,
                  b0, noise.bias_prior_information(gyro_sigma, bias_prior_scale))
    repre = Repreintegration(lambda k, b: integrate(imu_edges[k], b, False), solver.repreintegrate_gyro,
                             solver.repreintegrate_acc)
    kw = dict(robust=solver.robust, robust_scale=solver.robust_scale, gravity=g, max_iterations=solver.max_iterations,
              rel_tol=solver.rel_tol, window=solver.window or None, bias_factors=bias_f, repreintegration=repre,
              window_prior_info=np.eye(15) * solver.window_prior, scan_factors=scan_f)
    # Variance components per recording, for the ICP factors: their registration information is a
    # white-noise model of errors that are mostly systematic, so its scale is what is unknown;
    # tilt, yaw and translation err by different factors (graph/variance.py). The IMU keeps its unit's model: its
    # velocity/position residuals have no redundancy (the free velocities absorb them) and its
    # rotation group absorbs ICP's correlated rotation errors (docs/math.md, measured).
    parts = icp_groups(solver.icp_rotation_groups, init.R[0])
    groups = {"icp": [(f"icp_{a}", rows) for a, rows in parts], "scan": [(f"scan_{a}", rows) for a, rows in parts],
              "drift": [("drift_trans", np.arange(3))], "drift_start": [("drift_trans", np.arange(3))]}
    iterations, rounds = 0, []
    drift = None  # (starting information (E+1,3,3), rho) once the split finds a persistent part

    every_info = with_fallback(icp_info, has_info, solver.icp_fallback_sigma_rot, solver.icp_fallback_sigma_trans)

    def error_model(scales, with_scan) -> IcpErrorModel:
        # every edge's, the withheld and unusable ones' too: what the graph takes the chain to be worth
        return IcpErrorModel(_block_scaled(every_info, scale_vector(scales, "icp", parts)),
                             None if not with_scan else _block_scaled(scan_info, scale_vector(scales, "scan", parts)),
                             None if not with_scan or drift is None else drift[0] / scales["drift_trans"],
                             0.0 if not with_scan or drift is None else drift[1])

    def solve(scales, start, with_scan):
        nonlocal iterations
        m = error_model(scales, with_scan)
        pf = replace(pose_f, info=m.edge_info[ui])
        sf = None if m.scan_info is None else replace(scan_f, info=m.scan_info)
        df = None if m.drift_info is None else DriftFactors(m.drift_info, m.rho)
        r = solve_chain(t_nodes, start, pf if len(pf) else None, imu_f, prior,
                        variance=groups if solver.variance_estimation > 0 else False,
                        **{**kw, "scan_factors": sf, "drift_factors": df})
        iterations += r.iterations
        return r

    def estimate(res, scales, with_scan):
        for _ in range(solver.variance_estimation):
            factors = {}
            for name in scales:
                chi2, red = res.variance.get(name, (0.0, 0.0))
                if red > 1.0:  # a group with (almost) no redundancy cannot be estimated
                    factors[name] = float(np.clip(chi2 / red, 1e-3, 1e3))
            rounds.append(factors)
            if all(abs(np.log(f)) < 0.05 for f in factors.values()):
                break  # within 5 %: the information is consistent with the residuals
            for name, f in factors.items():
                scales[name] *= f
            res = solve(scales, res.states, with_scan)
        return res, scales

    # First every edge on its own (each edge's scale explains all its error), then, with scan
    # errors, that scale split between the scans and the edges by how the residuals of
    # consecutive edges correlate (graph/scan_errors.py), and the estimation goes on from there:
    # started from equal shares it crawls towards a component near zero.
    scales = {f"icp_{a}": 1.0 for a, _ in parts}
    res, scales = estimate(solve(scales, init, False), scales, False)
    scaled = lambda info: _block_scaled(info, scale_vector(scales, "icp", parts))  # noqa: E731
    drift_decision, decided = drift_found, "here" if drift_found is None else "given"
    coupling = None
    if solver.icp_coupling == "residuals" and solver.variance_estimation > 0 and len(ui):
        # Whether the edges' errors persist is decided on these residuals, before the correction: the
        # decision sits near its evidence bound, and re-whitened residuals moved it across
        # (check_wheeled_train: drift states found, 0.707 -> 1.349 m; docs/math.md).
        if scan_f is not None and solver.icp_drift == "auto" and drift_found is None:
            drift_decision = bool(drift_split(pose_f, res.states, scaled(icp_info[ui]), None)[0] > MIN_SHARE)
        coupling = rot_trans_correlation(pose_f, res.states, scaled(icp_info[ui]))
        icp_info = recoloured(icp_info, coupling["C"])
        every_info = with_fallback(icp_info, has_info, solver.icp_fallback_sigma_rot, solver.icp_fallback_sigma_trans)
        if scan_f is not None:
            scan_info = scan_error_information(icp_info, has_info, solver.icp_fallback_sigma_rot,
                                               solver.icp_fallback_sigma_trans)
        res, scales = estimate(solve(scales, res.states, False), scales, False)
    split = None
    if scan_f is not None:
        # the split is read per family (rotation, translation); tilt and yaw share it
        split = split_edge_variance(pose_f, res.states, scaled(icp_info[ui]))
        family = lambda a: "trans" if a == "trans" else "rot"  # noqa: E731
        drift_summary = None
        if solver.icp_drift == "auto" and solver.variance_estimation > 0:
            # the translation's persistent part (graph/scan_errors.drift_split) replaces its split.
            # Its scale is a variance component: without the estimation ("the models as they are") there
            # is none, and the residuals' correlations alone say nothing about its size.
            s_d, rho, s_n, acf = drift_split(pose_f, res.states, scaled(icp_info[ui]), drift_decision)
            drift_summary = {"share": s_d, "rho": rho, "scan": s_n, "acf": [float(x) for x in acf],
                             "decided": decided, "states": bool(s_d > MIN_SHARE)}
            if drift_summary["states"]:
                split["trans"] = split["trans"]._replace(scan=s_n, edge=max(1.0 - 2.0 * s_n - s_d, MIN_SHARE), phi=0.0)
                drift = (drift_information(icp_info, has_info, solver.icp_fallback_sigma_trans), rho)
        scales = {**{f"icp_{a}": scales[f"icp_{a}"] * split[family(a)][1] for a, _ in parts},
                  **{f"scan_{a}": scales[f"icp_{a}"] * split[family(a)][0] for a, _ in parts},
                  **({} if drift is None else {"drift_trans": scales["icp_trans"] * drift_summary["share"]})}
        res, scales = estimate(solve(scales, res.states, True), scales, True)
    X = res.states
    log.info("%s: ICP %s, IMU %s: %d nodes, %d ICP factors (%d withheld, %d without information), "
             "ICP variance factors %s, cost %.4g in %d iterations (%s), %d IMU factors integrated "
             "again", source, icp_mode, imu_mode, len(t_nodes), len(ui), int(withheld.sum()), missing,
             " ".join(f"{g} {v:.3g}" for g, v in scales.items() if g.startswith("icp_")), res.cost, iterations,
             "converged" if res.converged else "NOT converged", res.repreintegrated)
    repairs = {**Repairs(r_icp.nan_overlap, r_imu.floored_covariances).as_dict(), "icp_without_information": missing,
               "edges_trimmed_start": trimmed[0], "edges_trimmed_end": trimmed[1], "imu_gap_edges": int(n_gap)}
    summary = {"nodes": int(len(t_nodes)), "icp_factors": int(len(ui)), "icp_failed": int((~edges.ok).sum()),
               "icp_degenerate_used": int((usable & ~edges.ok).sum()), "imu_factors": int(len(imu_f)), "edges_trimmed": int(sum(trimmed)), "static_start_s": T_static,
               **{f"variance_scale_{g}": v for g, v in scales.items()},
               "variance_groups": {a: [int(r) for r in rows] for a, rows in parts},
               "coupling": None if coupling is None else {"rot_trans": coupling["C"].tolist(),
                                                          **{k: coupling[k] for k in ("residuals", "excluded", "shrink")}},
               "variance_rounds": rounds,
               **({} if split is None else {"scan_split": {a: {"lag1": v.lag1, "scan": v.scan, "edge": v.edge, "phi": v.phi}
                                                           for a, v in split.items()},
                                            "scan_error_rms": scan_error_rms(X.n[:, :6]),
                                            "drift": drift_summary}),
               "imu_noise": {"source": "model" if measured is None else "max(model, in motion)",
                             "gyro_noise_density": graph_noise.gyro_noise_density,
                             "accel_noise_density": graph_noise.accel_noise_density,
                             "in_motion": None if measured is None else measured.as_dict()}, "cost": res.cost, "iterations": int(iterations),
               "converged": bool(res.converged), "repreintegrated": int(res.repreintegrated), "costs": res.costs}
    return SequenceResult(t_nodes, X, int(len(ui)), int(withheld.sum()), bool(res.converged), int(iterations),
                          repairs, summary, error_model(scales, scan_f is not None))


@dataclass
class PgoOutput:
    nodes: pd.DataFrame
    result: SequenceResult
    summary: dict = field(default_factory=dict)


def nodes_frame(t_ns: np.ndarray, X: States) -> pd.DataFrame:
    q = lie.matrix_to_quat(X.R)
    return pd.DataFrame({
        "node": np.arange(len(t_ns), dtype=np.int32), "t_ns": np.asarray(t_ns, dtype=np.int64),
        "x": X.p[:, 0], "y": X.p[:, 1], "z": X.p[:, 2],
        "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3],
        "vx": X.v[:, 0], "vy": X.v[:, 1], "vz": X.v[:, 2],
        "bgx": X.bg[:, 0], "bgy": X.bg[:, 1], "bgz": X.bg[:, 2],
        "bax": X.ba[:, 0], "bay": X.ba[:, 1], "baz": X.ba[:, 2]})


def states_from_nodes(nodes: pd.DataFrame) -> States:
    R = lie.quat_to_matrix(nodes[["qx", "qy", "qz", "qw"]].to_numpy(np.float64))
    bias = {k: nodes[[k + a for a in "xyz"]].to_numpy(np.float64) if k + "x" in nodes else None for k in ("bg", "ba")}
    return States(R, nodes[["x", "y", "z"]].to_numpy(np.float64), nodes[["vx", "vy", "vz"]].to_numpy(np.float64),
                  bias["bg"], bias["ba"])


def run_pgo(imu: pd.DataFrame, edges: pd.DataFrame, params, noise: ImuNoise, source: str = "ICP edges") -> PgoOutput:
    """The pgo stage's graph: raw IMU, fixed multipliers (params: a ``PgoParams``)."""
    e = Edges.from_table(edges, source)
    w = Weights("fixed", w_icp=params.w_icp, w_rot=params.w_rot, w_vel=params.w_vel, w_pos=params.w_pos)
    t_imu = imu["t_ns"].to_numpy(np.int64)
    out = solve_sequence(t_imu, imu[["gx", "gy", "gz"]].to_numpy(np.float64), imu[["ax", "ay", "az"]].to_numpy(np.float64),
                         e, noise, w, solver=Solver.from_params(params), source=source)
    return PgoOutput(nodes_frame(out.t_ns, out.states), out, out.summary)
