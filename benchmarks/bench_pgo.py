"""Benchmark: the bias-aware pose-graph solver vs gtsam LM on the same chains, and preintegration throughput.

    .venv/bin/python benchmarks/bench_pgo.py [--sizes 1000 10000 100000] [--seeds 0 1 2 3] [--motions robot tumble]

Each (solver, size) runs in a fresh process; "peak MB" is the rise of its peak resident memory
over the RSS after the problem was built (the peak is reset there, so the construction's own
peak does not count; before, a 1k-node row could read above a 10k-node one for that reason).
Memory the construction freed but the allocator kept is reused without showing: a lower bound.
Both solvers get the same factors: BetweenFactorPose3 / our ICP factor with the same
covariance, ImuFactor / our bias-aware IMU factor with the same preintegration and covariance
(the gtsam one, mapped to our residuals as in tests/test_pgo_gtsam.py), a bias per node tied by
BetweenFactorConstantBias / our bias random walk, the same priors and the same initial values. Writes reports/bench_pgo.md and reports/bench_pgo.csv.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import concurrent.futures as cf
import multiprocessing as mp
import os
import platform
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
STEPS, H = 10, 0.01  # IMU steps per edge (100 Hz, 10 Hz scans)


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def _reset_peak() -> float:
    """Reset the process's peak RSS to its current RSS (Linux: clear_refs 5 resets VmHWM), so that
    the peak read afterwards is the solver's, not the problem construction's; returns that RSS."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:  # not Linux, or not allowed: the peak then includes the construction
        pass
    return _rss_mb()


def _peak_mb() -> float:
    try:
        with open("/proc/self/status") as fh:
            return next(int(line.split()[1]) for line in fh if line.startswith("VmHWM")) / 1024
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def make_problem(n: int, seed: int = 0, motion: str = "robot"):
    import gtsam
    from kiss_imu import lie
    from kiss_imu.graph import States
    from kiss_imu.imu import preintegrate

    rng = np.random.default_rng(seed)
    E = n - 1
    w, a, v0 = robot_imu(E, rng) if motion == "robot" else tumble_imu(E, rng)
    # measurements carry a slowly walking bias; both solvers integrate them at zero bias
    bias = np.cumsum(rng.normal(size=(n, 6)) * WALK, 0) + np.r_[[2e-3] * 3, [2e-2] * 3]
    wm, am = w + bias[:-1, None, :3], a + bias[:-1, None, 3:]
    pre_true = preintegrate(w, a, np.full((E, STEPS), H), np.ones((E, STEPS), bool)).numpy()
    pre = preintegrate(wm, am, np.full((E, STEPS), H), np.ones((E, STEPS), bool), jacobians=True).numpy()
    params = gtsam.PreintegrationParams.MakeSharedU(9.81)
    params.setIntegrationCovariance(np.eye(3) * 1e-12)
    params.setGyroscopeCovariance(np.eye(3) * 1e-6)
    params.setAccelerometerCovariance(np.eye(3) * 1e-4)
    pims = []
    for e in range(E):
        pim = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias())
        for k in range(STEPS):
            pim.integrateMeasurement(am[e, k], wm[e, k], H)
        pims.append(pim)
    # Truth propagated through the IMU deltas (eq. 4), node by node.
    R = np.empty((n, 3, 3)); p = np.empty((n, 3)); v = np.empty((n, 3))
    R[0], p[0], v[0] = np.eye(3), 0.0, v0
    g = np.array([0, 0, -9.81])
    T = STEPS * H
    for k in range(E):
        R[k + 1] = R[k] @ pre_true.dR[k]
        v[k + 1] = v[k] + g * T + R[k] @ pre_true.dv[k]
        p[k + 1] = p[k] + v[k] * T + 0.5 * g * T * T + R[k] @ pre_true.dp[k]
    truth = States(R, p, v, bias[:, :3], bias[:, 3:])
    Tn = truth.poses()
    Z = np.linalg.inv(Tn[:-1]) @ Tn[1:] @ lie.se3_exp(rng.normal(size=(E, 6)) * 5e-4)
    icp_cov = np.tile(np.diag([1e-6] * 3 + [1e-4] * 3), (E, 1, 1))
    init = States(R @ lie.so3_exp(rng.normal(size=(n, 3)) * 0.01), p + rng.normal(size=(n, 3)) * 0.02,
                  v + rng.normal(size=(n, 3)) * 0.02)
    return truth, pims, pre, Z, icp_cov, init


