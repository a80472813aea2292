"""params.yaml: models, validation and composition from conf/."""

from kiss_imu.config.params import Params, load_params, validate_params

__all__ = ["Params", "load_params", "validate_params"]
