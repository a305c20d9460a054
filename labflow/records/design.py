"""``design``: a surface relief to be made, and the settings the design recipes record with it."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from labflow.records.base import RecordKind, StoredArray, from_fields, to_json


@dataclass(frozen=True)
class CheckpointState:
    """Where an unfinished design stands: ``step`` of ``steps``, and the settings it resumes under."""

    step: int
    steps: int
    config: Mapping[str, Any]


@dataclass(frozen=True)
class HologramSettings:
    """What ``design.hologram`` records of a design in its ``extra`` (SI units).

    Attributes
    ----------
    optic
        What the heights describe (the recipe's ``optic`` parameter).
    litho_model
        Label of the litho model the design was optimised through.
    target_sha256
        Digest of the target intensity (float32 bytes).
    levels
        Number of writable depth levels.
    max_height_m, simulation_pitch_m, distance_m
        Tallest height, simulation pitch and propagation distance, metres.
    propagation
        The propagator's name.
    """

    optic: str
    litho_model: str
    target_sha256: str
    levels: int
    max_height_m: float
    simulation_pitch_m: float
    distance_m: float
    propagation: str

    def to_extra(self) -> dict[str, Any]:
        """The settings as the design's ``extra`` object."""
        return dict(to_json(self))


@dataclass(frozen=True)
class ImagingSettings:
    """What ``design.imaging`` records of a design in its ``extra`` (SI units).

    Attributes
    ----------
    optic, litho_model, levels, max_height_m, simulation_pitch_m
        As :class:`HologramSettings`.
    focal_length_m, aperture_m
        Focal length and aperture diameter, metres.
    aperture_shape
        ``"circle"`` or ``"square"``.
    channels
        Names of the colour channels the PSF is scored in.
    sensor_pitch_m
        Sensor pixel pitch, metres.
    sensor_px
        Size of the scored PSF window, sensor pixels.
    """

    optic: str
    litho_model: str
    levels: int
    max_height_m: float
    simulation_pitch_m: float
    focal_length_m: float
    aperture_m: float
    aperture_shape: str
    channels: tuple[str, ...]
    sensor_pitch_m: float
    sensor_px: int

    def to_extra(self) -> dict[str, Any]:
        """The settings as the design's ``extra`` object."""
        return dict(to_json(self))


@dataclass(frozen=True)
class Design(RecordKind):
    """A design: heights (or depths) on the design grid, with what it was made for.

    Attributes
    ----------
    pitch_m
        Sample spacing (dy, dx) of the array ``height``, metres (written from this field,
        checked equal on read).
    wavelengths_m
        Design wavelengths, metres.
    polarity
        ``"depth"`` or ``"height"``.
    description, method, material
        A note, the recipe or algorithm, the material preset or calibration it was designed in.
    extra
        Settings of the method (:class:`HologramSettings`, :class:`ImagingSettings` for the two Adam
        designs) and free-form notes.
    metrics
        Figures of merit (``psnr_db``, ``loss``, ...).
    checkpoint
        Present on an unfinished design.
    """

    KIND: ClassVar[str] = "design"
    GRIDS: ClassVar[Mapping[str, str]] = {"height": "pitch_m"}

    pitch_m: tuple[float, float]
    wavelengths_m: tuple[float, ...]
    polarity: str
    description: str | None = None
    method: str | None = None
    material: str | None = None
    extra: Mapping[str, Any] | None = None
    metrics: Mapping[str, Any] | None = None
    checkpoint: CheckpointState | None = None

    @property
    def height(self) -> StoredArray:
        """Heights (or depths, see :attr:`polarity`), metres."""
        return self.array("height")

    def hologram_settings(self) -> HologramSettings:
        """The ``design.hologram`` settings held in :attr:`extra`."""
        return from_fields(HologramSettings, self.extra or {})

    def imaging_settings(self) -> ImagingSettings:
        """The ``design.imaging`` settings held in :attr:`extra`."""
        return from_fields(ImagingSettings, self.extra or {})
