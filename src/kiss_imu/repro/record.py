"""The DVC side of a run: staleness, removing stale outputs, recording finished stages.

Everything here runs in the driver process, which holds DVC's repository lock for the run,
so dvc.lock and the cache are only ever written by DVC's own code, one stage at a time.
"""

from __future__ import annotations

import re
from pathlib import Path

from kiss_imu.repro.job import Job
from kiss_imu.repro.plan import Plan


def log_name(stage: str) -> str:
    """A file name for a stage's log (`sub/dvc.yaml:train@a-b` -> `sub_dvc.yaml_train@a-b.log`)."""
    return re.sub(r"[^A-Za-z0-9@._-]", "_", stage) + ".log"


class DvcRecorder:
    def __init__(self, repo, plan: Plan, log_dir: Path):
        self.repo, self.plan, self.log_dir = repo, plan, Path(log_dir)

    def is_stale(self, stage: str) -> bool:
        st = self.plan.stages[stage]
        return bool(st.changed(upstream=[self.plan.stages[u] for u in self.plan.upstream[stage]]))

    def prepare(self, stage: str) -> Job | None:
        from dvc.stage.cache import RunCacheNotFoundError

        st = self.plan.stages[stage]
        if st.frozen or not st.cmd:
            return None  # dvc repro only verifies and records these
        # As dvc repro: stale outputs go first, so a failed command cannot leave old ones
        # looking current.
        st.remove_outs(ignore_remove=False, force=False)
        try:
            self.repo.stage_cache.restore(st)
            return None
        except RunCacheNotFoundError:
            pass
        return Job(stage=stage, commands=tuple(_commands(st.cmd)), cwd=str(st.wdir), env=_env(self.repo, stage),
                   log=str((self.log_dir / log_name(stage)).resolve()))

    def record(self, stage: str) -> None:
        st = self.plan.stages[stage]
        # dvc repro skips the run cache for stages with uncached outputs other than metrics/plots.
        uncached = any(not o.use_cache for o in st.outs if not (o.is_metric or o.is_plot))
        st.save(run_cache=not uncached)
        st.commit()

    def write_lock(self, stage: str) -> None:
        self.plan.stages[stage].dump(update_pipeline=False)


def _commands(cmd) -> list[str]:
    return list(cmd) if isinstance(cmd, list) else cmd.splitlines()


def _env(repo, stage: str) -> dict[str, str]:
    from dvc.env import DVC_ROOT, DVC_STAGE
    from dvc.utils import fix_env

    env = dict(fix_env(None))
    env.setdefault(DVC_ROOT, repo.root_dir)
    env[DVC_STAGE] = stage
    return env
