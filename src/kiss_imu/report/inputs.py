"""Everything the report reads, loaded from explicit paths; a missing piece records why.

The report must build while other stages are unfinished, so each loader catches the
errors a missing or malformed artifact raises and keeps the message; the section that
needs the piece then says it cannot be drawn, and why.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kiss_imu.errors import KissImuError
from kiss_imu.eval.metrics import Trajectory
from kiss_imu.io.artifacts import read_frame_checked, read_json_checked
# bias columns of data/pgo/...parquet (per node) and of extract's bias_truth.parquet (per IMU sample)
from kiss_imu.io.bias_truth import BIAS_COLUMNS
from kiss_imu.io.tum import read_tum

log = logging.getLogger(__name__)

# What a loader may meet when a stage has not run or wrote something unexpected.
LOAD_ERRORS = (KissImuError, OSError, ValueError, KeyError, TypeError, json.JSONDecodeError)
POSE_COLUMNS = ["t_ns", "x", "y", "z", "qx", "qy", "qz", "qw"]


@dataclass
class SequenceInputs:
    key: str
    dataset: str
    role: str
    paper_name: str = ""
    metrics: dict[str, Any] | None = None
    gt: Trajectory | None = None
    trajectories: dict[str, Trajectory] = field(default_factory=dict)
    outage_trajectories: dict[str, Trajectory] = field(default_factory=dict)
    labels: pd.DataFrame | None = None
    pgo_biases: pd.DataFrame | None = None  # t_ns, bgx..baz per pgo node, sorted by t_ns
    bias_truth: pd.DataFrame | None = None  # t_ns, bgx..baz per IMU sample: the simulator's effective bias
    problems: dict[str, str] = field(default_factory=dict)

    @property
    def seen(self) -> bool:
        return self.role == "train"

    @property
    def role_mark(self) -> str:
        """How headings name the role: a training sequence is "seen", the others "unseen"."""
        return "seen" if self.seen else "unseen"


@dataclass
class DatasetInputs:
    name: str
    paper_name: str = ""
    bic: pd.DataFrame | None = None
    occupancy: pd.DataFrame | None = None
    motion: dict[str, Any] | None = None
    curves: dict[str, pd.DataFrame] = field(default_factory=dict)
    problems: dict[str, str] = field(default_factory=dict)


@dataclass
class RunInputs:
    commit: str
    params_text: str
    packages: dict[str, str]
    timings: list[dict[str, Any]]
    problems: dict[str, str] = field(default_factory=dict)


def _try(problems: dict[str, str], what: str, fn):
    try:
        return fn()
    except LOAD_ERRORS as exc:
        problems[what] = f"{type(exc).__name__}: {exc}"
        log.info("report: %s unavailable: %s", what, exc)
        return None


def read_poses(path: str | os.PathLike, name: str) -> Trajectory:
    """A pose table (t_ns, x, y, z, qx, qy, qz, qw) as a Trajectory."""
    df = read_frame_checked(path, POSE_COLUMNS, what=name)
    return Trajectory(df["t_ns"].to_numpy(np.int64), df[["x", "y", "z"]].to_numpy(np.float64),
                      df[["qx", "qy", "qz", "qw"]].to_numpy(np.float64), name)


def read_tum_trajectory(path: str | os.PathLike, name: str) -> Trajectory:
    if not Path(path).exists():
        raise FileNotFoundError(f"{name}: {path} does not exist")
    t, xyz, q = read_tum(path)
    return Trajectory(t, xyz, q, name)


def read_biases(path: str | os.PathLike, what: str) -> pd.DataFrame:
    """t_ns and the six bias columns of a table, sorted by time; an error names the file if one is missing."""
    df = read_frame_checked(path, BIAS_COLUMNS, what=what)
    return df.sort_values("t_ns", kind="stable").reset_index(drop=True)


def load_sequence(key: str, dataset: str, role: str, paper_name: str, eval_dir: Path, gt_path: Path | None,
                  labels_path: Path | None, variants: list[str], pgo_path: Path | None = None,
                  bias_truth_path: Path | None = None) -> SequenceInputs:
    """pgo_path: the pgo stage's node table (bias estimates); bias_truth_path: extract's copy of the
    simulator's effective biases (io/bias_truth.py), absent for real recordings (then the bias section
    says "no ground truth", and nothing is missing)."""
    s = SequenceInputs(key, dataset, role, paper_name)
    s.metrics = _try(s.problems, "metrics", lambda: read_json_checked(eval_dir / "metrics.json", ["variants"],
                                                                      what="evaluation metrics"))
    if gt_path is None:
        s.problems["ground truth"] = "the sequence has no ground truth configured"
    else:
        read = read_tum_trajectory if Path(gt_path).suffix == ".tum" else read_poses
        s.gt = _try(s.problems, "ground truth", lambda: read(gt_path, f"ground truth {gt_path}"))
    for v in variants:
        for folder, into in ((eval_dir, s.trajectories), (eval_dir / "outage", s.outage_trajectories)):
            path = folder / f"{v}.tum"
            if path.exists():
                traj = _try(s.problems, f"trajectory {path}", lambda p=path: read_tum_trajectory(p, f"{key}/{v}"))
                if traj is not None:
                    into[v] = traj
            elif folder == eval_dir:
                s.problems[f"trajectory {v}"] = f"{path} does not exist"
    if labels_path is not None:
        s.labels = _try(s.problems, "labels", lambda: read_frame_checked(
            labels_path, ["t_i_ns", "t_j_ns", "source", "valid", "x", "y", "z", "qx", "qy", "qz", "qw"],
            what="pseudo-labels", all_columns=True))
    if pgo_path is not None:
        s.pgo_biases = _try(s.problems, "pgo biases", lambda: read_biases(pgo_path, "pgo node biases"))
    if bias_truth_path is not None and Path(bias_truth_path).exists():
        s.bias_truth = _try(s.problems, "true biases", lambda: read_biases(bias_truth_path, "true biases"))
    return s


def _read_csv(path: Path, columns: list[str], what: str) -> pd.DataFrame:
    if not path.exists():
        raise FileNotFoundError(f"{what} {path} does not exist")
    df = pd.read_csv(path)
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise KeyError(f"{what} {path} lacks column(s) {missing}; it has {list(df.columns)}")
    return df


def load_dataset(name: str, paper_name: str, gmm_dir: Path, motion_path: Path,
                 model_dirs: dict[str, Path]) -> DatasetInputs:
    d = DatasetInputs(name, paper_name)
    d.bic = _try(d.problems, "BIC curve", lambda: _read_csv(gmm_dir / "bic.csv", ["k", "bic", "chosen"], "BIC table"))
    d.occupancy = _try(d.problems, "GMM occupancy", lambda: _read_csv(
        gmm_dir / "occupancy.csv", ["component", "raw_share", "balanced_share"], "GMM occupancy"))
    d.motion = _try(d.problems, "motion distances", lambda: read_json_checked(
        motion_path, ["sequences"], what="motion distances"))
    for variant, folder in model_dirs.items():
        df = _try(d.problems, f"training curves {variant}",
                  lambda f=folder: _read_csv(f / "curves.csv", ["epoch"], "training curves"))
        if df is not None:
            d.curves[variant] = df
    return d


def git_commit(root: Path) -> str:
    """HEAD's commit read from .git (no git process: works where git is absent)."""
    git = root / ".git"
    try:
        head = (git / "HEAD").read_text().strip()
        if head.startswith("ref: "):
            ref = head[5:]
            path = git / ref
            if path.exists():
                return path.read_text().strip()
            packed = git / "packed-refs"
            if packed.exists():
                for line in packed.read_text().splitlines():
                    if line.endswith(" " + ref):
                        return line.split()[0]
            return f"no commit yet on {ref}"
        return head
    except OSError as exc:
        return f"unknown ({exc})"


def package_versions(names: list[str]) -> dict[str, str]:
    out = {}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            out[n] = "not installed"
    return out


def load_timings(folder: Path) -> list[dict[str, Any]]:
    """Stage timings from reports/timings/*.json (written by stages/_stage.py), sorted by stage."""
    rows = []
    for path in sorted(Path(folder).glob("*.json")):
        data = read_json_checked(path, ["stage", "seconds"], what="stage timing")
        rows.append({"stage": str(data["stage"]), "seconds": float(data["seconds"])})
    return rows


def load_run(root: Path, params_path: Path, timings_dir: Path, packages: list[str]) -> RunInputs:
    problems: dict[str, str] = {}
    params_text = _try(problems, "params", lambda: Path(params_path).read_text()) or ""
    timings = _try(problems, "timings", lambda: load_timings(timings_dir)) or []
    return RunInputs(git_commit(root), params_text, package_versions(packages), timings, problems)
