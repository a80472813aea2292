"""Benchmark of the icp stage, side by side with KISS-ICP's own `kiss_icp_pipeline`, plus accuracy.

    python benchmarks/bench_icp.py                  # speed: simulate one bag, time both, overlap evals/s
    python benchmarks/bench_icp.py --accuracy       # accuracy of data/icp/** and data/refine/icp/** vs truth
    python benchmarks/bench_icp.py --sim-accuracy   # accuracy of both backends on simulator sequences
    python benchmarks/bench_icp.py --deskew [KEY..] # deskew modes side by side on data/extract/** + floor

Speed: one simulated VLP-16-class sequence (conf/dataset/<preset>.yaml, default tiny/wheeled_train)
is written as a ROS1 bag and extracted; then, in one run, on the same machine, each as its own
process: our icp stage's work (ScanReader over the extracted scans + run_odometry with the stage's
default imu deskew, edges with overlap and degeneracy; by default in one forked worker process beside the registration, and
in-process) and `kiss_icp_pipeline BAG --topic T` (which also decodes the bag), with 1
registration thread and with 2 / automatic threads. Writes reports/bench_icp.md/.csv.

Accuracy: for every sequence of params.yaml with an icp (and refine) artifact and ground truth
(data/extract/.../gt.parquet), per-edge translation/rotation errors (kiss_imu.lidar.edge_errors)
split into feature-rich / degenerate (simulator truth.parquet's `degenerate`) / static edges.
Writes reports/icp_accuracy.md/.csv/.json.

Deskew: for every simulated sequence of params.yaml with extracted scans (after `dvc repro` or
`dvc repro extract`), the same sweeps registered the same way (KISS-ICP, the stage's params
otherwise) with each deskew: `none`, `constant_velocity`, `imu` (the icp stage's default), `imu`
followed by the refinement pass (the pgo graph solved on the imu edges, then every sweep deskewed
with it: what the refine stage does), and the floor: every point moved with the simulator's true
motion (benchmark only; no stage reads it). Per mode: per-pair translation (median, p95) and
rotation (median) errors against the simulator's truth, the share of the constant-velocity ->
floor gap each closes, and wall time per scan (deskew + registration + edge extras in the
stage's worker). Writes reports/bench_icp_deskew.md/.csv.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))
REPORTS = ROOT / "reports"


def _table(rows: list[dict], name: str, title: str) -> None:
    from kiss_imu.io.artifacts import write_text
    df = pd.DataFrame(rows)
    md = f"# {title}\n\n" + df.to_markdown(index=False, floatfmt=".4g") + "\n"
    print(md)
    write_text(md, REPORTS / f"{name}.md")
    write_text(df.to_csv(index=False), REPORTS / f"{name}.csv")


def _worker(extract_dir: str, threads: int, workers: int) -> None:
    """Our stage's work on an extracted sequence, in a fresh process (timed by the parent).

    `workers` 1 = the stage's default (overlap + degeneracy in one forked worker process), 0 = in-process.
    """
    from kiss_imu.config.icp import IcpParams, OverlapParams
    from kiss_imu.io.scans import ScanReader, read_extrinsic, read_imu
    from kiss_imu.lidar.imu_deskew import first_pass_deskewer
    from kiss_imu.lidar.odometry import run_odometry

    reader = ScanReader(extract_dir)
    icp, T_il, t_end = IcpParams(num_threads=threads), read_extrinsic(extract_dir), reader.index["t_end_ns"].to_numpy()
    deskewer = first_pass_deskewer(icp, read_imu(extract_dir), reader.index["t_start_ns"].to_numpy(), t_end, T_il)
    res = run_odometry(iter(reader), t_end, T_il, icp, OverlapParams(), workers=workers, deskewer=deskewer)
    print(json.dumps({"edges": res.edges.num_rows, "failed": res.summary()["failed"]}))


def _timed(cmd: list[str], cwd: Path) -> float:
    env = {k: v for k, v in os.environ.items() if not k.lower().startswith("kiss_icp_")}
    start = time.perf_counter()
    subprocess.run(cmd, cwd=cwd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def speed(preset: str, key: str, n_overlap: int) -> None:
    with tempfile.TemporaryDirectory(prefix="bench_icp.") as tmp:  # the bag and extracted scans: ~100 MB
        _speed(Path(tmp), preset, key, n_overlap)


def _speed(work: Path, preset: str, key: str, n_overlap: int) -> None:
    from kiss_imu.config.compose import compose_params
    from kiss_imu.config.params import validate_params
    from kiss_imu.io.extract import extract_sequence
    from kiss_imu.io.scans import ScanReader
    from kiss_imu.lidar.overlap import overlap, prepare
    from kiss_imu.sim.simulate import write_sequence

    params = validate_params(compose_params(ROOT / "conf", [f"dataset={preset}"]), source=f"dataset={preset}")
    seq = params.sequences[key]
    raw = work / "raw"
    raw.mkdir()
    sim = params.simulation.model_copy(update={"sequences": {key: params.simulation.sequences[key]
                                                             .model_copy(update={"format": "ros1"})}})
    meta = write_sequence(sim, key, raw)
    bag = raw / meta["bag"]
    seq = seq.model_copy(update={"root": str(raw), "bag": bag.name})
    extract_sequence(bag, seq, work / "extract", root=raw, key=key)
    n = ScanReader(work / "extract").n
    lp = sim.lidars[sim.sequences[key].lidar]
    rate = lp.rate_hz
    cfg1 = work / "kiss_1thread.yaml"
    cfg1.write_text("registration:\n  max_num_threads: 1\n")
    me = [sys.executable, str(Path(__file__).resolve()), "--worker", str(work / "extract")]
    kiss = ["kiss_icp_pipeline", str(bag), "--topic", seq.lidar.topic]
    if not (Path(sys.executable).parent / "kiss_icp_pipeline").exists():
        raise SystemExit("kiss_icp_pipeline not found next to this Python")
    kiss[0] = str(Path(sys.executable).parent / "kiss_icp_pipeline")
    k1, kauto = ("kiss_icp_pipeline", "1 thread"), ("kiss_icp_pipeline", "auto (2 cores)")
    # (what, threads/processes, command, the kiss_icp_pipeline run it is compared with)
    runs = [(("icp stage (ours, stage default)", "1 registration thread + 1 extras process"),
             me + ["--threads", "1", "--workers", "1"], k1),
            (k1, kiss + ["--config", str(cfg1)], k1),
            (("icp stage (ours, in-process)", "1 thread"), me + ["--threads", "1", "--workers", "0"], k1),
            (("icp stage (ours)", "2 registration threads + 1 extras process"),
             me + ["--threads", "2", "--workers", "1"], kauto),
            (kauto, kiss, kauto)]
    walls: dict = {}
    load0 = os.getloadavg()[0]
    for _ in range(3):  # interleaved repeats, best of three: the machine is shared
        for run, cmd, _peer in runs:
            walls[run] = min(walls.get(run, np.inf), _timed(cmd, work))
    rows = []
    for run, _cmd, peer in runs:
        wall = walls[run]
        rows.append({"what": run[0], "threads": run[1], "scans": n, "wall_s": wall, "scans_per_s": n / wall,
                     "x_real_time": n / wall / rate, "vs": f"{peer[0]} {peer[1]}",
                     "wall_vs_kiss_icp_pipeline": wall / walls[peer]})
    # Overlap evaluations per second: consecutive pairs, KD-trees prepared once, 0.3 m perturbations.
    from kiss_imu.config.icp import OverlapParams
    ov = OverlapParams()
    reader = ScanReader(work / "extract")
    t0 = time.perf_counter()
    prepared = [prepare(reader.scan(i)[0], ov.voxel_size, ov.max_range) for i in range(min(n, 41))]
    t_prep = (time.perf_counter() - t0) / len(prepared)
    rng = np.random.default_rng(0)
    T = np.tile(np.eye(4), (n_overlap, 1, 1))
    T[:, :3, 3] = rng.normal(scale=0.3, size=(n_overlap, 3))
    t0 = time.perf_counter()
    for k in range(n_overlap):
        j = k % (len(prepared) - 1)
        overlap(prepared[j], prepared[j + 1], T[k], ov.distance)
    per = (time.perf_counter() - t0) / n_overlap
    rows.append({"what": f"overlap eval (voxel {ov.voxel_size} m, {prepared[0].n} pts)", "threads": "1",
                 "scans": n_overlap, "wall_s": per * n_overlap, "scans_per_s": 1.0 / per,
                 "x_real_time": float("nan"), "vs": "", "wall_vs_kiss_icp_pipeline": float("nan")})
    rows.append({"what": "overlap prepare (voxelise + KD-tree)", "threads": "1", "scans": len(prepared),
                 "wall_s": t_prep * len(prepared), "scans_per_s": 1.0 / t_prep,
                 "x_real_time": float("nan"), "vs": "", "wall_vs_kiss_icp_pipeline": float("nan")})
    title = (f"icp stage vs kiss_icp_pipeline: {preset}/{key}, {lp.beams} beams x {lp.columns} columns "
             f"at {rate:g} Hz, {os.cpu_count()} cores, load average {load0:.1f} -> {os.getloadavg()[0]:.1f} "
             "(scans_per_s for overlap rows = evaluations/s)")
    _table(rows, "bench_icp", title)


def accuracy() -> None:
    import layout
    from kiss_imu.config import load_params
    from kiss_imu.io.artifacts import read_frame_checked, write_json
    from kiss_imu.lidar.accuracy import POSE, edge_errors, summarise

    params = load_params(ROOT / "params.yaml")
    rows, out = [], {}
    for key, (stage, icp_path) in ((k, p) for k in params.sequences
                                   for p in (("icp", layout.icp_path(params, k)),
                                             ("refine", layout.refined_icp_path(params, k)))):
        gt_path = layout.extract_dir(params, key) / "gt.parquet"
        if not icp_path.exists() or not gt_path.exists():
            continue
        edges = read_frame_checked(icp_path, ["edge", "t_i_ns", "t_j_ns", *POSE, "ok", "degeneracy"])
        gt = read_frame_checked(gt_path, ["t_ns", *POSE])
        err = edge_errors(edges, gt)
        truth = layout.raw_dir(key) / "truth.parquet"
        degenerate = np.zeros(len(err), bool)
        if truth.exists():
            tr = read_frame_checked(truth, ["t_ns", "degenerate"])
            cum = np.r_[0, np.cumsum(tr["degenerate"].to_numpy())]
            lo = np.searchsorted(tr["t_ns"].to_numpy(), err["t_i_ns"].to_numpy(), "left")
            hi = np.searchsorted(tr["t_ns"].to_numpy(), err["t_j_ns"].to_numpy(), "right")
            degenerate = cum[hi] - cum[lo] > 0
        static = err["gt_trans_m"].to_numpy() < 0.01
        for name, mask in (("feature_rich", ~degenerate & ~static), ("degenerate", degenerate & ~static),
                           ("static", static), ("all", np.ones(len(err), bool))):
            s = summarise(err[mask])
            s["degeneracy_median"] = float(np.median(edges["degeneracy"][mask])) if mask.any() else None
            out.setdefault(f"{key} {stage}", {})[name] = s
            if s["n"]:
                rows.append({"sequence": key, "stage": stage, "edges": name, "n": s["n"],
                             "trans_median_cm": 100 * s["trans_median_m"], "trans_p95_cm": 100 * s["trans_p95_m"],
                             "rot_median_deg": np.rad2deg(s["rot_median_rad"]),
                             "rot_p95_deg": np.rad2deg(s["rot_p95_rad"]),
                             "degeneracy_median": s["degeneracy_median"]})
    if not rows:
        raise SystemExit("no sequence has both data/icp/... and a gt.parquet: run `dvc repro` first")
    write_json(out, REPORTS / "icp_accuracy.json")
    _table(rows, "icp_accuracy", f"ICP edge errors per 0.1 s pair vs ground truth (backend {params.icp.backend})")


def _sim_scans(params, key: str):
    """Sweeps of a simulator sequence straight from kiss_imu.sim (no bag), with truth at the scan ends.

    `key` may be `KEY@SCENE`: sequence KEY driven through scene SCENE instead of its own.
    """
    from kiss_imu.lidar.transforms import matrix_to_pose, pose_to_matrix
    from kiss_imu.sim.simulate import build, sweeps

    key, _, scene = key.partition("@")
    sim = params.simulation
    if scene:
        seqs = {key: sim.sequences[key].model_copy(update={"scene": scene})}
        sim = sim.model_copy(update={"sequences": seqs})
    m = build(sim, key)
    scans, t_end = [], []
    for k, sw in enumerate(sweeps(m)):  # the sweeps the bag holds
        t_pt = np.broadcast_to(sw.column_ns[None, :], sw.hit.shape)[sw.hit]
        scans.append((k, sw.xyz[sw.hit], (t_pt - t_pt.min()) * 1e-9))
        t_end.append(int(t_pt.max()))
    t_end = np.asarray(t_end, dtype=np.int64)
    st = m.traj.state(t_end / 1e9)
    T = np.tile(np.eye(4), (len(t_end), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = st.rot.as_matrix(), st.p
    gt = pd.DataFrame(matrix_to_pose(T), columns=["x", "y", "z", "qx", "qy", "qz", "qw"])
    gt.insert(0, "t_ns", t_end)
    return scans, t_end, gt, pose_to_matrix(np.asarray(m.platform.T_imu_lidar)), m.scene.degenerate(st.p[:, :2])


def sim_accuracy(preset: str, keys: list[str]) -> None:
    """Both backends on simulator sequences in-process; errors split by the simulator's degenerate flag."""
    from kiss_imu.config.compose import compose_params
    from kiss_imu.config.icp import IcpParams, OverlapParams
    from kiss_imu.config.params import validate_params
    from kiss_imu.lidar.accuracy import edge_errors, summarise
    from kiss_imu.lidar.odometry import run_odometry

    params = validate_params(compose_params(ROOT / "conf", [f"dataset={preset}"]), source=f"dataset={preset}")
    rows = []
    for key in keys:
        scans, t_end, gt, T_il, deg = _sim_scans(params, key)
        for icp in (IcpParams(), IcpParams(backend="small_gicp"), IcpParams(backend="small_gicp", gicp_type="VGICP")):
            res = run_odometry(iter(scans), t_end, T_il, icp, OverlapParams(), source=key)
            edges = res.edges.to_pandas()
            err = edge_errors(edges, gt)
            d_edge = deg[1:] | deg[:-1]
            static = err["gt_trans_m"].to_numpy() < 0.01
            for name, mask in (("feature_rich", ~d_edge & ~static), ("degenerate", d_edge & ~static),
                               ("static", static)):
                s = summarise(err[mask])
                if s["n"]:
                    rows.append({"sequence": key, "backend": icp.backend + ("" if icp.backend == "kiss_icp" else
                                                                            f" {icp.gicp_type}"),
                                 "edges": name, "n": s["n"], "flagged": int((~edges["ok"][mask]).sum()),
                                 "trans_median_cm": 100 * s["trans_median_m"], "trans_p95_cm": 100 * s["trans_p95_m"],
                                 "rot_median_deg": np.rad2deg(s["rot_median_rad"]),
                                 "rot_p95_deg": np.rad2deg(s["rot_p95_rad"]),
                                 "degeneracy_median": float(np.median(edges["degeneracy"][mask])),
                                 "overlap_median": float(np.median(edges["overlap"][mask]))})
    _table(rows, "icp_accuracy_sim", f"ICP edge errors per 0.1 s pair on simulator sequences ({preset} preset)")


