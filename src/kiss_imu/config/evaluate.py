"""`evaluate` section (adaptive-PGO evaluation, metrics) and `report` section."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from kiss_imu.config.base import Section, reject_moved


class AutoOutages(Section):
    """Outages placed by rule on every `test` sequence without explicit spans (kiss_imu.eval.outages.auto_spans)."""

    spans: int = Field(2, ge=0, le=20, description="spans per unseen sequence; 0 turns the rule off")
    duration_s: float = Field(5.0, gt=0, le=3600, description="length of each span in seconds")


class EvaluateParams(Section):
    rpe_interval_s: float = Field(0.2, gt=0, le=10,
                                  description="RPE interval: each starts from ground-truth pose and velocity (paper: 0.2 s)")
    drift_horizons_s: list[float] = Field(default_factory=lambda: [1.0, 5.0, 10.0],
                                          description="IMU-only dead-reckoning horizons for the drift metric")
    max_time_diff_s: float = Field(0.01, gt=0, le=1.0,
                                   description="largest time difference when associating estimate and ground-truth poses")
    max_imu_gap_s: float = Field(0.05, gt=0, le=5.0,
                                 description="RPE/drift intervals spanning an IMU gap larger than this are skipped (counted)")
    kappa_r: float = Field(1.0, gt=0, le=1e6,
                           description="eq. 11: multiplier on each ICP edge's rotation information, per unit overlap")
    kappa_p: float = Field(1.0, gt=0, le=1e6,
                           description="eq. 11: multiplier on each ICP edge's translation information, per unit overlap")
    tau_R: float = Field(1.0, gt=0, le=1e6, description="eq. 11: scale of the IMU rotation information")
    tau_v: float = Field(1.0, gt=0, le=1e6, description="eq. 11: scale of the IMU velocity information")
    tau_p: float = Field(1.0, gt=0, le=1e6, description="eq. 11: scale of the IMU position information")
    imu_information: Literal["block", "full"] = Field(
        "full", description="full: tau-scaled Sigma^-1 (its cross-correlations kept); block: inverse of each 3x3 block "
                            "of Sigma (eq. 11's terms read as separate)")
    min_variance: float = Field(1e-12, gt=0, le=1e-2,
                                description="eigenvalue floor of propagated covariances before inversion (counted repair)")
    auto_outages: AutoOutages = Field(default_factory=AutoOutages,
                                      description="outages placed by rule on test sequences without "
                                                  "sequences.<key>.outages")

    @model_validator(mode="before")
    @classmethod
    def _moved(cls, data):
        # Explicit spans are a property of one sequence: under sequences.<key>, editing them reruns that
        # sequence's evaluation only (this section is a dependency of every one).
        listed = lambda _, v: (f" ({', '.join(f'sequences.{k}.outages' for k in sorted(v))})"  # noqa: E731
                               if isinstance(v, dict) and v else "")
        return reject_moved("evaluate", data, {"outages": "sequences.<key>.outages"},
                            "move each sequence's spans there and delete evaluate.outages", listed)

    @field_validator("drift_horizons_s")
    @classmethod
    def _positive_horizons(cls, v: list[float]) -> list[float]:
        if not v or any(h <= 0 or h > 600 for h in v):
            raise ValueError(f"expected a non-empty list of horizons in (0, 600] s, got {v}")
        if sorted(set(v)) != list(v):
            raise ValueError(f"expected strictly increasing horizons, got {v}")
        return v


REPORT_VARIANTS = ("lidar_only", "baseline", "plain", "gmm", "adaptive", "full", "supervised")


class ReportParams(Section):
    title: str = Field("KISS-IMU evaluation report", min_length=1, max_length=200,
                       description="title of reports/index.html")
    max_plot_points: int = Field(1500, ge=50, le=100000,
                                 description="trajectories are decimated to at most this many points per line")
    ttest_pairs: list[tuple[str, str]] = Field(
        default_factory=lambda: [("lidar_only", "baseline"), ("lidar_only", "full"), ("baseline", "full"),
                                 ("plain", "gmm"), ("gmm", "full"), ("adaptive", "full")],
        description="variant pairs compared with a paired t-test on per-pose APE")
    significance: float = Field(0.05, gt=0, lt=1, description="p-value below which a difference is called significant")
    rpe_tolerance: float = Field(
        0.015, ge=0, le=1, description="claim 'gmm < plain': a relative mean-RPE difference within +-this is "
        "within the training-seed spread and decides nothing (measured: benchmarks/seed_spread.py, docs/report.md)")

    @field_validator("ttest_pairs")
    @classmethod
    def _known_variants(cls, v: list[tuple[str, str]]) -> list[tuple[str, str]]:
        for a, b in v:
            for name in (a, b):
                if name not in REPORT_VARIANTS:
                    raise ValueError(f"pair ({a!r}, {b!r}): {name!r} is not one of {list(REPORT_VARIANTS)}")
            if a == b:
                raise ValueError(f"pair ({a!r}, {b!r}): expected two different variants")
        return v
