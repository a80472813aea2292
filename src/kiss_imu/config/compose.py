"""Compose presets from conf/ into params.yaml with Hydra's compose API.

DVC's own Hydra mode stays off: it rewrites params.yaml on `dvc exp run` and discards
user edits. Composition is an explicit, user-run step (`kiss-imu params ...`); the
result is validated before anything is written.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from kiss_imu.config.params import validate_params
from kiss_imu.errors import ParamsError
from kiss_imu.io.artifacts import write_text

HEADER = """\
# KISS-IMU parameters: the file you edit. dvc.yaml reads it; `dvc repro` reruns only the
# stages whose entries changed. Composed from conf/ by:
#   kiss-imu params {overrides}
# Edit freely; `kiss-imu validate` checks it, and every stage validates it on load.
"""


def list_presets(conf_dir: Path) -> dict[str, list[str]]:
    """Config groups in conf/ and their options."""
    return {g.name: sorted(p.stem for p in g.glob("*.yaml"))
            for g in sorted(conf_dir.iterdir()) if g.is_dir()}


def compose_params(conf_dir: Path, overrides: list[str]) -> dict[str, Any]:
    """Compose conf/config.yaml with Hydra overrides (e.g. `dataset=tiny`, `train.epochs=3`)."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    conf_dir = Path(conf_dir).resolve()
    if not (conf_dir / "config.yaml").exists():
        raise ParamsError(f"{conf_dir}/config.yaml not found: run from the project root or pass --conf")
    _check_groups(conf_dir, overrides)
    try:
        with initialize_config_dir(config_dir=str(conf_dir), version_base="1.3"):
            cfg = compose(config_name="config", overrides=list(overrides))
        data = OmegaConf.to_container(cfg, resolve=True)
    except (HydraException, OmegaConfBaseException) as exc:
        raise ParamsError(f"composing {conf_dir} with {list(overrides)}: {exc}") from None
    return data


def _check_groups(conf_dir: Path, overrides: list[str]) -> None:
    """Fail early, naming the key, for a preset that does not exist (Hydra's own message is long)."""
    groups = list_presets(conf_dir)
    for ov in overrides:
        key, sep, value = ov.lstrip("+~").partition("=")
        if sep and key in groups and value not in groups[key]:
            raise ParamsError(f"override {ov!r}: {key}={value!r} is not a preset; "
                              f"expected one of {groups[key]} (files in {conf_dir / key})")


class _FlowListDumper(yaml.SafeDumper):
    """Short lists of numbers in flow style ([0, 0, 1]) keep params.yaml readable."""


def _represent_list(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
    flow = len(data) <= 16 and all(isinstance(v, (int, float, str, bool)) and not isinstance(v, str)
                                   or (isinstance(v, str) and len(v) < 24) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_FlowListDumper.add_representer(list, _represent_list)


def dump_params(data: dict[str, Any], overrides: list[str]) -> str:
    body = yaml.dump(data, Dumper=_FlowListDumper, sort_keys=False, default_flow_style=False, width=100)
    return HEADER.format(overrides=" ".join(overrides) or "(defaults)") + body


def write_params(conf_dir: Path, overrides: list[str], output: Path) -> str:
    data = compose_params(conf_dir, overrides)
    validate_params(data, source=f"composition of {conf_dir} with {list(overrides)}")
    text = dump_params(data, overrides)
    write_text(text, output)
    return text
