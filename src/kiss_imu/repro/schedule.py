"""Run a stage graph's stale stages concurrently, record each in dependency order.

The scheduler knows no DVC and no Ray: a `Recorder` answers what DVC knows (is a stage
stale, what to run, record it) and an `Executor` runs jobs. It keeps dvc repro's rules:

- a stage is checked for staleness only once everything upstream of it is recorded or
  unchanged, so a stage whose inputs came out identical is skipped, as dvc repro skips it;
- a failed stage blocks its descendants; independent stages go on;
- a stage's outputs are committed to the cache only after its command succeeded, and its
  upstream's first (so downstream never starts on unrecorded inputs);
- dvc.lock entries are written in the plan's order, the order dvc repro appends them in,
  so a parallel run from scratch leaves the same dvc.lock as a sequential one.
"""

from __future__ import annotations

import heapq
from collections.abc import Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

from kiss_imu.errors import ReproError
from kiss_imu.repro.job import Job, JobResult


class State(Enum):
    PENDING = "pending"        # upstream not settled yet
    QUEUED = "queued"          # stale, waiting for a free slot
    RUNNING = "running"
    RECORDED = "recorded"      # outputs committed to the cache; dvc.lock entry still to write
    DONE = "done"              # recorded and in dvc.lock
    UNCHANGED = "unchanged"    # not stale: nothing to do
    FAILED = "failed"
    BLOCKED = "blocked"        # not run: an upstream stage failed


# Downstream may start once its upstream is in one of these.
_USABLE = {State.RECORDED, State.DONE, State.UNCHANGED}
# The dvc.lock cursor may pass these (RECORDED is written first).
_SETTLED = {State.DONE, State.UNCHANGED, State.FAILED, State.BLOCKED}


class Recorder(Protocol):
    def is_stale(self, stage: str) -> bool: ...
    def prepare(self, stage: str) -> Job | None:
        """Remove the stage's stale outputs; the job to run, or None when nothing needs running
        (restored from the run cache, or a stage without a command)."""
    def record(self, stage: str) -> None:
        """Hash the stage's outputs and commit them to the cache."""
    def write_lock(self, stage: str) -> None:
        """Write the stage's dvc.lock entry."""


class Executor(Protocol):
    slots: int | None          # most jobs at once; None: as many as are ready
    def submit(self, job: Job) -> Future[JobResult]: ...
    def cancel(self) -> None: ...


class Progress(Protocol):
    def emit(self, event: str, stage: str, detail: str = "") -> None: ...


@dataclass
class Outcome:
    state: State
    seconds: float | None = None
    message: str = ""
    log: str | None = None
    max_rss_mb: float | None = None
    cpu_seconds: float | None = None
    host: str | None = None


