"""``simulation``: a simulated field or intensity, and how it was propagated."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from labflow.records.base import RecordKind, StoredArray


@dataclass(frozen=True)
class Simulation(RecordKind):
    """A simulation result.

    Attributes
    ----------
    method
        Propagator and settings.
    wavelengths_m
        Wavelengths, metres, in the order of the leading axis of ``intensity``.
    distance_m
        Propagation distance, metres.
    pitch_m
        Sample spacing (dy, dx) of the output, metres; also the pitch of ``intensity`` where that
        states one (checked equal on read).
    material, checks, extra
        The material, physical checks of the result, free-form notes.
    """

    KIND: ClassVar[str] = "simulation"
    GRIDS: ClassVar[Mapping[str, str]] = {"intensity": "pitch_m"}

    method: str
    wavelengths_m: tuple[float, ...]
    distance_m: float
    pitch_m: tuple[float, float]
    material: str | None = None
    checks: Mapping[str, Any] | None = None
    extra: Mapping[str, Any] | None = None

    @property
    def intensity(self) -> StoredArray:
        """The intensity (``"1"`` or W/m²), (H, W) or (wavelength, H, W)."""
        return self.array("intensity")