class _TruthDeskew:
    """The floor: each point moved with the simulator's true motion to its sweep's last point
    (a SweepMotion with a knot at every point time, so apply() is exact there)."""

    def __init__(self, traj, t0_ns: int, t_start_ns, t_end_ns, T_imu_lidar):
        self.traj, self.t0 = traj, t0_ns
        self.t_start, self.t_end, self.T = np.asarray(t_start_ns), np.asarray(t_end_ns), T_imu_lidar

    def observe(self, i, T_imu) -> None:
        pass

    def __call__(self, i, xyz, dt_s, T_prev):
        from kiss_imu.lidar.deskew import SweepMotion

        t_pt = self.t_start[i] + np.round(dt_s * 1e9).astype(np.int64)
        u = np.unique(t_pt)
        st = self.traj.state((np.append(u, self.t_end[i]) - self.t0) / 1e9)  # simulator time: s from the start
        R, p = st.rot.as_matrix(), st.p
        still = np.zeros((len(u), 3))
        motion = SweepMotion(tau=(u - self.t_end[i]) * 1e-9, R=np.einsum("ji,njk->nik", R[-1], R[:-1]),
                             p=(p[:-1] - p[-1]) @ R[-1], w=still, u=still)
        return motion.apply(xyz, (t_pt - self.t_end[i]) * 1e-9, self.T)


