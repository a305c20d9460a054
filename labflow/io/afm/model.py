"""What an AFM reader returns: channels of physical data on a regular grid, in SI units.

Every vendor module turns the bytes of one file into :class:`AfmChannel` objects; the dispatcher
(:func:`labflow.io.afm.read_afm`) wraps them in an :class:`AfmFile` with the file's hash.

Orientation: ``data[i, j]`` is row ``i`` counted from the *top* of the image as Gwyddion shows it
and column ``j`` counted from the left (fast-scan axis). Vendor formats that store the bottom line
first (Nanoscope, Park, Igor, Nanosurf up-scans) are flipped on reading, as Gwyddion does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from labflow.errors import InputError
from labflow.validate import check_pitch

Direction = Literal["trace", "retrace", "unknown"]
PitchConvention = Literal["size/N", "size/(N-1)"]
PitchSource = Literal["file", "caller"]

_PREFIXES = {
    "y": 1e-24, "z": 1e-21, "a": 1e-18, "f": 1e-15, "p": 1e-12, "n": 1e-9, "u": 1e-6,
    "\u00b5": 1e-6, "\u03bc": 1e-6, "~": 1e-6, "m": 1e-3, "c": 1e-2, "k": 1e3, "M": 1e6,
    "G": 1e9, "T": 1e12,
}
_BASE_UNITS = {"m", "V", "N", "A", "Hz", "deg", "W", "Pa", "s", "K", "rad", "F", "S", "Ohm", ""}
_DEGREE_SPELLINGS = {"\u00b0", "\u00ba", "deg", "degree", "degrees", "\u00c2\u00b0"}


# What a channel may measure (labflow.io.afm.quantity.quantity_of reads it from the vendor's name)
QUANTITIES = ("height", "amplitude", "deflection", "phase", "current", "force", "frequency",
              "other", "unknown")


def si_unit(unit: str) -> tuple[float, str]:
    """Split a unit string into a factor to SI and the SI unit.

    Parameters
    ----------
    unit
        A unit as a file writes it: ``"nm"``, ``"~m"`` (Nanoscope's µm), ``"µm"``, ``"mV"``,
        ``"º"`` (degrees), ``"m"``.

    Returns
    -------
    tuple of (float, str)
        ``(factor, si)`` such that ``value_in_unit * factor`` is in ``si``; a unit that is not
        recognised comes back unchanged with factor 1.

    Examples
    --------
    >>> si_unit("nm")
    (1e-09, 'm')
    >>> si_unit("º")
    (1.0, 'deg')
    """
    unit = unit.strip()
    if unit in _DEGREE_SPELLINGS:
        return 1.0, "deg"
    if unit in _BASE_UNITS:
        return 1.0, unit
    if len(unit) > 1 and unit[0] in _PREFIXES and unit[1:] in _BASE_UNITS:
        return _PREFIXES[unit[0]], unit[1:]
    return 1.0, unit


@dataclass(frozen=True, eq=False)
class AfmChannel:
    """One image channel of an AFM file, in physical units.

    Attributes
    ----------
    name
        The channel's name as the file gives it (``"HeightRetrace"``, ``"Z Height"``).
    data
        Values, float64, shape ``(rows, columns)``; in :attr:`z_unit` (heights in metres).
    z_unit
        SI unit of :attr:`data`: ``"m"``, ``"deg"``, ``"V"``, ``"N"``, ``"A"``, or ``""`` for a
        dimensionless or unstated unit.
    pitch
        ``(dy, dx)``, the distance between neighbouring rows and columns, metres. ``None`` only
        between a vendor reader and :func:`~labflow.io.afm.read_afm`, for a file without lateral
        calibration; a returned :class:`AfmFile` always has a pitch.
    direction
        ``"trace"``, ``"retrace"`` or ``"unknown"`` (fast-scan direction of the recording).
    pitch_convention
        How the file defines the pitch from its scan size: ``"size/N"`` (the size spans N pixels)
        or ``"size/(N-1)"`` (the size spans N-1 intervals between pixel centres). A pitch the
        caller supplies is a sample spacing, so its grid spans N × pitch: ``"size/N"``.
    origin
        ``(y0, x0)`` of the first pixel's centre in the instrument's frame, metres, where the file
        says (a reader converts a format's corner offset to the centre).
    pitch_source
        ``"file"``, or ``"caller"`` where the file has no lateral calibration and the pitch came
        from :func:`~labflow.io.afm.read_afm`'s ``pitch`` argument.
    quantity
        What the channel measures, from the vendor's own channel description: ``"height"`` for
        topography (height, Z sensor, Z piezo), otherwise ``"amplitude"``, ``"deflection"``,
        ``"phase"``, ``"current"``, ``"force"``, ``"frequency"``, ``"other"``, or ``"unknown"``
        where the file does not say. Only ``"height"`` channels are surface heights.
    """

    name: str
    data: np.ndarray
    z_unit: str
    pitch: tuple[float, float] | None
    direction: Direction = "unknown"
    pitch_convention: PitchConvention = "size/N"
    origin: tuple[float, float] | None = None
    pitch_source: PitchSource = "file"
    quantity: str = "unknown"

    def __post_init__(self) -> None:
        if self.quantity not in QUANTITIES:
            raise ValueError(f"AfmChannel quantity {self.quantity!r} is not one of "
                             f"{', '.join(QUANTITIES)}")

    @property
    def size(self) -> tuple[float, float]:
        """Physical extent ``(height, width)`` as rows × dy and columns × dx, metres."""
        rows, cols = self.data.shape
        dy, dx = self.pitch or (float("nan"), float("nan"))
        return rows * dy, cols * dx


@dataclass(frozen=True, eq=False)
class AfmFile:
    """The channels of one AFM file and where they came from.

    Attributes
    ----------
    channels
        The image channels, in file order.
    source_sha256
        SHA-256 of the file's bytes as read (hex); the identity of the measurement.
    format
        Reader that produced it: ``"gwy"``, ``"ibw"``, ``"nanoscope"``, ``"park-tiff"``,
        ``"nid"``, ``"gsf"``, ``"gwyddion-ascii"``, ``"xyz"`` or ``"matrix"``; and
        ``"nanoscope-force-volume"``, ``"jpk-tiff"``, ``"jpk-hdf5"``, ``"nanonis-sxm"``,
        ``"nanonis-3ds"``, ``"wsxm"``, ``"nt-mdt"``, ``"agilent-mi"``, ``"seiko-xqd"``,
        ``"anasys-axz"``.
    instrument_metadata
        Vendor header fields, JSON-serialisable (str, int, float, bool, list, dict only).
    """

    channels: list[AfmChannel]
    source_sha256: str
    format: str
    instrument_metadata: dict = field(default_factory=dict)

    def channel(self, name: str) -> AfmChannel:
        """Return the channel called ``name``; raise :class:`InputError` naming the choices."""
        for ch in self.channels:
            if ch.name == name:
                return ch
        names = ", ".join(repr(c.name) for c in self.channels)
        raise InputError(f"no channel {name!r} in this {self.format} file; it has {names}")


def check_grid(data: np.ndarray, pitch: tuple[float, float] | None, where: str) -> None:
    """Refuse an empty grid or a pitch that is not a pair of finite positive lengths.

    Parameters
    ----------
    data
        The channel's values, 2-D.
    pitch
        ``(dy, dx)`` in metres, or ``None`` where the file has no lateral calibration.
    where
        File name and field, for the message.
    """
    if data.ndim != 2 or min(data.shape) < 1:
        raise InputError(f"{where}: image of shape {data.shape} is empty; the file is damaged")
    if pitch is not None:
        check_pitch(pitch, f"{where}: pixel pitch", "the scan size in the header is damaged")
