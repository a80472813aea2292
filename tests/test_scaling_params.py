"""The `scaling` params section: per-stage-kind resources for `kiss-imu repro --ray`."""

from pathlib import Path

import pytest
import yaml

from kiss_imu.config import load_params, validate_params
from kiss_imu.config.scaling import STAGE_KINDS
from kiss_imu.errors import ParamsError
from test_config import _minimal

ROOT = Path(__file__).resolve().parent.parent


def test_stage_kind_lookup_falls_back_to_default():
    d = _minimal()
    d["scaling"] = {"default": {"cpus": 1, "memory_gb": 1},
                    "resources": {"icp": {"cpus": 2, "memory_gb": 3}}}
    s = validate_params(d).scaling
    assert (s.for_stage("icp@wheeled_train").cpus, s.for_stage("icp@wheeled_train").memory_gb) == (2, 3)
    assert s.for_stage("report").memory_gb == 1


@pytest.mark.parametrize("resources, expect", [
    ({"icpp": {"cpus": 1}}, "unknown stage kind(s) ['icpp']"),
    ({"icp": {"cpus": 0}}, "scaling.resources.icp.cpus = 0"),
    ({"icp": {"threads": 2}}, "scaling.resources.icp.threads: unknown key"),
])
def test_bad_scaling_values_are_named(resources, expect):
    d = _minimal()
    d["scaling"] = {"resources": resources}
    with pytest.raises(ParamsError, match="scaling") as err:
        validate_params(d)
    assert expect in str(err.value)


def test_no_stage_reads_scaling_and_the_preset_names_real_stages():
    # A stage declaring `scaling` would rerun whenever a cluster size changes.
    dvc = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    declared = [p for st in dvc["stages"].values() for p in st.get("do", st).get("params", [])]
    assert not [p for p in declared if str(p).split(".")[0] == "scaling"], declared
    assert set(dvc["stages"]) == set(STAGE_KINDS)
    params = load_params(ROOT / "params.yaml")
    assert set(params.scaling.resources) == set(STAGE_KINDS)