def robot_imu(E: int, rng, speed: float = 1.5):
    """Body rates and specific forces (E, STEPS, 3) of a ground robot, and its start velocity: about
    `speed` m/s along a heading that wanders (AR(1) turn rate, spread ~0.3 rad/s, ~2 s correlation),
    roll and pitch pulled back to level (tilt under ~1 deg), 0.2 m/s^2 of acceleration noise. The
    pipeline's graphs look like this: a 10k-node chain spans ~1.4 km."""
    import scipy.signal
    K = E * STEPS
    yaw_rate = scipy.signal.lfilter([1.0], [1.0, -0.95], rng.normal(size=E) * 0.1)
    wn, an = rng.normal(size=(K, 3)) * [0.05, 0.05, 0.02], rng.normal(size=(K, 3)) * 0.2
    w, f = np.empty((K, 3)), np.empty((K, 3))
    R, v, up = np.eye(3), np.array([speed, 0.0, 0.0]), np.array([0.0, 0.0, 9.81])
    for k in range(K):  # sequential: each sample's specific force needs the attitude so far
        wk = np.array([-np.arctan2(R[2, 1], R[2, 2]), np.arcsin(np.clip(R[2, 0], -1, 1)), yaw_rate[k // STEPS]]) + wn[k]
        head = np.array([R[0, 0], R[1, 0], 0.0])
        acc = 0.5 * (speed * head / np.linalg.norm(head) - v) + an[k]
        w[k], f[k] = wk, R.T @ (acc + up)
        R, v = R @ _exp3(wk * H), v + acc * H
    return w.reshape(E, STEPS, 3), f.reshape(E, STEPS, 3), np.array([speed, 0.0, 0.0])


def tumble_imu(E: int, rng):
    """The stress case: random body rates up to 0.3 rad/s about a random axis per edge and a specific
    force of g along the body z plus noise. The body tumbles, so gravity is not cancelled and the chain
    accelerates to ~1 km/s (a 10k-node chain spans ~10^5-10^6 m): its drift modes have lever arms no
    robot has, and LM creeps along their flat valley (docs/math.md, "Measured")."""
    axis = rng.normal(size=(E, 1, 3))
    w = axis / np.linalg.norm(axis, axis=2, keepdims=True) * rng.uniform(-0.3, 0.3, (E, STEPS, 1))
    return w, rng.normal(size=(E, STEPS, 3)) * 0.2 + [0, 0, 9.81], np.array([1.0, 0.0, 0.0])


def _exp3(phi):
    """Rodrigues for one rotation vector: kiss_imu.lie's batched so3_exp costs ~330 us per single call
    here, this ~16 us, and robot_imu calls it once per IMU sample."""
    th = np.linalg.norm(phi)
    if th < 1e-12:
        return np.eye(3)
    k = phi / th
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * K @ K


WALK = np.r_[[1e-4] * 3, [1e-3] * 3]  # bias random walk per edge (std), [b_g, b_a]
BIAS_PRIOR = np.r_[[1e-2] * 3, [1e-1] * 3]  # std of the first node's bias prior
SWAP = [3, 4, 5, 0, 1, 2]  # gtsam's ConstantBias vector is [acc, gyro]


def _prior_cov():
    return np.diag([1e-8] * 3 + [1e-8] * 3 + [1e-8] * 3)


def run_ours(n: int, tol: float, seed: int = 0, scan: bool = False, motion: str = "robot", drift: bool = False):
    from kiss_imu.graph import BiasFactors, ImuFactors, PoseFactors, Prior, solve_chain
    from kiss_imu.graph.factors import DriftFactors, ScanFactors

    truth, pims, pre, Z, icp_cov, init = make_problem(n, seed, motion)
    info = np.empty((n - 1, 9, 9))
    for e, pim in enumerate(pims):
        M = np.zeros((9, 9))
        M[0:3, 0:3] = np.eye(3)
        M[3:6, 6:9] = pre.dR[e].T
        M[6:9, 3:6] = pre.dR[e].T
        info[e] = M.T @ np.linalg.inv(pim.preintMeasCov()) @ M
    del pims
    rss0 = _reset_peak()
    t0 = time.perf_counter()
    i, j = np.arange(n - 1), np.arange(1, n)
    pose = PoseFactors(i, j, Z, np.linalg.inv(icp_cov))
    imu = ImuFactors(i, j, pre.dR, pre.dv, pre.dp, pre.dt_total, info, pre.J_bias, np.zeros((n - 1, 6)))
    prior = Prior(truth.R[0], truth.p[0], truth.v[0], np.linalg.inv(_prior_cov()), 0, np.zeros(6),
                  np.diag(BIAS_PRIOR ** -2.0))
    walk = BiasFactors(i, j, np.broadcast_to(np.diag(WALK ** -2.0), (n - 1, 6, 6)))
    # scan errors (pgo.icp_errors: scan): 21 columns per node; their information 100x the edges'
    scans = ScanFactors(np.arange(n), np.broadcast_to(np.linalg.inv(icp_cov[0]) * 100, (n, 6, 6))) if scan else None
    # persistent edge errors (pgo.icp_drift): 3 columns more; 100x the edges' translation information, rho 0.9
    drifts = DriftFactors(np.broadcast_to(np.linalg.inv(icp_cov[0][3:, 3:]) * 100, (n, 3, 3)), 0.9) if drift else None
    t1 = time.perf_counter()
    res = solve_chain(np.arange(n, dtype=np.int64) * int(STEPS * H * 1e9), init, pose, imu, prior,
                      bias_factors=walk, gravity=(0, 0, -9.81), max_iterations=50, rel_tol=tol, scan_factors=scans,
                      drift_factors=drifts)
    t2 = time.perf_counter()
    return dict(build_s=t1 - t0, solve_s=t2 - t1, iterations=res.iterations, cost=res.cost,
                peak_mb=_peak_mb() - rss0, p=_rel_t(res.states.R, res.states.p))


def run_ours_scan(n: int, tol: float, seed: int = 0, motion: str = "robot"):
    return run_ours(n, tol, seed, scan=True, motion=motion)


def run_ours_drift(n: int, tol: float, seed: int = 0, motion: str = "robot"):
    return run_ours(n, tol, seed, scan=True, motion=motion, drift=True)


def _rel_t(R, p):
    """Per-edge relative translations (well determined, unlike a long chain's far end)."""
    return np.einsum("kji,kj->ki", R[:-1], p[1:] - p[:-1])


def run_gtsam(n: int, tol: float, seed: int = 0, motion: str = "robot"):
    import gtsam
    from gtsam.symbol_shorthand import B, V, X

    truth, pims, pre, Z, icp_cov, init = make_problem(n, seed, motion)
    rss0 = _reset_peak()
    t0 = time.perf_counter()
    graph = gtsam.NonlinearFactorGraph()
    pc = _prior_cov()
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(truth.poses()[0]), gtsam.noiseModel.Gaussian.Covariance(pc[:6, :6])))
    graph.add(gtsam.PriorFactorVector(V(0), truth.v[0], gtsam.noiseModel.Gaussian.Covariance(pc[6:, 6:])))
    graph.add(gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(),
                                            gtsam.noiseModel.Diagonal.Sigmas(BIAS_PRIOR[SWAP])))
    walk = gtsam.noiseModel.Diagonal.Sigmas(WALK[SWAP])
    Ti = init.poses()
    values = gtsam.Values()
    for k in range(n - 1):
        graph.add(gtsam.ImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(k), pims[k]))
        graph.add(gtsam.BetweenFactorPose3(X(k), X(k + 1), gtsam.Pose3(Z[k]),
                                           gtsam.noiseModel.Gaussian.Covariance(icp_cov[k])))
        graph.add(gtsam.BetweenFactorConstantBias(B(k), B(k + 1), gtsam.imuBias.ConstantBias(), walk))
    for k in range(n):
        values.insert(X(k), gtsam.Pose3(Ti[k]))
        values.insert(V(k), init.v[k])
        values.insert(B(k), gtsam.imuBias.ConstantBias())
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(50)
    lm.setRelativeErrorTol(tol)  # the same stopping rule as ours
    lm.setAbsoluteErrorTol(0.0)
    t1 = time.perf_counter()
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, lm)
    res = opt.optimize()
    t2 = time.perf_counter()
    p = np.array([res.atPose3(X(k)).rotation().matrix().T @ (res.atPose3(X(k + 1)).translation()
                  - res.atPose3(X(k)).translation()) for k in range(n - 1)])
    return dict(build_s=t1 - t0, solve_s=t2 - t1, iterations=opt.iterations(), cost=graph.error(res),
                peak_mb=_peak_mb() - rss0, p=p)


