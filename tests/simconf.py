"""The default data's simulation settings (conf/simulation/default.yaml + conf/dataset/sim.yaml), for tests
that use the simulator's public functions without writing bags."""

from pathlib import Path

import yaml

from kiss_imu.config.sim import SimulationParams

CONF = Path(__file__).resolve().parent.parent / "conf"


def default_simulation() -> SimulationParams:
    base = yaml.safe_load((CONF / "simulation" / "default.yaml").read_text())
    preset = yaml.safe_load((CONF / "dataset" / "sim.yaml").read_text())
    return SimulationParams(**{**base, "sequences": preset["simulation"]["sequences"]})
