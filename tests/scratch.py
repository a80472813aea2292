"""A scratch copy of the project (tracked and untracked-not-ignored files, a fresh git repo) and a
runner for its commands, for tests that run DVC or the CLI the way a user does."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.lower().startswith("kiss_icp_")}
    env["PATH"] = f"{BIN}:{env.get('PATH', '')}"
    env["DVC_NO_ANALYTICS"] = "1"
    return env


def run(cmd, cwd, timeout=900, ok=True):
    """Run `cmd` in `cwd` with the venv first on PATH; assert success (unless ok=False); stdout + stderr."""
    res = subprocess.run([str(c) for c in cmd], cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout)
    if ok:
        assert res.returncode == 0, f"{' '.join(map(str, cmd))} failed:\n{res.stdout[-4000:]}\n{res.stderr[-4000:]}"
    return res.stdout + res.stderr if ok else res


class Background:
    """`cmd` started in `cwd` as run() would run it, without waiting: wait() asserts its success."""

    def __init__(self, cmd, cwd, log: Path, timeout=900):
        self.cmd, self.cwd, self.log = " ".join(map(str, cmd)), Path(cwd), Path(log)
        self.deadline = time.monotonic() + timeout
        self._out = open(self.log, "w")
        # Its own process group, so that stop() also ends the stages it started.
        self.proc = subprocess.Popen([str(c) for c in cmd], cwd=cwd, env=_env(), stdout=self._out,
                                     stderr=subprocess.STDOUT, start_new_session=True)

    def wait(self) -> str:
        """Block until the command ends (at most `timeout` after its start); assert success; its output."""
        try:
            rc = self.proc.wait(max(self.deadline - time.monotonic(), 0))
        except subprocess.TimeoutExpired:
            self.stop()
            raise
        self._out.close()
        out = self.log.read_text()
        assert rc == 0, f"{self.cmd} failed:\n{out[-8000:]}"
        return out

    def stop(self):
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        self._out.close()


def copy_project(dst: Path, drop=("dvc.lock",)) -> Path:
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        src = ROOT / f
        if src.is_file():
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f)
    for p in drop:
        (dst / p).unlink(missing_ok=True)
    run(["git", "init", "-q"], dst)
    run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "add", "-A"], dst)
    run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init"], dst)
    return dst
