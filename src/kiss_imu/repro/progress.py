"""Progress lines of a run: each stage's start, end or failure, with the run's elapsed time."""

from __future__ import annotations

import sys
import time
from collections import Counter
from pathlib import Path
from typing import TextIO

from kiss_imu.repro.schedule import Outcome, State


class Progress:
    def __init__(self, stream: TextIO | None = None):
        self.stream = stream or sys.stdout
        self.start = time.monotonic()

    def elapsed(self) -> float:
        return time.monotonic() - self.start

    def emit(self, event: str, stage: str, detail: str = "") -> None:
        print(f"[{self.elapsed():8.1f} s] {event:<9} {stage} {detail}".rstrip(), file=self.stream, flush=True)


def summary(outcomes: dict[str, Outcome], seconds: float, log_tail: int = 15) -> str:
    """The closing report: counts per state, then each failure with the end of its log."""
    counts = Counter(o.state.value for o in outcomes.values())
    lines = [f"repro: {len(outcomes)} stages in {seconds:.1f} s: "
             + ", ".join(f"{n} {state}" for state, n in sorted(counts.items()))]
    for name, o in outcomes.items():
        if o.state is State.FAILED:
            lines.append(f"failed: {name}: {o.message}" + (f" (log: {o.log})" if o.log else ""))
            if o.log and Path(o.log).exists():
                tail = Path(o.log).read_text(errors="replace").splitlines()[-log_tail:]
                lines.extend(f"    {line}" for line in tail)
        elif o.state is State.BLOCKED:
            lines.append(f"{name}: {o.message}")
    return "\n".join(lines)
