"""The scheduler of `kiss-imu repro` with a fake DVC and a thread pool: order, failures, locks."""

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from kiss_imu.errors import ReproError
from kiss_imu.repro.job import Job, JobResult
from kiss_imu.repro.schedule import Scheduler, State

# a -> b, c -> d, (b, d) -> e ; f alone. Plan order as DVC gives it: upstream first.
ORDER = ["a", "b", "c", "d", "e", "f"]
UPSTREAM = {"b": ["a"], "d": ["c"], "e": ["b", "d"]}


class FakeRecorder:
    def __init__(self, stale=None, fail_record=()):
        self.stale = set(ORDER if stale is None else stale)
        self.fail_record = set(fail_record)
        self.events: list[tuple[str, str]] = []
        self._lock = threading.Lock()

    def _log(self, what, stage):
        with self._lock:
            self.events.append((what, stage))

    def is_stale(self, stage):
        return stage in self.stale

    def prepare(self, stage):
        self._log("prepare", stage)
        return Job(stage, ("true",), ".", {}, f"/nonexistent/{stage}.log")

    def record(self, stage):
        if stage in self.fail_record:
            raise RuntimeError(f"output of {stage} does not exist")
        self._log("record", stage)

    def write_lock(self, stage):
        self._log("lock", stage)

    def of(self, what):
        return [s for w, s in self.events if w == what]


class FakeExecutor:
    """Each job sleeps its stage's duration and exits with its stage's code."""

    def __init__(self, slots, seconds=None, codes=None):
        self.slots, self.seconds, self.codes = slots, seconds or {}, codes or {}
        self._pool = ThreadPoolExecutor(max_workers=8)
        self.finished: list[str] = []

    def submit(self, job):
        def work():
            time.sleep(self.seconds.get(job.stage, 0.0))
            self.finished.append(job.stage)
            return JobResult(job.stage, self.codes.get(job.stage, 0), 0.01, 1.0, 0.01, "here")
        return self._pool.submit(work)

    def cancel(self):
        pass


class Quiet:
    def __init__(self):
        self.lines = []

    def emit(self, event, stage, detail=""):
        self.lines.append((event, stage))


def _run(recorder, executor):
    progress = Quiet()
    outcomes = Scheduler(ORDER, UPSTREAM, recorder, executor, progress).run()
    return {k: o.state for k, o in outcomes.items()}, outcomes, progress


def test_failure_blocks_descendants_and_independent_stages_finish():
    rec = FakeRecorder()
    states, outcomes, progress = _run(rec, FakeExecutor(slots=2, codes={"a": 3}))
    assert states == {"a": State.FAILED, "b": State.BLOCKED, "e": State.BLOCKED,
                      "c": State.DONE, "d": State.DONE, "f": State.DONE}
    assert "exited with status 3" in outcomes["a"].message
    assert outcomes["e"].message == "not run: upstream a failed"
    assert "b" not in rec.of("prepare") and "e" not in rec.of("prepare")
    assert sorted(rec.of("record")) == rec.of("lock") == ["c", "d", "f"]
    assert ("failed", "a") in progress.lines and ("blocked", "e") in progress.lines


def test_lock_entries_follow_plan_order_whatever_finishes_first():
    # c and f finish long before a, so a sequential writer would see another order.
    rec = FakeRecorder()
    ex = FakeExecutor(slots=3, seconds={"a": 0.3})
    states, _, _ = _run(rec, ex)
    assert set(states.values()) == {State.DONE}
    assert ex.finished.index("c") < ex.finished.index("a")
    assert rec.of("lock") == ORDER


def test_downstream_starts_only_after_its_upstream_is_recorded():
    rec = FakeRecorder()
    _run(rec, FakeExecutor(slots=None, seconds={"a": 0.1, "c": 0.2}))
    for stage, ups in UPSTREAM.items():
        for u in ups:
            assert rec.events.index(("record", u)) < rec.events.index(("prepare", stage)), (u, stage)


def test_unchanged_stages_are_not_run_and_release_downstream():
    rec = FakeRecorder(stale={"b", "e"})
    states, _, _ = _run(rec, FakeExecutor(slots=1))
    assert rec.of("prepare") == ["b", "e"]
    assert states["a"] is State.UNCHANGED and states["e"] is State.DONE
    assert rec.of("lock") == ["b", "e"]


def test_a_stage_dvc_cannot_record_counts_as_failed():
    rec = FakeRecorder(fail_record={"c"})
    states, outcomes, _ = _run(rec, FakeExecutor(slots=2))
    assert states["c"] is State.FAILED and states["d"] is State.BLOCKED and states["e"] is State.BLOCKED
    assert "DVC could not record its outputs: output of c does not exist" in outcomes["c"].message
    assert "c" not in rec.of("lock") and states["b"] is State.DONE


def test_a_plan_that_is_not_topological_is_refused():
    with pytest.raises(ReproError, match="plan order puts b before its upstream stage a"):
        Scheduler(["b", "a"], {"b": ["a"]}, FakeRecorder(), FakeExecutor(slots=1), Quiet())
