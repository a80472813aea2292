"""`scaling` section: what each stage kind asks of a cluster node under `kiss-imu repro --ray`.

No DVC stage declares this section as a param, so editing it never reruns anything; it
only changes where and how many stages run at once.
"""

from __future__ import annotations

from pydantic import Field, field_validator

from kiss_imu.config.base import Section

# The stage kinds of dvc.yaml (the part of a stage name before '@'); a key outside them is a
# typo that would silently fall back to `default`.
STAGE_KINDS = ("simulate", "extract", "icp", "pgo", "refine", "select", "gmm", "motion", "train",
               "evaluate", "report")


class StageResources(Section):
    cpus: float = Field(1.0, gt=0.0, le=1024.0, description="CPU cores reserved for one stage of this kind")
    memory_gb: float = Field(2.0, gt=0.0, le=4096.0, description="memory reserved for one stage [GiB]")


class ScalingParams(Section):
    default: StageResources = Field(default_factory=StageResources,
                                    description="resources of a stage kind not named in `resources`")
    resources: dict[str, StageResources] = Field(default_factory=dict,
                                                 description="resources per stage kind (simulate, icp, train, ...)")

    @field_validator("resources")
    @classmethod
    def _known_kinds(cls, v: dict[str, StageResources]) -> dict[str, StageResources]:
        unknown = sorted(set(v) - set(STAGE_KINDS))
        if unknown:
            raise ValueError(f"unknown stage kind(s) {unknown}: expected keys among {list(STAGE_KINDS)}")
        return v

    def for_stage(self, stage_name: str) -> StageResources:
        """Resources of a DVC stage by its name (`icp@wheeled_train` -> the `icp` entry)."""
        return self.resources.get(stage_name.split("@")[0], self.default)
