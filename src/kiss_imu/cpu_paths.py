"""Pin the numeric libraries' CPU code paths, so that artifacts are byte-identical across x86 machines.

numpy, OpenBLAS (inside the numpy and scipy wheels), MKL and oneDNN (inside torch) pick their SIMD
kernels when they load, from the CPU they find, and AVX-512 kernels round differently from AVX2 ones.
Measured (docs/architecture.md, "Determinism across machines"): on an AVX-512 machine the simulator's
bags and every artifact up to the icp, gmm and motion stages differed from the committed dvc.lock's,
written on another machine; with numpy's AVX-512 targets disabled they are the lock's byte for byte.

Every stage therefore pins them before numpy loads, through the variables each library reads when
it loads: numpy's dispatch and OpenBLAS at the x86-64-v3 level (AVX2 + FMA), oneDNN at AVX2, and
MKL in its COMPATIBLE mode, the one Intel documents to give the same results on every x86 CPU,
Intel's and others' (its AVX2 mode is Intel's only: on this machine's AMD CPU it reads as MKL's
default). A variable already set is left as the user set it. On a CPU without AVX2, or not x86,
nothing is set: there the kernels differ anyway, and Haswell kernels on OpenBLAS would stop the
process on an illegal instruction.
"""

from __future__ import annotations

import logging
import os
import platform
import sys
from collections.abc import MutableMapping
from pathlib import Path

log = logging.getLogger(__name__)

# What each library reads when it loads, and the value every machine gets.
PINNED_PATHS = {
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",  # numpy's dispatch targets above AVX2
    "OPENBLAS_CORETYPE": "Haswell",  # OpenBLAS's AVX2 kernels (numpy's and scipy's copies)
    "ATEN_CPU_CAPABILITY": "avx2",  # torch's own vectorised kernels
    "ONEDNN_MAX_CPU_ISA": "AVX2",  # oneDNN's JIT kernels (torch's float32 convolutions)
    "MKL_CBWR": "COMPATIBLE",  # MKL (torch's BLAS): the same results on every x86 CPU
}
# Modules that read the variables when they load: after them, pinning comes too late.
_READERS = ("numpy", "scipy", "torch")


def cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> set[str]:
    """The CPU's feature flags (Linux); empty where they cannot be read."""
    try:
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def pin_cpu_paths(environ: MutableMapping[str, str] = os.environ, *, machine: str | None = None,
                  flags: set[str] | None = None) -> dict[str, str]:
    """Set the PINNED_PATHS variables that are not set yet; returns those it set.

    Call it before numpy, scipy or torch is imported (a warning names the ones already loaded, where
    there is still a variable to set: a second call after an earlier one pinned them is silent).
    """
    machine = (machine or platform.machine()).lower()
    flags = cpu_flags() if flags is None else flags
    if machine not in ("x86_64", "amd64") or not {"avx2", "fma"} <= flags:
        return {}
    done = {k: v for k, v in PINNED_PATHS.items() if k not in environ}
    late = [m for m in _READERS if m in sys.modules]
    if done and late and environ is os.environ:
        log.warning("%s already loaded: their CPU code paths are not pinned, so artifacts may differ "
                    "from another machine's in the last bits (import kiss_imu.cpu_paths first)", ", ".join(late))
    environ.update(done)
    return done
