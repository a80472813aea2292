"""Where each stage's artifacts live. The only file that knows the data/ layout.

dvc.yaml spells the same paths with `${item.dataset}/${item.role}/${key}`;
tests/test_layout.py checks the two agree for every stage.
"""

from __future__ import annotations

from pathlib import Path

from kiss_imu.config import Params

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "data"
MODELS = ROOT / "models"
REPORTS = ROOT / "reports"


def _group(params: Params, seq: str) -> Path:
    s = params.sequences[seq]
    return Path(s.dataset) / s.role


def raw_dir(seq: str) -> Path:
    """Simulator output for a simulated sequence: recording, gt.tum, truth.parquet, sim.json."""
    return DATA / "raw" / seq


def recording_path(params: Params, seq: str) -> Path:
    s = params.sequences[seq]
    return (ROOT / s.root / s.bag).resolve()


def extract_dir(params: Params, seq: str) -> Path:
    return DATA / "extract" / _group(params, seq) / seq


def icp_path(params: Params, seq: str) -> Path:
    return DATA / "icp" / _group(params, seq) / f"{seq}.parquet"


def pgo_path(params: Params, seq: str) -> Path:
    return DATA / "pgo" / _group(params, seq) / f"{seq}.parquet"


def refined_icp_path(params: Params, seq: str) -> Path:
    """The refine stage's edges (a copy of the icp stage's with refine.enabled off): what select,
    train and evaluate read."""
    return DATA / "refine" / "icp" / _group(params, seq) / f"{seq}.parquet"


def refined_pgo_path(params: Params, seq: str) -> Path:
    """The graph re-solved on the refined edges (a copy of the pgo stage's with refine.enabled off)."""
    return DATA / "refine" / "pgo" / _group(params, seq) / f"{seq}.parquet"


def labels_path(params: Params, seq: str) -> Path:
    return DATA / "labels" / _group(params, seq) / f"{seq}.parquet"


def gmm_dir(dataset: str) -> Path:
    return DATA / "gmm" / dataset


def motion_path(dataset: str) -> Path:
    return DATA / "motion" / f"{dataset}.json"


def model_dir(dataset: str, variant: str) -> Path:
    return MODELS / dataset / variant


def eval_dir(params: Params, seq: str) -> Path:
    return DATA / "eval" / _group(params, seq) / seq
