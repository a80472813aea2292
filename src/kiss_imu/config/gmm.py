"""`gmm` section: motion descriptors, GMM model selection and class-balanced weights."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from kiss_imu.config.base import Section
from kiss_imu.motion.descriptors import DEFAULT_FEATURES, check_feature_names


class GmmParams(Section):
    window_s: float = Field(0.2, gt=0.0, le=10.0, description="motion window length dt_w [s] (paper: 0.2)")
    features: list[str] = Field(default_factory=lambda: list(DEFAULT_FEATURES),
                                description="descriptor features (kiss_imu.motion.descriptors.FEATURES)")
    gravity_lowpass_s: float = Field(2.0, gt=0.0, le=60.0,
                                     description="span of the moving average that estimates body gravity [s]")
    min_samples_per_window: int = Field(3, ge=2, le=100000,
                                        description="windows with fewer IMU samples (gaps) are skipped")
    k_min: int = Field(1, ge=1, le=50, description="smallest number of GMM components tried by BIC")
    k_max: int = Field(10, ge=1, le=50, description="largest number of GMM components tried by BIC")
    fixed_k: int | None = Field(None, ge=1, le=50, description="use this K and skip BIC selection")
    min_component_share: float = Field(0.01, ge=0.0, lt=0.5,
                                       description="BIC skips K whose smallest component holds a smaller share")
    min_component_windows: int = Field(10, ge=0, le=100000,
                                       description="BIC skips K whose smallest component holds fewer windows "
                                                   "(at least a component's parameter count: 20 for 5 features, full)")
    covariance_type: Literal["full", "diag"] = Field("full", description="GMM covariance form")
    reg_covar: float = Field(1e-6, gt=0.0, lt=1.0, description="added to covariance diagonals (standardised units)")
    n_init: int = Field(3, ge=1, le=50, description="EM restarts per K (best likelihood kept)")
    max_iter: int = Field(300, ge=10, le=100000, description="EM iterations per restart")
    tol: float = Field(1e-4, gt=0.0, lt=1.0, description="EM convergence threshold on the mean log-likelihood")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seed of the GMM initialisation")
    beta: float = Field(0.999, gt=0.0, lt=1.0,
                        description="class-balance strength (Cui et al.): effective numbers saturate at 1/(1-beta)")
    hist_bins: int = Field(40, ge=2, le=1000, description="bins of the per-feature histograms for the report")

    @field_validator("features")
    @classmethod
    def _known_features(cls, v: list[str]) -> list[str]:
        return list(check_feature_names(v))

    @model_validator(mode="after")
    def _k_range(self) -> "GmmParams":
        if self.k_min > self.k_max:
            raise ValueError(f"k_min = {self.k_min} > k_max = {self.k_max}; expected k_min <= k_max")
        return self

    def k_values(self) -> list[int]:
        """The K values to try: the fixed one, or k_min..k_max."""
        return [self.fixed_k] if self.fixed_k is not None else list(range(self.k_min, self.k_max + 1))
