"""A report section that cannot be drawn says so, and the rest of the report still builds."""

from __future__ import annotations

import logging
from collections.abc import Callable

from kiss_imu.report.html import missing
from kiss_imu.report.inputs import LOAD_ERRORS

log = logging.getLogger(__name__)

__all__ = ["guard"]


def guard(what: str, fn: Callable[[], str]) -> str:
    """fn(), or a note naming `what` and the error where its inputs are missing or malformed."""
    try:
        return fn()
    except LOAD_ERRORS + (ArithmeticError, IndexError) as exc:
        log.warning("report: %s failed: %s", what, exc)
        return missing(what, f"{type(exc).__name__}: {exc}")
