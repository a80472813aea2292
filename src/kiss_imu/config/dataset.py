"""`datasets.<name>`: what the sequences of one dataset share."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from kiss_imu.config.base import Section


class ImuNoiseParams(Section):
    """The IMU unit's noise model, as in a Kalibr imu.yaml. Get it from the unit's datasheet or,
    better, from an Allan-variance run of a few hours of static recording (e.g. allan_variance_ros:
    the -1/2 slope at tau = 1 s gives the noise density, the +1/2 slope at tau = 3 s the random walk)."""

    gyro_noise_density: float = Field(gt=0, le=1.0, description="gyro white noise [rad/s/sqrt(Hz)]")
    gyro_random_walk: float = Field(gt=0, le=1.0, description="gyro bias random walk [rad/s^2/sqrt(Hz)]")
    accel_noise_density: float = Field(gt=0, le=10.0, description="accelerometer white noise [m/s^2/sqrt(Hz)]")
    accel_random_walk: float = Field(gt=0, le=10.0, description="accelerometer bias random walk [m/s^3/sqrt(Hz)]")
    gyro_bias_sigma: float = Field(gt=0, le=1.0, description="spread of the gyro bias at power-up [rad/s]")
    accel_bias_sigma: float = Field(gt=0, le=10.0, description="spread of the accelerometer bias at power-up [m/s^2]")


# A consumer MEMS unit (ICM-20948/BMI088 class datasheets), for datasets that name none: the
# stages warn when it is used. Name your own unit's values in datasets.<name>.imu_noise.
GENERIC_MEMS = dict(gyro_noise_density=2.6e-4, gyro_random_walk=4e-5, accel_noise_density=2.3e-3,
                    accel_random_walk=4e-4, gyro_bias_sigma=0.01, accel_bias_sigma=0.1)


class DatasetParams(Section):
    platform: Literal["wheeled", "legged", "handheld"] = "wheeled"
    description: str = ""
    paper_name: str = Field("", description="the paper's dataset this one stands in for, for the report")
    imu_noise: ImuNoiseParams = Field(default_factory=lambda: ImuNoiseParams(**GENERIC_MEMS),
                                      description="the IMU unit's noise model (Kalibr imu.yaml); a generic MEMS "
                                      "unit if not given (warned)")