def preintegration_throughput(B=5000, K=20, repeats=3):
    import torch
    from kiss_imu.imu import preintegrate
    torch.set_num_threads(1)
    rng = np.random.default_rng(1)
    w, a = torch.tensor(rng.normal(size=(B, K, 3))), torch.tensor(rng.normal(size=(B, K, 3)))
    dt = torch.full((B, K), 0.005, dtype=torch.float64)
    mask = torch.ones(B, K, dtype=torch.bool)
    var = torch.full((B, K, 3), 1e-4, dtype=torch.float64)
    rows = []
    for name, kw in (("deltas", {}), ("deltas+cov", dict(gyro_var=var, acc_var=var))):
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            with torch.no_grad():
                preintegrate(w, a, dt, mask, **kw)
            best = min(best, time.perf_counter() - t0)
        rows.append((f"ours {name} (B={B}, K={K}, 1 thread)", B * K / best))
    import gtsam
    params = gtsam.PreintegrationParams.MakeSharedU(9.81)
    params.setGyroscopeCovariance(np.eye(3) * 1e-6)
    params.setAccelerometerCovariance(np.eye(3) * 1e-4)
    params.setIntegrationCovariance(np.eye(3) * 1e-12)
    wn, an = w.numpy()[:500], a.numpy()[:500]
    t0 = time.perf_counter()
    for b in range(500):
        pim = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias())
        for k in range(K):
            pim.integrateMeasurement(an[b, k], wn[b, k], 0.005)
    rows.append(("gtsam integrateMeasurement loop (deltas+cov, from Python)", 500 * K / (time.perf_counter() - t0)))
    return rows


