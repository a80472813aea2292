"""`kiss-imu repro`: dvc repro's plan, run on local processes or a Ray cluster."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Sequence
from pathlib import Path

from kiss_imu.errors import ReproError
from kiss_imu.repro.local import LocalExecutor
from kiss_imu.repro.plan import load_plan
from kiss_imu.repro.progress import Progress, summary
from kiss_imu.repro.ray_cluster import RayExecutor, Resources
from kiss_imu.repro.record import DvcRecorder
from kiss_imu.repro.schedule import Outcome, Scheduler

LOG_DIR = Path("reports") / "repro"  # under the repository root; git-ignored in this project


def repro(targets: Sequence[str] = (), *, root: str | Path = ".", jobs: int = 1, ray_address: str | None = None,
          use_ray: bool = False, resources: Resources | None = None,
          progress: Progress | None = None) -> dict[str, Outcome]:
    """Run the stale stages of `targets` (all of dvc.yaml when none; relative to `root`); return
    each stage's outcome.

    With `use_ray`, stages run as tasks on the Ray cluster at `ray_address` ('auto': the one
    started on this machine; None: one already initialised in this process) reserving
    `resources(stage)`; otherwise on `jobs` local processes.
    """
    from dvc.exceptions import DvcException, NotDvcRepoError
    from dvc.lock import LockError
    from dvc.repo import Repo, lock_repo

    progress = progress or Progress()
    try:
        repo = Repo(str(root))
    except NotDvcRepoError as exc:
        raise ReproError(f"{Path(root).resolve()}: not a DVC repository: {exc}") from None
    # DVC's API resolves targets and stage paths against the working directory, as its
    # command line does from the repository root.
    with repo, contextlib.chdir(repo.root_dir):
        log_dir = Path(repo.root_dir) / LOG_DIR
        try:
            with lock_repo(repo), repo.scm_context():  # scm_context: git-add dvc.lock as dvc repro does
                plan = load_plan(repo, targets)
                progress.emit("plan", f"{len(plan.order)} stages", f"({'ray' if use_ray else f'{jobs} local jobs'})")
                if use_ray:
                    executor = RayExecutor(ray_address, resources or (lambda _stage: (1.0, 1.0)))
                    executor.check_fits(plan.order)
                else:
                    executor = LocalExecutor(jobs)
                try:
                    outcomes = Scheduler(plan.order, plan.upstream, DvcRecorder(repo, plan, log_dir),
                                         executor, progress).run()
                finally:
                    executor.close()
        except LockError as exc:
            raise ReproError(f"another DVC command holds {repo.root_dir}'s lock: {exc}") from None
        except DvcException as exc:
            raise ReproError(f"DVC failed: {exc}") from exc
    seconds = progress.elapsed()
    _write_run(log_dir / "last_run.json", outcomes, seconds)
    print(summary(outcomes, seconds), file=progress.stream, flush=True)
    return outcomes


def _write_run(path: Path, outcomes: dict[str, Outcome], seconds: float) -> None:
    """Per-stage state, seconds, peak memory, CPU time and host of the last run (docs/scaling.md's source)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = {name: {"state": o.state.value, "seconds": None if o.seconds is None else round(o.seconds, 3),
                   "max_rss_mb": None if o.max_rss_mb is None else round(o.max_rss_mb, 1),
                   "cpu_seconds": None if o.cpu_seconds is None else round(o.cpu_seconds, 3),
                   "host": o.host, "message": o.message, "log": o.log} for name, o in outcomes.items()}
    path.write_text(json.dumps({"seconds": round(seconds, 3), "stages": rows}, indent=1) + "\n")
