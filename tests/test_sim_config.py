"""simulation params: presets validate and agree with their sequences; bad values name the key."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from kiss_imu.config.params import validate_params
from kiss_imu.errors import ParamsError

ROOT = Path(__file__).resolve().parent.parent


def compose(preset: str) -> dict:
    """What Hydra composes: simulation/default.yaml under `simulation`, the preset merged over it."""
    base = yaml.safe_load((ROOT / "conf/simulation/default.yaml").read_text())
    pre = yaml.safe_load((ROOT / f"conf/dataset/{preset}.yaml").read_text())
    base["sequences"] = pre["simulation"]["sequences"]
    return {**pre, "simulation": base}


@pytest.mark.parametrize("preset", ["sim", "tiny"])
def test_presets_validate_and_match_their_recordings(preset):
    p = validate_params(compose(preset))
    sim = p.simulation
    assert set(p.sequences) == set(sim.sequences)
    total = sum(s.duration_s for s in sim.sequences.values())
    assert total <= (360 if preset == "sim" else 150)
    for key, seq in p.sequences.items():
        s = sim.sequences[key]
        lidar, unit, plat = sim.lidars[s.lidar], sim.units[s.unit], sim.platforms[s.platform]
        assert seq.root == f"data/raw/{key}"
        assert seq.bag == ("recording.bag" if s.format == "ros1" else "recording")
        assert seq.lidar.topic == lidar.topic and seq.imu.topic == unit.topic
        assert seq.lidar.stamp == ("end" if lidar.layout == "velodyne" else "start")
        assert seq.lidar.time_unit == ("s" if lidar.layout == "velodyne" else "ns")
        np.testing.assert_allclose(seq.extrinsic.T_imu_lidar, plat.T_imu_lidar, atol=0)
    for name in p.dataset_names:
        roles = sorted(p.sequences[k].role for k in p.sequences_of(name))
        # the default mirrors the paper (one seen, two unseen); tiny keeps one of each
        assert roles == (["test", "test", "train"] if preset == "sim" else ["test", "train"])
        assert any(sim.sequences[k].degenerate_s for k in p.sequences_of(name, "test"))


@pytest.mark.parametrize("path, value, needle", [
    (("units", "xsens", "rate_hz"), -400.0, "simulation.units.xsens.rate_hz = -400.0"),
    (("sequences", "wheeled_train", "scene"), "moon", "simulation.sequences.wheeled_train.scene = 'moon'"),
    (("sequences", "quadruped_train", "unit"), "mpu", "simulation.sequences.quadruped_train.unit = 'mpu'"),
    (("sequences", "wheeled_open", "lidar"), "hdl64", "simulation.sequences.wheeled_open.lidar = 'hdl64'"),
    (("lidars", "vlp16", "point_step"), 48, "point_step = 48"),
    (("sequences", "wheeled_open", "degenerate_s"), [12.0, 6.0], "degenerate_s"),
    (("sequences", "wheeled_train", "format"), "zip", "simulation.sequences.wheeled_train.format = 'zip'"),
    (("scenes", "garden", "trees_per_ha"), -1.0, "simulation.scenes.garden.trees_per_ha = -1.0"),
    (("platforms", "quadruped", "turn_duration_s"), [0.0, 1.0], "simulation.platforms.quadruped.turn_duration_s"),
    (("lidars", "os1_32", "topic"), "ouster/points", "simulation.lidars.os1_32.topic = 'ouster/points'"),
    (("platforms", "wheeled", "T_imu_lidar"), [0, 0, 0, 0, 0, 0, 2], "quaternion norm 2.000000"),
])
def test_bad_values_fail_naming_the_key(path, value, needle):
    data = compose("tiny")
    node = data["simulation"]
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    with pytest.raises(ParamsError) as exc:
        validate_params(data)
    assert needle in str(exc.value)


def test_unknown_key_is_an_error():
    data = compose("tiny")
    data["simulation"]["sequences"]["wheeled_train"]["sede"] = 3
    with pytest.raises(ParamsError, match=r"simulation.sequences.wheeled_train.sede: unknown key"):
        validate_params(data)