def _child(fn, n, tol, seed, motion):
    return globals()[fn](n, tol, seed, motion=motion)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    ap.add_argument("--gtsam-max", type=int, default=10000,
                    help="largest chain gtsam is run on (its LM takes minutes beyond 10k bias-aware nodes)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0],
                    help="problem seeds (noise, initial values); each size runs once per seed")
    ap.add_argument("--motions", nargs="+", default=["robot", "tumble"], choices=["robot", "tumble"],
                    help="robot: a ground robot's chain (the target rows); tumble: the stress case")
    ap.add_argument("--rel-tol", type=float, default=None,
                    help="relative cost-decrease tolerance of both solvers (default: params' pgo.rel_tol default)")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT / "src"))
    from kiss_imu.config.pgo import PgoParams
    tol = PgoParams().rel_tol if args.rel_tol is None else args.rel_tol
    ctx = mp.get_context("spawn")
    results = []
    thr = preintegration_throughput()
    for motion, n, seed in ((m, n, seed) for m in args.motions for n in args.sizes for seed in args.seeds):
        row = {"motion": motion, "nodes": n, "seed": seed}
        for name in ("ours", "ours_scan", "ours_drift", "gtsam"):
            if name == "gtsam" and n > args.gtsam_max:
                row[name] = dict(build_s=np.nan, solve_s=np.nan, iterations=0, cost=np.nan, peak_mb=np.nan, p=None,
                                 skipped=True)
                continue
            with cf.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
                try:
                    row[name] = ex.submit(_child, f"run_{name}", n, tol, seed, motion).result()
                except cf.process.BrokenProcessPool:  # e.g. gtsam segfaulting on a 100k chain
                    row[name] = dict(build_s=np.nan, solve_s=np.nan, iterations=0, cost=np.nan,
                                     peak_mb=np.nan, p=None, crashed=True)
        ok = row["ours"]["p"] is not None and row["gtsam"]["p"] is not None
        row["agree_m"] = float(np.abs(row["ours"]["p"] - row["gtsam"]["p"]).max()) if ok else float("nan")
        results.append(row)
        print(f"{motion} n={n} seed {seed}: ours {row['ours']['solve_s']:.2f} s, with scan errors {row['ours_scan']['solve_s']:.2f} s, "
              f"and drift states {row['ours_drift']['solve_s']:.2f} s, gtsam {row['gtsam']['solve_s']:.2f} s", flush=True)
        write_report(results, thr, tol)  # after every size: a long 100k gtsam run leaves the rest on disk


