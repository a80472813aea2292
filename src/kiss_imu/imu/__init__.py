"""IMU preintegration (eq. 3), world propagation (eq. 4) and covariance propagation (eq. 5)."""

from kiss_imu.imu.covariance import density_to_variance
from kiss_imu.imu.intervals import Intervals, covered_span, cut_intervals
from kiss_imu.imu.preintegration import GRAVITY, INTEGRATIONS, Preintegrated, preintegrate, preintegrate_stream, propagate

__all__ = ["Intervals", "cut_intervals", "covered_span", "Preintegrated", "preintegrate", "preintegrate_stream",
           "propagate", "density_to_variance", "GRAVITY", "INTEGRATIONS"]
