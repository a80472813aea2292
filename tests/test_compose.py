"""`kiss-imu params` composes conf/ presets into a valid params.yaml, and refuses bad ones."""

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from kiss_imu.config import load_params
from kiss_imu.config.compose import compose_params, list_presets, write_params
from kiss_imu.errors import ParamsError

ROOT = Path(__file__).resolve().parent.parent
CONF = ROOT / "conf"
CLI = [sys.executable, "-m", "kiss_imu"]


def test_presets_listed():
    groups = list_presets(CONF)
    assert {"sim", "tiny", "botanic_garden", "diter"} <= set(groups["dataset"])


@pytest.mark.parametrize("preset", ["sim", "tiny"])
def test_embedded_presets_compose_and_validate(tmp_path, preset):
    out = tmp_path / "params.yaml"
    text = write_params(CONF, [f"dataset={preset}"], out)
    assert text.startswith("# KISS-IMU parameters")
    p = load_params(out)
    assert sorted(p.dataset_names) == sorted(p.datasets)
    for name in p.datasets:
        assert p.sequences_of(name, "train") and p.sequences_of(name, "test")
    # Every sequence of the embedded data is simulated, with ground truth beside it.
    assert set(p.simulation.sequences) == set(p.sequences)


def test_committed_params_equal_default_composition():
    committed = yaml.safe_load((ROOT / "params.yaml").read_text())
    assert committed == compose_params(CONF, ["dataset=sim"])


def test_override_changes_value(tmp_path):
    data = compose_params(CONF, ["dataset=tiny", "train.epochs=3"])
    assert data["train"]["epochs"] == 3


def test_unknown_preset_is_named():
    with pytest.raises(ParamsError, match=r"dataset='nope' is not a preset; expected one of"):
        compose_params(CONF, ["dataset=nope"])


def test_bad_value_fails_before_writing(tmp_path):
    out = tmp_path / "params.yaml"
    with pytest.raises(ParamsError, match=r"train\.epochs"):
        write_params(CONF, ["dataset=tiny", "train.epochs=-1"], out)
    assert not out.exists()


def test_cli_params_and_validate(tmp_path):
    out = tmp_path / "p.yaml"
    res = subprocess.run(CLI + ["params", "dataset=tiny", "-o", str(out), "--conf", str(CONF)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    res = subprocess.run(CLI + ["validate", str(out)], capture_output=True, text=True)
    assert res.returncode == 0 and "ok" in res.stdout
    out.write_text(out.read_text().replace("role: test", "role: unseen", 1))
    res = subprocess.run(CLI + ["validate", str(out)], capture_output=True, text=True)
    assert res.returncode == 2
    assert "role = 'unseen'" in res.stderr and "Traceback" not in res.stderr