def write_report(results, thr, tol):
    lines = ["# bench_pgo: pose-graph solver and preintegration", "",
             f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared), "
             f"Python {sys.version.split()[0]}. Command: `.venv/bin/python benchmarks/bench_pgo.py`.", "",
             "Chains of n nodes with bias states (15 per node): ICP between-pose, bias-aware IMU and bias "
             "random-walk factor per edge, priors on node 0, same graphs and "
             "initial values for both. Motion 'robot': a ground robot at ~1.5 m/s with a wandering heading, "
             "tilt under 1 deg (a 10k chain spans ~1.4 km), like the pipeline's graphs; the targets are read "
             "on these rows. 'tumble': the stress case, a body tumbling under a specific force of g along its "
             "z axis, which accelerates it to ~1 km/s (a 10k chain spans 10^5-10^6 m), so its drift modes form "
             "a flat, curved valley where both solvers creep. LM to convergence (relative cost decrease "
             f"tolerance {tol:g} for both, the pipeline's pgo.rel_tol; cap 50 iterations). The gap column compares per-edge relative translations (on the tumble "
             "chains the far end drifts along a nearly flat valley, where second-order differences "
             "between gtsam's IMU error and eq. 6 move the argmin). Times exclude problem "
             "generation; gtsam's 'build' is constructing its factor graph from Python. 'scan' columns: ours "
             "with scan errors as states (21 per node, pgo.icp_errors: scan), same factors plus a scan-error factor "
             "per node; 'drift' columns: besides them each edge's persistent translation error as a state (24 per "
             "node, pgo.icp_drift) tied by a Gauss-Markov factor per edge.", "",
             "| motion | nodes | seed | ours solve s | ours iters | ours ms/iter | ours peak MB | gtsam build s | gtsam LM s | "
             "gtsam iters | gtsam ms/iter | gtsam peak MB | LM time ratio gtsam/ours | max per-edge rel. translation gap m | "
             "scan solve s | scan iters | scan ms/iter | scan peak MB | drift solve s | drift iters | drift ms/iter | "
             "drift peak MB |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    csv = ["motion,nodes,seed,ours_build_s,ours_solve_s,ours_iterations,ours_peak_mb,gtsam_build_s,gtsam_lm_s,"
           "gtsam_iterations,gtsam_peak_mb,ratio_lm,max_position_gap_m,scan_solve_s,scan_iterations,scan_peak_mb,"
           "drift_solve_s,drift_iterations,drift_peak_mb"]
    for r in results:
        o, g, sc, dr = r["ours"], r["gtsam"], r["ours_scan"], r["ours_drift"]
        ratio = g["solve_s"] / o["solve_s"]
        lines.append(f"| {r['motion']} | {r['nodes']} | {r['seed']} | {o['solve_s']:.3f} | {o['iterations']} | "
                     f"{1e3 * o['solve_s'] / max(o['iterations'], 1):.1f} | {o['peak_mb']:.0f} | "
                     f"{g['build_s']:.2f} | {g['solve_s']:.3f} | {g['iterations']} | "
                     f"{1e3 * g['solve_s'] / max(g['iterations'], 1):.1f} | {g['peak_mb']:.0f} | "
                     f"{ratio:.2f} | {r['agree_m']:.1e} | {sc['solve_s']:.3f} | {sc['iterations']} | "
                     f"{1e3 * sc['solve_s'] / max(sc['iterations'], 1):.1f} | {sc['peak_mb']:.0f} | "
                     f"{dr['solve_s']:.3f} | {dr['iterations']} | {1e3 * dr['solve_s'] / max(dr['iterations'], 1):.1f} | "
                     f"{dr['peak_mb']:.0f} |")
        csv.append(f"{r['motion']},{r['nodes']},{r['seed']},{o['build_s']:.4f},{o['solve_s']:.4f},{o['iterations']},{o['peak_mb']:.1f},"
                   f"{g['build_s']:.4f},{g['solve_s']:.4f},{g['iterations']},{g['peak_mb']:.1f},{ratio:.3f},"
                   f"{r['agree_m']:.3e},{sc['solve_s']:.4f},{sc['iterations']},{sc['peak_mb']:.1f},"
                   f"{dr['solve_s']:.4f},{dr['iterations']},{dr['peak_mb']:.1f}")
    crashed = sorted({f"{r['nodes']} ({r['motion']}, seed {r['seed']}, {k})" for r in results
                      for k in ("ours", "ours_scan", "ours_drift", "gtsam") if r[k].get("crashed")})
    if crashed:
        lines += ["", f"nan = the solver's process died (segfault) at n = {', '.join(crashed)}."]
    skipped = [str(n) for n in sorted({r["nodes"] for r in results if r["gtsam"].get("skipped")})]
    if skipped:
        lines += ["", f"gtsam not run at n = {', '.join(skipped)} (--gtsam-max)."]
    lines += ["", "| preintegration | IMU samples/s |", "|---|---|"]
    for name, rate in thr:
        lines.append(f"| {name} | {rate:,.0f} |")
        csv.append(f"# {name},{rate:.0f}")
    text = "\n".join(lines) + "\n"
    print(text)
    out = ROOT / "reports"
    sys.path.insert(0, str(ROOT / "src"))
    from kiss_imu.io.artifacts import write_text
    write_text(text, out / "bench_pgo.md")
    write_text("\n".join(csv) + "\n", out / "bench_pgo.csv")




if __name__ == "__main__":
    main()
