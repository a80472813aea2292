"""Errors a user can cause. Each message names the file or key, the value and what was expected."""


class KissImuError(Exception):
    """Base class: caught by the CLI and stage scripts and printed without a traceback."""


class ParamsError(KissImuError):
    """A value in params.yaml (or an override) is missing, unknown or out of range."""


class InputError(KissImuError):
    """A recording or input file cannot be read as configured."""


class ArtifactError(KissImuError):
    """An artifact written by an earlier stage is missing or has the wrong schema."""


class ReproError(KissImuError):
    """`kiss-imu repro` cannot plan, run or record a stage (names the stage and why)."""
