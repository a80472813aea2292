"""Simulate one sequence: scene + trajectory + LiDAR sweeps + IMU, written as a recording.

`build` resolves a `simulation.sequences.<key>` entry into its parts (all randomness from
the sequence seed, in separate streams, and the unit's own seed); `write_sequence` writes
into a directory the caller made (the stage wraps it in an atomic directory):
`recording/` (ROS2) or `recording.bag` (ROS1), `gt.tum`, `truth.parquet`, `sim.json`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from kiss_imu.config.sim import ImuUnitParams, LidarParams, PlatformParams, SimSequence, SimulationParams
from kiss_imu.io.artifacts import write_json, write_table
from kiss_imu.io.tum import write_tum
from kiss_imu.sim import imu_model
from kiss_imu.sim.bag_writer import OUSTER_FIELDS, VELODYNE_FIELDS, BagWriter, ouster_points, velodyne_points
from kiss_imu.sim.lidar import SpinningLidar, Sweep
from kiss_imu.sim.scenes import Scene, build_scene
from kiss_imu.sim.terrain import Terrain
from kiss_imu.sim.trajectory import Motion, State, Trajectory

log = logging.getLogger(__name__)

# Independent random streams of one sequence (adding draws to one never shifts another).
_SCENE, _TRAJ, _LIDAR, _IMU, _TURN_ON = range(5)
_PATH_STEP_S = 0.2


def stream(seed: int, which: int) -> np.random.Generator:
    return np.random.default_rng([seed, which])


@dataclass
class SequenceModel:
    key: str
    seq: SimSequence
    platform: PlatformParams
    unit: ImuUnitParams
    lidar_params: LidarParams
    traj: Trajectory
    scene: Scene
    lidar: SpinningLidar
    errors: imu_model.UnitErrors


def build(sim: SimulationParams, key: str) -> SequenceModel:
    seq = sim.sequences[key]
    plat, unit, lp, sp = sim.platforms[seq.platform], sim.units[seq.unit], sim.lidars[seq.lidar], sim.scenes[seq.scene]
    scene_rng = stream(seq.seed, _SCENE)
    terrain = Terrain.random(scene_rng, sp.relief_m, sp.relief_wavelength_m, sp.roughness_m)
    traj = Trajectory(Motion.resolve(plat, seq.motion), seq.duration_s, seq.rest_s, terrain, stream(seq.seed, _TRAJ))
    t_path = np.arange(0.0, seq.duration_s + _PATH_STEP_S, _PATH_STEP_S)
    path = traj.path_xy(t_path)
    open_xy = None
    if seq.degenerate_s is not None:
        lo, hi = seq.degenerate_s
        open_xy = path[(t_path >= lo) & (t_path <= hi)]
    scene = build_scene(sp, terrain, path, open_xy, scene_rng)
    errors = imu_model.realise_unit(unit, stream(seq.seed, _TURN_ON))
    return SequenceModel(key, seq, plat, unit, lp, traj, scene, SpinningLidar(lp, plat.T_imu_lidar), errors)


def sweeps(m: SequenceModel) -> Iterator[Sweep]:
    """The sequence's LiDAR sweeps in recording order, exactly as write_sequence records them."""
    rng = stream(m.seq.seed, _LIDAR)
    for k in range(m.lidar.n_sweeps(m.seq.duration_s)):
        yield m.lidar.sweep(k, m.traj, m.scene, rng)


def imu_times_ns(unit: ImuUnitParams, duration_s: float) -> np.ndarray:
    """Sample times in ns from the recording start (integer arithmetic: no drift)."""
    n = int(np.floor(duration_s * unit.rate_hz)) + 1
    return (np.arange(n, dtype=np.int64) * 1_000_000_000 / unit.rate_hz).round().astype(np.int64)


@dataclass(frozen=True)
class ImuData:
    t_ns: np.ndarray  # from the recording start
    state: State
    out: imu_model.ImuOutput


def simulate_imu(m: SequenceModel) -> ImuData:
    t_ns = imu_times_ns(m.unit, m.seq.duration_s)
    st = m.traj.state(t_ns / 1e9)
    if m.seq.imu_errors:
        scale = m.seq.motion.gait_scale if m.platform.kind == "quadruped" else 1.0
        vib = imu_model.Vibration(m.platform.vibration_hz, m.platform.vibration_acc * scale,
                                  m.platform.vibration_gyro * scale)
        out = imu_model.measure(m.unit, m.errors, st.t, st.omega, st.f, st.envelope, vib, stream(m.seq.seed, _IMU))
    else:
        out = imu_model.ideal(m.unit, st.omega, st.f)
    return ImuData(t_ns, st, out)


def motion_labels(m: SequenceModel, st: State) -> np.ndarray:
    moving = "trot" if m.platform.kind == "quadruped" else "straight"
    turning = "trot_turn" if m.platform.kind == "quadruped" else "turn"
    return np.where(st.envelope <= 0.0, "static", np.where(st.turning, turning, moving))


