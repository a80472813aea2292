"""Stages as Ray tasks on a running cluster whose nodes mount the workspace at the same path.

Ray is imported here only, when `--ray` is asked for: the rest of the project never needs it.
Each task reserves its stage kind's CPUs and memory (params `scaling.resources`), so Ray
packs stages onto nodes by what they use, and runs the command with the driver's
environment so outputs do not depend on the node.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from concurrent.futures import Future

from kiss_imu.errors import ReproError
from kiss_imu.repro.job import Job, JobResult, run_job

GIB = 2 ** 30
INSTALL_HINT = "pip install -r requirements-dev.txt (it pins ray)"

# (cpus, memory in GiB) a stage reserves
Resources = Callable[[str], tuple[float, float]]


class RayExecutor:
    slots = None  # Ray queues what does not fit yet

    def __init__(self, address: str | None, resources: Resources):
        try:
            import ray
        except ImportError:
            raise ReproError(f"--ray needs the ray package, which is not installed: {INSTALL_HINT}") from None
        self._ray, self.resources = ray, resources
        self._owned = not ray.is_initialized()
        if self._owned:
            try:
                ray.init(address=address, log_to_driver=False, logging_level="WARNING")
            except ConnectionError as exc:
                raise ReproError(f"no Ray cluster at {address!r}: start one with `ray start --head` "
                                 f"(or pass its address): {exc}") from None
        # No retries: a retried stage would rerun on top of its first try's partial outputs.
        self._task = ray.remote(max_retries=0)(run_job)
        self._refs: list = []

    def check_fits(self, stages: Iterable[str]) -> None:
        """Fail before running anything if a stage asks for more than any node has (Ray would
        wait for such a node forever)."""
        nodes = [n["Resources"] for n in self._ray.nodes() if n.get("Alive")]
        cpus = max((n.get("CPU", 0.0) for n in nodes), default=0.0)
        mem = max((n.get("memory", 0.0) for n in nodes), default=0.0) / GIB
        for stage in stages:
            c, m = self.resources(stage)
            if c > cpus or m > mem:
                raise ReproError(f"{stage} asks for {c:g} CPUs and {m:g} GiB (params scaling.resources) but the "
                                 f"largest node of the Ray cluster has {cpus:g} CPUs and {mem:.1f} GiB for tasks: "
                                 "lower the stage kind's entry or add a bigger node")

    def submit(self, job: Job) -> Future[JobResult]:
        cpus, mem_gb = self.resources(job.stage)
        ref = self._task.options(num_cpus=cpus, memory=int(mem_gb * GIB), name=job.stage).remote(job)
        self._refs.append(ref)
        return ref.future()

    def cancel(self) -> None:
        for ref in self._refs:
            try:
                self._ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 - already finished
                pass

    def close(self) -> None:
        if self._owned:
            self._ray.shutdown()
