"""Lengths as people type them at the command line: a number with an explicit unit."""

from __future__ import annotations

import math
import re
from decimal import Decimal

from labflow.errors import InputError

_LENGTH = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(m|mm|um|µm|μm|nm|pm)\s*$")
_EXPONENT = {"m": 0, "mm": -3, "um": -6, "µm": -6, "μm": -6, "nm": -9, "pm": -12}


def parse_length(text: str, what: str = "length") -> float:
    """``"100nm"``, ``"0.1 um"``, ``"2e-6 m"`` to metres; a bare number is refused.

    Raises
    ------
    InputError
        When the unit is missing or unknown, naming ``what`` and the accepted units.
    """
    m = _LENGTH.match(text)
    if not m:
        raise InputError(f"{what} {text!r} needs a number with a unit: m, mm, um (µm), nm or pm, "
                         f"e.g. 100nm")
    # in decimal, so that 100nm is exactly the float 1e-07
    exact = Decimal(m.group(1)).scaleb(_EXPONENT[m.group(2)])
    value = float(exact)
    if not math.isfinite(value) or (value == 0 and exact != 0):
        raise InputError(f"{what} {text!r} is out of range: it must be a finite length a float can "
                         f"hold (about 1e-300 m to 1e300 m)")
    return value
