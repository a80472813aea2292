"""Simulation settings for tests: the default data's (conf/simulation/default.yaml + conf/dataset/sim.yaml), and
`sim_params`, one small sequence (a few seconds, one garden scene) for tests that write real bags."""

from pathlib import Path

import yaml

from kiss_imu.config.sim import SimulationParams

CONF = Path(__file__).resolve().parent.parent / "conf"


def default_simulation() -> SimulationParams:
    base = yaml.safe_load((CONF / "simulation" / "default.yaml").read_text())
    preset = yaml.safe_load((CONF / "dataset" / "sim.yaml").read_text())
    return SimulationParams(**{**base, "sequences": preset["simulation"]["sequences"]})


def sim_params(fmt: str, layout: str, imu_errors: bool = False, duration_s: float = 3.5,
               seed: int = 5) -> SimulationParams:
    """Sequence "s": a wheeled (velodyne) or quadruped (ouster) platform, `duration_s` long, 1 s at rest."""
    vel = layout == "velodyne"
    return SimulationParams.model_validate({
        "scenes": {"g": {"kind": "garden", "margin_m": 10.0, "trees_per_ha": 150.0, "walls": 2}},
        "platforms": {"p": {"kind": "wheeled" if vel else "quadruped", "speed_mps": 1.0}},
        "units": {"u": {"rate_hz": 200.0, "topic": "/imu/data" if vel else "/ouster/imu"}},
        "lidars": {"l": {"layout": layout, "beams": 16 if vel else 8, "columns": 120 if vel else 64,
                         "topic": "/velodyne_points" if vel else "/ouster/points",
                         "point_step": 22 if vel else 48}},
        "sequences": {"s": {"scene": "g", "platform": "p", "unit": "u", "lidar": "l", "seed": seed,
                            "duration_s": duration_s, "rest_s": 1.0, "format": fmt, "imu_errors": imu_errors}}})
