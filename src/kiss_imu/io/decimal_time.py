"""Exact decimal time stamps: text in some unit -> int64 nanoseconds.

float64 holds only ~16 digits, so an epoch stamp in seconds loses its nanoseconds and one in
nanoseconds its last units; the text is parsed as a decimal instead.
"""

from __future__ import annotations

import re
from decimal import ROUND_HALF_EVEN, Decimal

# Digits with an optional fraction and exponent: what trajectory files hold. Stricter than
# Decimal() itself, which also takes "nan", "inf" and digit separators ("3_0.5").
_NUMBER = re.compile(r"[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?")


def decimal_to_ns(text: str, unit_ns: int = 1_000_000_000) -> int:
    """`text` in units of `unit_ns` nanoseconds, rounded to the nearest ns (ties to even).

    ValueError names the text when it is not a plain decimal number."""
    s = str(text).strip()
    if not _NUMBER.fullmatch(s):
        raise ValueError(f"{text!r} is not a decimal number")
    return int((Decimal(s) * unit_ns).to_integral_value(rounding=ROUND_HALF_EVEN))
