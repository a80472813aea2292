"""What every stage script shares: logging, params loading, clean error exits."""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable

from kiss_imu.cpu_paths import pin_cpu_paths

# Before numpy, scipy or torch loads (every stage script imports this module first): the same
# SIMD kernels on every x86 machine, so the same bytes (kiss_imu/cpu_paths.py).
PINNED = pin_cpu_paths()

from kiss_imu.config import Params, load_params
from kiss_imu.errors import KissImuError, ParamsError
from kiss_imu.io.artifacts import write_json

import layout

log = logging.getLogger("kiss_imu.stage")

# Scripts whose file name differs from their DVC stage name (select.py would shadow a module).
SCRIPT_STAGES = {"select_labels": "select"}


def one_key(argv: list[str], choices, what: str) -> str:
    """The stage's single argument, checked against the params keys it must name."""
    choices = sorted(choices)
    if len(argv) != 1 or argv[0] not in choices:
        raise ParamsError(f"expected one argument KEY, one of {what} {choices}; got {argv}")
    return argv[0]


def imu_noise(params: Params, seq: str):
    """The noise model of the sequence's dataset (warned when the dataset names none)."""
    from kiss_imu.information import ImuNoise

    ds = params.datasets[params.sequences[seq].dataset]
    if "imu_noise" not in ds.model_fields_set:
        log.warning("datasets.%s names no imu_noise: using a generic MEMS unit's (conf/dataset/*.yaml show how "
                    "to give your unit's datasheet or Allan-variance values)", params.sequences[seq].dataset)
    return ImuNoise.from_params(ds.imu_noise)


def run(main: Callable[[Params, list[str]], None]) -> None:
    """Run `main(params, argv)`; a KissImuError exits with status 2 and its message, no traceback."""
    logging.basicConfig(level=os.environ.get("KISS_IMU_LOG", "INFO"),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    name = os.path.basename(sys.argv[0]).removesuffix(".py")
    name = SCRIPT_STAGES.get(name, name)
    start = time.perf_counter()
    try:
        params = load_params(layout.ROOT / "params.yaml")
        main(params, sys.argv[1:])
    except KissImuError as exc:
        print(f"error: {name} {' '.join(sys.argv[1:])}: {exc}", file=sys.stderr)
        sys.exit(2)
    elapsed = time.perf_counter() - start
    log.info("%s %s done in %.1f s", name, " ".join(sys.argv[1:]), elapsed)
    # Timings stay out of the artifacts (they would break byte-identical outputs); the
    # report reads these untracked side files.
    tag = f"{name}@{'-'.join(sys.argv[1:])}" if len(sys.argv) > 1 else name
    write_json({"stage": tag, "seconds": round(elapsed, 3)}, layout.REPORTS / "timings" / f"{tag}.json")