class Scheduler:
    def __init__(self, order: Sequence[str], upstream: Mapping[str, Sequence[str]],
                 recorder: Recorder, executor: Executor, progress: Progress):
        self.order = list(order)
        self._index = {name: i for i, name in enumerate(self.order)}
        self.upstream = {name: [u for u in upstream.get(name, ()) if u in self._index] for name in self.order}
        self.downstream: dict[str, list[str]] = {name: [] for name in self.order}
        for name, ups in self.upstream.items():
            for u in ups:
                if self._index[u] > self._index[name]:
                    raise ReproError(f"plan order puts {name} before its upstream stage {u}; expected a "
                                     "topological order")
                self.downstream[u].append(name)
        self.recorder, self.executor, self.progress = recorder, executor, progress
        self.outcomes = {name: Outcome(State.PENDING) for name in self.order}
        self._waiting = {name: len(ups) for name, ups in self.upstream.items()}
        self._ready = [(self._index[n], n) for n in self.order if self._waiting[n] == 0]
        heapq.heapify(self._ready)
        self._queue: list[tuple[int, str]] = []
        self._running: dict[Future, str] = {}
        self._cursor = 0

    # -- main loop ---------------------------------------------------------------------------
    def run(self) -> dict[str, Outcome]:
        try:
            self._advance()
            while self._running:
                finished, _ = wait(list(self._running), return_when=FIRST_COMPLETED)
                for fut in sorted(finished, key=lambda f: self._index[self._running[f]]):
                    self._finish(self._running.pop(fut), fut)
                self._advance()
        except BaseException as exc:
            # Interrupted (or DVC failed to write dvc.lock): stop what runs, keep what is recorded.
            self.executor.cancel()
            why = "interrupted" if isinstance(exc, KeyboardInterrupt) else f"the run stopped: {exc}"
            for name in self._running.values():
                self._fail(name, why)
            self._running.clear()
            if not isinstance(exc, ReproError):
                self._write_locks(skip_holes=True)
            raise
        return self.outcomes

    def _advance(self) -> None:
        while True:
            if self._ready:
                self._consider(heapq.heappop(self._ready)[1])
            elif self._queue and (self.executor.slots is None or len(self._running) < self.executor.slots):
                self._dispatch(heapq.heappop(self._queue)[1])
            else:
                break
        self._write_locks()

    # -- one stage's life ----------------------------------------------------------------------
    def _consider(self, name: str) -> None:
        try:
            stale = self.recorder.is_stale(name)
        except Exception as exc:  # noqa: BLE001 - DVC's errors are many; the stage is named below
            self._fail(name, f"DVC could not tell whether it is stale: {exc}")
            return
        if not stale:
            self.outcomes[name].state = State.UNCHANGED
            self.progress.emit("unchanged", name)
            self._release(name)
            return
        self.outcomes[name].state = State.QUEUED
        heapq.heappush(self._queue, (self._index[name], name))

    def _dispatch(self, name: str) -> None:
        try:
            job = self.recorder.prepare(name)
        except Exception as exc:  # noqa: BLE001
            self._fail(name, f"preparing it failed: {exc}")
            return
        if job is None:
            self.progress.emit("restored", name, "(from the run cache, or no command)")
            self._record(name)
            return
        self.outcomes[name].state = State.RUNNING
        self.outcomes[name].log = job.log
        self._running[self.executor.submit(job)] = name
        self.progress.emit("start", name, f"({len(self._running)} in flight)")

    def _finish(self, name: str, fut: Future) -> None:
        out = self.outcomes[name]
        try:
            res: JobResult = fut.result()
        except Exception as exc:  # noqa: BLE001 - a lost worker, a cancelled task
            self._fail(name, f"its task did not complete: {exc}")
            return
        out.seconds, out.max_rss_mb, out.cpu_seconds, out.host = res.seconds, res.max_rss_mb, res.cpu_seconds, res.host
        if res.returncode != 0:
            self._fail(name, f"its command exited with status {res.returncode} after {res.seconds:.1f} s")
            return
        self._record(name)

    def _record(self, name: str) -> None:
        try:
            self.recorder.record(name)
        except Exception as exc:  # noqa: BLE001
            self._fail(name, f"DVC could not record its outputs: {exc}")
            return
        out = self.outcomes[name]
        out.state = State.RECORDED
        detail = f"in {out.seconds:.1f} s" if out.seconds is not None else ""
        self.progress.emit("done", name, detail)
        self._release(name)

    def _release(self, name: str) -> None:
        for d in self.downstream[name]:
            self._waiting[d] -= 1
            if self._waiting[d] == 0 and self.outcomes[d].state is State.PENDING:
                heapq.heappush(self._ready, (self._index[d], d))

    def _fail(self, name: str, message: str) -> None:
        out = self.outcomes[name]
        out.state, out.message = State.FAILED, message
        self.progress.emit("failed", name, message + (f"; log: {out.log}" if out.log else ""))
        todo = list(self.downstream[name])
        while todo:
            d = todo.pop()
            if self.outcomes[d].state is State.PENDING:
                self.outcomes[d].state = State.BLOCKED
                self.outcomes[d].message = f"not run: upstream {name} failed"
                self.progress.emit("blocked", d, f"(upstream {name} failed)")
                todo.extend(self.downstream[d])

    def _write_locks(self, skip_holes: bool = False) -> None:
        """Write recorded stages' dvc.lock entries in plan order, up to the first unsettled stage
        (past it too when the run is being abandoned: then order matters less than keeping work)."""
        while self._cursor < len(self.order):
            name = self.order[self._cursor]
            out = self.outcomes[name]
            if out.state is State.RECORDED:
                try:
                    self.recorder.write_lock(name)
                except Exception as exc:
                    raise ReproError(f"{name}: DVC could not write its dvc.lock entry: {exc}") from exc
                out.state = State.DONE
            elif out.state not in _SETTLED and not skip_holes:
                return
            self._cursor += 1