def truth_table(m: SequenceModel, imu: ImuData) -> pa.Table:
    st, out = imu.state, imu.out
    q = st.rot.as_quat()
    cols = {"t_ns": imu.t_ns + m.seq.start_time_ns}
    for i, a in enumerate("xyz"):
        cols[a] = st.p[:, i]
    for i, a in enumerate(["qx", "qy", "qz", "qw"]):
        cols[a] = q[:, i]
    for name, arr in (("v", st.v), ("w", st.omega), ("f", st.f), ("bg", out.gyro_bias), ("ba", out.accel_bias)):
        for i, a in enumerate("xyz"):
            cols[name + a] = arr[:, i]
    cols["motion"] = motion_labels(m, st)
    cols["degenerate"] = m.scene.degenerate(st.p[:, :2])
    return pa.table(cols)


def write_sequence(sim: SimulationParams, key: str, out_dir: Path, progress=None) -> dict:
    """Simulate `key` and write its recording and truth into the existing directory `out_dir`."""
    m = build(sim, key)
    seq, lp, unit = m.seq, m.lidar_params, m.unit
    imu = simulate_imu(m)
    t0 = seq.start_time_ns
    bag = out_dir / ("recording.bag" if seq.format == "ros1" else "recording")
    dt = 1.0 / unit.rate_hz
    gyro_var = unit.gyro_noise_density**2 / dt
    accel_var = unit.accel_noise_density**2 / dt
    n_sweeps = m.lidar.n_sweeps(seq.duration_s)
    n_points = 0
    i_imu = 0
    with BagWriter(bag, seq.format, seq.compress) as w:
        w.tf_static(t0, unit.frame_id, lp.frame_id, m.platform.T_imu_lidar)
        for k, sw in enumerate(sweeps(m)):
            if lp.layout == "velodyne":
                stamp, pts = velodyne_points(sw, lp.point_step)
                fields, organised = VELODYNE_FIELDS, False
            else:
                stamp, pts = ouster_points(sw)
                fields, organised = OUSTER_FIELDS, True
            while i_imu < len(imu.t_ns) and imu.t_ns[i_imu] <= stamp:
                w.imu(unit.topic, unit.frame_id, int(t0 + imu.t_ns[i_imu]), imu.out.gyro[i_imu],
                      imu.out.accel[i_imu], gyro_var, accel_var)
                i_imu += 1
            w.cloud(lp.topic, lp.frame_id, int(t0 + stamp), pts, fields, organised)
            n_points += int(sw.hit.sum())
            if progress is not None:
                progress(k + 1, n_sweeps)
        for j in range(i_imu, len(imu.t_ns)):
            w.imu(unit.topic, unit.frame_id, int(t0 + imu.t_ns[j]), imu.out.gyro[j], imu.out.accel[j],
                  gyro_var, accel_var)
    truth = truth_table(m, imu)
    write_table(truth, out_dir / "truth.parquet")
    write_tum(out_dir / "gt.tum", truth["t_ns"].to_numpy(), imu.state.p, imu.state.rot.as_quat())
    if imu.out.accel_saturated or imu.out.gyro_saturated:
        log.warning("%s: %d accel and %d gyro samples saturated", key, imu.out.accel_saturated,
                    imu.out.gyro_saturated)
    degenerate = truth["degenerate"].to_numpy()
    meta = {
        "sequence": key, "seed": seq.seed, "unit_seed": unit.seed, "format": seq.format,
        "bag": bag.name, "start_time_ns": t0, "duration_s": seq.duration_s,
        "scene": {"name": seq.scene, "kind": sim.scenes[seq.scene].kind, "triangles": m.scene.n_triangles,
                  "extent_lo": m.scene.lo, "extent_hi": m.scene.hi,
                  "degenerate_fraction": float(degenerate.mean())},
        "platform": {"name": seq.platform, **m.platform.model_dump(mode="json")},
        "motion": {"turn_t0_s": m.traj.turn_t0, "turn_duration_s": m.traj.turn_dur, "turn_angle_rad": m.traj.turn_ang,
                   **seq.motion.model_dump(mode="json")},
        "unit": {"name": seq.unit, **unit.model_dump(mode="json")},
        "imu_errors_enabled": seq.imu_errors,
        "imu_errors": m.errors.as_dict(),
        "gyro_T": m.errors.gyro_T, "accel_T": m.errors.accel_T,
        "lidar": {"name": seq.lidar, **lp.model_dump(mode="json"), "elevation_rad": m.lidar.elevation},
        "T_imu_lidar": m.platform.T_imu_lidar,
        "counts": {"sweeps": n_sweeps, "points": n_points, "imu": len(imu.t_ns),
                   "accel_saturated": imu.out.accel_saturated, "gyro_saturated": imu.out.gyro_saturated},
    }
    write_json(meta, out_dir / "sim.json")
    log.info("%s: %d sweeps, %d points, %d IMU samples, %.0f%% degenerate", key, n_sweeps, n_points,
             len(imu.t_ns), 100 * degenerate.mean())
    return meta
