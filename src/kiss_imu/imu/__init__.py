"""IMU preintegration (eq. 3), world propagation (eq. 4), covariance propagation (eq. 5) and the
stream's own in-motion noise densities."""

from kiss_imu.imu.covariance import density_to_variance
from kiss_imu.imu.in_motion import InMotionDensities, in_motion_densities
from kiss_imu.imu.intervals import GAP_FACTOR, Intervals, covered_span, cut_intervals, gap_intervals, gap_steps
from kiss_imu.imu.preintegration import GRAVITY, INTEGRATIONS, Preintegrated, preintegrate, preintegrate_stream, propagate

__all__ = ["Intervals", "cut_intervals", "covered_span", "gap_intervals", "gap_steps", "GAP_FACTOR", "Preintegrated", "preintegrate", "preintegrate_stream",
           "propagate", "density_to_variance", "GRAVITY", "INTEGRATIONS", "InMotionDensities", "in_motion_densities"]
