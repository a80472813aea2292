"""`kiss-imu add BAG`: survey the bag, build its entry, append it (and a new dataset) to params.yaml."""

from __future__ import annotations

from pathlib import Path

import yaml

from kiss_imu.config.dataset import ImuNoiseParams
from kiss_imu.errors import ParamsError
from kiss_imu.onboard.entry import Choices, build_entry
from kiss_imu.onboard.params_edit import append, dataset_entry
from kiss_imu.onboard.survey import survey_bag

NOISE_FIELDS = list(ImuNoiseParams.model_fields)


def imu_noise_from(like: str | None, numbers: list[float] | None, params_path: Path, conf: Path) -> dict:
    """A new dataset's IMU noise model: 6 numbers, or a dataset of params.yaml or of a conf/dataset preset."""
    if (like is None) == (numbers is None):
        raise ParamsError("a new dataset needs its IMU's noise model: give either --imu-noise-like NAME (a "
                          "dataset in params.yaml or a preset in conf/dataset, e.g. botanic_garden, diter) or "
                          f"--imu-noise with 6 numbers ({' '.join(NOISE_FIELDS)}); docs: README 'Parameters'")
    if numbers is not None:
        if len(numbers) != len(NOISE_FIELDS):
            raise ParamsError(f"--imu-noise: expected {len(NOISE_FIELDS)} numbers ({' '.join(NOISE_FIELDS)}), "
                              f"got {len(numbers)}")
        return ImuNoiseParams(**dict(zip(NOISE_FIELDS, numbers))).model_dump()
    sources = [params_path] + sorted((conf / "dataset").glob("*.yaml"))
    for src in sources:
        if not src.exists():
            continue
        datasets = (yaml.safe_load(src.read_text()) or {}).get("datasets") or {}
        if like in datasets and "imu_noise" in datasets[like]:
            return ImuNoiseParams(**datasets[like]["imu_noise"]).model_dump()
        if src.parent.name == "dataset" and src.stem == like and len(datasets) == 1:
            only = next(iter(datasets.values()))
            if "imu_noise" in only:
                return ImuNoiseParams(**only["imu_noise"]).model_dump()
    raise ParamsError(f"--imu-noise-like {like!r}: no dataset of that name with an imu_noise in {params_path} "
                      f"or {conf / 'dataset'}/*.yaml")


def add_recording(bag: Path, choices: Choices, params_path: Path, conf: Path, platform: str = "wheeled",
                  imu_noise_like: str | None = None, imu_noise: list[float] | None = None) -> str:
    """Append the bag's entry; return what was done (for the CLI to print)."""
    params_path = Path(params_path)
    project = params_path.resolve().parent
    if choices.role not in ("train", "test"):
        raise ParamsError(f"--role {choices.role!r}: expected train or test")
    survey = survey_bag(bag)
    entry = build_entry(survey, choices, project)
    existing = (yaml.safe_load(params_path.read_text()) or {}).get("datasets") or {} \
        if params_path.exists() else {}
    dataset = None
    if choices.dataset not in existing:
        if choices.role != "train":
            raise ParamsError(f"--dataset {choices.dataset!r} is new: its first sequence must be --role train "
                              "(a dataset's model is trained on its train sequences)")
        noise = imu_noise_from(imu_noise_like, imu_noise, params_path, conf)
        dataset = dataset_entry(platform, f"added by kiss-imu add from {Path(bag).name}", noise)
    elif imu_noise_like is not None or imu_noise is not None:
        raise ParamsError(f"datasets.{choices.dataset} exists: its imu_noise stays; drop --imu-noise/--imu-noise-like")
    _, changed = append(params_path, entry.key, entry.data, entry.notes, dataset)
    lines = [f"added sequences.{entry.key} (dataset {choices.dataset}, role {choices.role}) to {params_path}"
             + (f" and the new datasets.{choices.dataset}" if dataset else "")]
    lines.append(f"    root {entry.data['root']}, bag {entry.data['bag']}, lidar {entry.data['lidar']['topic']}, "
                 f"imu {entry.data['imu']['topic']}")
    lines.append("    your other lines are unchanged" if changed == 0 else
                 f"    note: {changed} of your existing lines were re-indented by the YAML round trip (values kept)")
    feeds = "motion" if choices.role == "test" else "gmm, motion and train stages (and its evaluations)"
    lines.append(f"next: dvc repro   (runs extract@{entry.key} ... evaluate@{entry.key}, the dataset's {feeds}, "
                 "and report)")
    return "\n".join(lines)
