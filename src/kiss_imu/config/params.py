"""The whole of params.yaml, validated on load.

Each section is a pydantic model in its own module; this module assembles them, checks
what spans sections (dataset names, roles) and turns validation failures into one
ParamsError that names every bad key with its value and what was expected.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import Field, ValidationError, model_validator

from kiss_imu.config.base import Section
from kiss_imu.config.dataset import DatasetParams
from kiss_imu.config.evaluate import EvaluateParams, ReportParams
from kiss_imu.config.gmm import GmmParams
from kiss_imu.config.icp import IcpParams, OverlapParams, RefineParams
from kiss_imu.config.labels import LabelsParams
from kiss_imu.config.pgo import PgoParams
from kiss_imu.config.scaling import ScalingParams
from kiss_imu.config.sequence import SequenceParams
from kiss_imu.config.sim import SimulationParams
from kiss_imu.config.train import TrainParams
from kiss_imu.errors import ParamsError

TRAINED_VARIANTS = ("plain", "gmm", "supervised")
ALL_VARIANTS = ("lidar_only", "baseline", "plain", "gmm", "adaptive", "full", "supervised")


class Params(Section):
    simulation: SimulationParams = Field(default_factory=SimulationParams)
    sequences: dict[str, SequenceParams]
    datasets: dict[str, DatasetParams]
    dataset_names: list[str]
    trained_variants: list[str] = list(TRAINED_VARIANTS)
    variants: list[str] = list(ALL_VARIANTS)
    icp: IcpParams = Field(default_factory=IcpParams)
    overlap: OverlapParams = Field(default_factory=OverlapParams)
    refine: RefineParams = Field(default_factory=RefineParams)
    pgo: PgoParams = Field(default_factory=PgoParams)
    labels: LabelsParams = Field(default_factory=LabelsParams)
    gmm: GmmParams = Field(default_factory=GmmParams)
    train: TrainParams = Field(default_factory=TrainParams)
    evaluate: EvaluateParams = Field(default_factory=EvaluateParams)
    report: ReportParams = Field(default_factory=ReportParams)
    scaling: ScalingParams = Field(default_factory=ScalingParams)

    @model_validator(mode="after")
    def _cross_checks(self) -> "Params":
        errors = []
        for key in list(self.sequences) + list(self.datasets) + list(self.simulation.sequences):
            if not _valid_key(key):
                errors.append(f"key {key!r}: expected letters, digits, '_' or '-' only")
        for key, seq in self.sequences.items():
            if seq.dataset not in self.datasets:
                errors.append(f"sequences.{key}.dataset = {seq.dataset!r}: expected one of "
                              f"datasets {sorted(self.datasets)}")
        if sorted(self.dataset_names) != sorted(self.datasets):
            errors.append(f"dataset_names = {self.dataset_names}: expected exactly the keys of "
                          f"datasets {sorted(self.datasets)} (DVC's matrix needs the list)")
        for name in self.datasets:
            roles = [s.role for s in self.sequences.values() if s.dataset == name]
            if "train" not in roles:
                errors.append(f"datasets.{name}: expected at least one sequence with role 'train'")
        for v in self.trained_variants:
            if v not in TRAINED_VARIANTS:
                errors.append(f"trained_variants: {v!r} is not one of {list(TRAINED_VARIANTS)}")
        for v in self.variants:
            if v not in ALL_VARIANTS:
                errors.append(f"variants: {v!r} is not one of {list(ALL_VARIANTS)}")
        if self.train.gravity != self.pgo.gravity:
            # The labels are states in the pgo graph's world, solved with pgo.gravity; a loss that
            # integrates them with another value trains the networks to explain the difference.
            errors.append(f"train.gravity = {self.train.gravity} and pgo.gravity = {self.pgo.gravity}: expected "
                          "the same value (the loss integrates the pgo graph's states)")
        if errors:
            raise ValueError("; ".join(errors))
        return self

    def sequences_of(self, dataset: str, role: str | None = None) -> list[str]:
        """Sequence keys of a dataset (optionally of one role), in params order."""
        return [k for k, s in self.sequences.items()
                if s.dataset == dataset and (role is None or s.role == role)]


def _valid_key(key: str) -> bool:
    return bool(key) and all(c.isalnum() or c in "_-" for c in key) and key.isascii()


def validate_params(data: dict[str, Any], source: str = "params.yaml") -> Params:
    """Validate a params dict; raise ParamsError naming each bad key, value and expectation."""
    try:
        return Params.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
            value = err.get("input")
            shown = repr(value) if not isinstance(value, dict) else "{...}"
            if err["type"] == "extra_forbidden":
                lines.append(f"  {loc}: unknown key (value {shown}); check its spelling")
            elif err["type"] == "missing":
                lines.append(f"  {loc}: required key is missing")
            else:
                lines.append(f"  {loc} = {shown}: {err['msg']}")
        raise ParamsError(f"{source}: invalid params\n" + "\n".join(lines)) from None


def load_params(path: str | Path = "params.yaml") -> Params:
    path = Path(path)
    if not path.exists():
        raise ParamsError(f"{path} does not exist; compose one with `kiss-imu params`")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ParamsError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ParamsError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return validate_params(data, str(path))
