"""Stages as local processes, at most `jobs` at a time."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
from concurrent.futures import Future, ThreadPoolExecutor

from kiss_imu.repro.job import Job, JobResult, run_job


class LocalExecutor:
    """Each job in a thread that waits on its stage's process (the work is in the process)."""

    def __init__(self, jobs: int):
        self.slots = jobs
        self._pool = ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="repro")
        self._live: set[subprocess.Popen] = set()
        self._lock = threading.Lock()

    def submit(self, job: Job) -> Future[JobResult]:
        return self._pool.submit(self._run, job)

    def _run(self, job: Job) -> JobResult:
        procs: list[subprocess.Popen] = []

        def spawned(proc: subprocess.Popen) -> None:
            procs.append(proc)
            with self._lock:
                self._live.add(proc)
        try:
            return run_job(job, on_spawn=spawned)
        finally:
            with self._lock:
                self._live.difference_update(procs)

    def cancel(self) -> None:
        """End every running stage's process group (an interrupted run leaves nothing running)."""
        with self._lock:
            live = list(self._live)
        for proc in live:
            try:
                os.killpg(proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
