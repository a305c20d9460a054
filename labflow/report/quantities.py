"""Numbers as a reader wants them in a report: a unit a person uses and four significant digits.

A setting named ``*_m`` is a length in metres (labflow's convention): ``1.4237682489411132e-06``
reads ``1.424 µm``, ``0.0025`` reads ``2.5 mm``.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

_LENGTH_UNITS = ((1.0, "m"), (1e-3, "mm"), (1e-6, "µm"), (1e-9, "nm"))


def length_unit(metres: float) -> tuple[float, str]:
    """The largest unit (m, mm, µm, nm) in which ``metres`` is at least 1: (its size in metres, its name)."""
    size = abs(metres)
    return next(((s, u) for s, u in _LENGTH_UNITS if size >= s), _LENGTH_UNITS[-1])


def length_text(metres: float) -> str:
    """A length with the largest unit (m, mm, µm, nm) in which it is at least 1, four digits."""
    scale, unit = length_unit(metres)
    return f"{metres / scale:.4g} {unit}" if metres else "0 m"


def setting_text(key: str, value: object) -> str:
    """A setting's value for a table: lengths (``*_m``) with their unit, other reals to four digits."""
    is_real = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if key.endswith("_m") and is_real:
        return length_text(float(value))  # type: ignore[arg-type]
    if isinstance(value, Sequence) and not isinstance(value, str):
        return ", ".join(setting_text(key, v) for v in value)
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
