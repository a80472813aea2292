"""Parallel `dvc repro`: DVC plans and records, local processes or Ray run the commands.

plan (DVC's graph and order) -> schedule (what may run now) -> local / ray_cluster (run a
job) -> record (DVC commits the finished stage). docs/scaling.md says when it pays.
"""

from kiss_imu.repro.runner import repro
from kiss_imu.repro.schedule import Outcome, State

__all__ = ["Outcome", "State", "repro"]