def deskew_modes(keys: list[str]) -> None:
    import layout
    from kiss_imu.config import load_params
    from kiss_imu.graph.sequence import run_pgo
    from kiss_imu.information import ImuNoise
    from kiss_imu.io.artifacts import read_frame_checked
    from kiss_imu.io.scans import ScanReader, read_extrinsic, read_imu
    from kiss_imu.lidar.accuracy import POSE, edge_errors, summarise
    from kiss_imu.lidar.imu_deskew import FALLBACK_REPAIR, TrajectoryDeskew, first_pass_deskewer
    from kiss_imu.lidar.odometry import run_odometry
    from kiss_imu.sim.simulate import build

    params = load_params(ROOT / "params.yaml")
    keys = keys or [k for k in params.sequences if k in params.simulation.sequences]
    rows = []
    for key in keys:
        d = layout.extract_dir(params, key)
        if not (d / "scans.parquet").exists():
            raise SystemExit(f"{d}: no extracted scans; run `dvc repro extract@{key}` first")
        reader, T_il, imu = ScanReader(d), read_extrinsic(d), read_imu(d)
        gt = read_frame_checked(d / "gt.parquet", ["t_ns", *POSE])
        ts, te = reader.index["t_start_ns"].to_numpy(), reader.index["t_end_ns"].to_numpy()
        icp = params.icp.model_copy(update={"deskew": "imu"})
        truth = _TruthDeskew(build(params.simulation, key).traj, int(imu["t_ns"].iloc[0]), ts, te, T_il)
        res: dict = {}

        def run(mode, deskew, deskewer):
            start = time.perf_counter()
            out = run_odometry(iter(reader), te, T_il, icp.model_copy(update={"deskew": deskew}), params.overlap,
                               source=key, deskewer=deskewer)
            wall = time.perf_counter() - start
            res[mode] = (summarise(edge_errors(out.edges.to_pandas(), gt)), wall / reader.n,
                         out.repairs.get(FALLBACK_REPAIR, 0))
            return out

        run("none", "none", None)
        run("constant_velocity", "constant_velocity", None)
        first = run("imu", "imu", first_pass_deskewer(icp, imu, ts, te, T_il))
        ds = params.datasets[params.sequences[key].dataset]
        nodes = run_pgo(imu, first.edges.to_pandas(), params.pgo, ImuNoise.from_params(ds.imu_noise), source=key).nodes
        run("imu + refine", "imu", TrajectoryDeskew(imu, nodes, ts, te, T_il, icp.imu_max_gap,
                                                    gravity=params.pgo.gravity))
        run("floor (true motion)", "imu", truth)
        cv, fl = res["constant_velocity"][0], res["floor (true motion)"][0]
        for mode, (s_, per_scan, fallbacks) in res.items():
            def closed(m):
                gap = cv[m] - fl[m]
                return 100.0 * (cv[m] - s_[m]) / gap if gap > 0 else float("nan")
            rows.append({"sequence": key, "deskew": mode, "pairs": s_["n"],
                         "trans_median_cm": 100 * s_["trans_median_m"], "trans_p95_cm": 100 * s_["trans_p95_m"],
                         "rot_median_deg": np.rad2deg(s_["rot_median_rad"]),
                         "trans_gap_closed_pct": closed("trans_median_m"), "rot_gap_closed_pct": closed("rot_median_rad"),
                         "ms_per_scan": 1e3 * per_scan, "cv_fallbacks": fallbacks})
        print(pd.DataFrame([r for r in rows if r["sequence"] == key]).to_string(index=False), flush=True)
    _table(rows, "bench_icp_deskew", "Deskew modes per sequence: per-pair errors vs the simulator's truth "
                                     "(gap closed: share of constant_velocity -> floor), KISS-ICP, "
                                     f"{os.cpu_count()} cores")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--accuracy", action="store_true", help="errors of data/icp/** against ground truth")
    ap.add_argument("--sim-accuracy", nargs="*", metavar="KEY",
                    help="errors of both backends on simulator sequences of --preset (in-process, no bag); "
                         "KEY@SCENE drives KEY through another scene")
    ap.add_argument("--deskew", nargs="*", metavar="KEY",
                    help="deskew modes side by side on the extracted sequences of params.yaml (default: all "
                         "simulated ones), with the true-motion floor")
    ap.add_argument("--preset", default="tiny", help="conf/dataset preset holding the benchmark sequence")
    ap.add_argument("--sequence", default="wheeled_train", help="simulation sequence key (VLP-16 class)")
    ap.add_argument("--overlap-evals", type=int, default=300)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--threads", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--workers", type=int, default=1, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        _worker(a.worker, a.threads, a.workers)
    elif a.accuracy:
        accuracy()
    elif a.deskew is not None:
        deskew_modes(a.deskew)
    elif a.sim_accuracy is not None:
        sim_accuracy(a.preset, a.sim_accuracy or ["wheeled_train", "wheeled_train@open", "wheeled_open",
                                                  "quadruped_train"])
    else:
        speed(a.preset, a.sequence, a.overlap_evals)


if __name__ == "__main__":
    main()
