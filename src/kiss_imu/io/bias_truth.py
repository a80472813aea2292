"""The simulator's true IMU biases, as a bias state sees them: extract copies them next to the recording's
other ground truth, so the report reads a declared stage output and not the simulator's directory.

The simulator writes truth.parquet (per IMU sample) and sim.json (the unit's error model) next to the
recording; a real recording has neither, and then nothing is written.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import pandas as pd

from kiss_imu.errors import InputError
from kiss_imu.io.artifacts import read_frame_checked, read_json_checked, write_table

log = logging.getLogger(__name__)

__all__ = ["ACCEL_BIAS_COLUMNS", "BIAS_COLUMNS", "BIAS_TRUTH_FILE", "GYRO_BIAS_COLUMNS", "read_effective_biases",
           "write_bias_truth"]

GYRO_BIAS_COLUMNS = ["bgx", "bgy", "bgz"]  # rad/s
ACCEL_BIAS_COLUMNS = ["bax", "bay", "baz"]  # m/s^2
BIAS_COLUMNS = ["t_ns"] + GYRO_BIAS_COLUMNS + ACCEL_BIAS_COLUMNS
TRUE_SPECIFIC_FORCE = ["fx", "fy", "fz"]  # truth.parquet: the true specific force (IMU frame)
SIM_TRUTH, SIM_RECORD = "truth.parquet", "sim.json"  # what the simulator writes beside the recording
BIAS_TRUTH_FILE = "bias_truth.parquet"  # in the extract directory: t_ns and the six effective biases


def read_effective_biases(truth_path: str | os.PathLike, sim_path: str | os.PathLike) -> pd.DataFrame:
    """The simulator's true biases as a bias state sees them: t_ns and BIAS_COLUMNS, sorted by time.

    The unit measures w_m = T_g w + G f + b_g and f_m = T_a f + b_a (sim/imu_model.py). At rest, in
    the recording's mean attitude, it reads G f + b_g and (T_a - I) f + b_a: the g-sensitivity and
    the accelerometer's scale and misalignment acting on gravity are an offset no estimator can tell
    from the additive bias while the platform keeps its attitude (on the check preset's quadruped
    the gyro's g-sensitivity alone is 3.8 mrad/s about y). So the reference is b(t) plus those terms
    at the recording's mean true specific force. The gyro's scale acting on the rate is left out:
    it is zero at rest and comes and goes with the turns, not a bias. sim.json records T_a and G;
    with the error model off they are I and 0 and this is the additive bias."""
    truth = read_frame_checked(truth_path, BIAS_COLUMNS + TRUE_SPECIFIC_FORCE, what="simulated truth")
    sim = read_json_checked(sim_path, ["accel_T", "imu_errors", "imu_errors_enabled"], what="simulation record")
    try:
        Ta = np.asarray(sim["accel_T"], np.float64)
        G = np.asarray(sim["imu_errors"]["g_sensitivity"], np.float64)
        if not (Ta.shape == G.shape == (3, 3)):
            raise ValueError(f"shapes {Ta.shape}, {G.shape}")
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"simulation record {sim_path}: expected 3x3 accel_T and imu_errors.g_sensitivity "
                         f"({exc})") from exc
    if not sim["imu_errors_enabled"]:
        Ta, G = np.eye(3), np.zeros((3, 3))
    f = truth[TRUE_SPECIFIC_FORCE].to_numpy(np.float64).mean(0)
    out = truth[BIAS_COLUMNS].copy()
    out[GYRO_BIAS_COLUMNS] += G @ f
    out[ACCEL_BIAS_COLUMNS] += (Ta - np.eye(3)) @ f
    return out.sort_values("t_ns", kind="stable").reset_index(drop=True)


def write_bias_truth(root: str | os.PathLike, out_dir: str | os.PathLike) -> int:
    """Write out_dir/BIAS_TRUTH_FILE from the simulator's files in `root`; returns its rows (0: none).

    Both files or neither: one without the other is a broken simulator directory, not a real
    recording, and fails naming the one that is missing."""
    root, out_dir = Path(root), Path(out_dir)
    if root.is_file():  # a sequence root may name the bag itself
        root = root.parent
    have = {name: (root / name).is_file() for name in (SIM_TRUTH, SIM_RECORD)}
    if not any(have.values()):
        return 0
    if not all(have.values()):
        missing = [n for n, ok in have.items() if not ok]
        raise InputError(f"sequence root {root}: has {[n for n, ok in have.items() if ok]} but not {missing}; "
                         f"the simulator writes both (true biases need the unit's error model)")
    df = read_effective_biases(root / SIM_TRUTH, root / SIM_RECORD)
    write_table(df, out_dir / BIAS_TRUTH_FILE)
    log.info("%s: the simulator's true biases, %d samples -> %s", root, len(df), BIAS_TRUTH_FILE)
    return len(df)
