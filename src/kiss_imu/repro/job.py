"""One stage's command as a job that runs anywhere the workspace is mounted.

Nothing here imports DVC or Ray: the same function runs in a local thread and inside a
Ray task on another node (which only needs this package and the shared file system).
"""

from __future__ import annotations

import os
import socket
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Job:
    stage: str                 # DVC addressing, e.g. icp@wheeled_train
    commands: tuple[str, ...]  # run one after the other, as DVC runs a multi-line cmd
    cwd: str                   # the stage's wdir (absolute)
    env: dict[str, str]        # the driver's environment plus DVC_ROOT / DVC_STAGE
    log: str                   # absolute path of the stage's log (stdout and stderr)


@dataclass(frozen=True)
class JobResult:
    stage: str
    returncode: int
    seconds: float
    max_rss_mb: float          # peak resident memory of the stage's process (its largest child)
    cpu_seconds: float         # user + system time of the stage's processes: cores used = this / seconds
    host: str


def shell_argv(cmd: str, env: dict[str, str]) -> list[str]:
    """The command line DVC would build: the user's $SHELL without its rc files, else /bin/sh."""
    shell = env.get("SHELL") or "/bin/sh"
    name = os.path.basename(shell).lower()
    flags = {"bash": ["--noprofile", "--norc"], "zsh": ["--no-rcs"]}.get(name, [])
    return [shell, *flags, "-c", cmd]


def run_job(job: Job, on_spawn: Callable[[subprocess.Popen], None] | None = None) -> JobResult:
    """Run the job's commands with output to its log; stop at the first non-zero exit."""
    log_path = Path(job.log)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    rc, rss_kb, cpu = 0, 0, 0.0
    with log_path.open("w") as log:
        for cmd in job.commands:
            log.write(f"$ {cmd}\n")
            log.flush()
            # Own session: an interrupted run can end the whole process group of the stage.
            proc = subprocess.Popen(shell_argv(cmd, job.env), cwd=job.cwd, env=job.env, stdout=log,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
            if on_spawn:
                on_spawn(proc)
            # wait4 gives the child's peak memory and CPU time, which docs/scaling.md and the presets rest on.
            _, status, usage = os.wait4(proc.pid, 0)
            proc.returncode = rc = os.waitstatus_to_exitcode(status)
            rss_kb = max(rss_kb, usage.ru_maxrss)
            cpu += usage.ru_utime + usage.ru_stime
            if rc != 0:
                break
    return JobResult(job.stage, rc, time.monotonic() - start, rss_kb / 1024.0, cpu, socket.gethostname())
