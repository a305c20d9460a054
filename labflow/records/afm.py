"""``afm_scan`` and ``afm_source``: AFM channels on their grid, and the vendor files they came from."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

from labflow.errors import InputError
from labflow.records.base import RecordKind, StoredArray
from labflow.records.common import Source

if TYPE_CHECKING:
    import numpy as np


@dataclass(frozen=True)
class AfmScan(RecordKind):
    """One AFM channel on its grid.

    Attributes
    ----------
    pitch_m
        Sample spacing (dy, dx), metres; also the pitch of the data array and of ``valid``
        (checked equal on read).
    channel
        The vendor's channel name.
    z_unit
        Unit of the channel as stored (heights: ``"m"``).
    source
        The vendor file.
    quantity
        What the channel measures; names the data array (``height`` where absent).
    pitch_convention, direction, instrument, levelling, extra
        As the reader and the levelling give them.
    registration
        For a scan resampled onto a layout: layout id, matrix, correlation (``ncc``), residual.
    """

    KIND: ClassVar[str] = "afm_scan"

    pitch_m: tuple[float, float]
    channel: str
    z_unit: str
    source: Source
    pitch_convention: str | None = None
    quantity: str | None = None
    direction: str | None = None
    instrument: Mapping[str, Any] | None = None
    levelling: tuple[Mapping[str, Any], ...] | None = None
    extra: Mapping[str, Any] | None = None
    registration: Mapping[str, Any] | None = None

    @property
    def measures(self) -> str:
        """What the channel measures (``height`` where the record does not say)."""
        return self.quantity or "height"

    def _data_name(self) -> str:
        """The data array's name: the quantity's, or ``height`` in a schema v1 record (v1 kept every
        channel there)."""
        rec = self.__dict__.get("_record")
        if rec is not None and self.measures not in rec.arrays and "height" in rec.arrays:
            return "height"
        return self.measures

    def grids(self) -> Mapping[str, str]:
        return {self._data_name(): "pitch_m", "valid": "pitch_m"}

    @property
    def data(self) -> StoredArray:
        """The channel's values, in :attr:`z_unit`."""
        return self.array(self._data_name())

    @property
    def valid(self) -> StoredArray:
        """Where the channel holds a measurement (a registered scan's footprint), booleans."""
        return self.array("valid")

    def require_height(self, what: str) -> StoredArray:
        """The heights (metres) of a scan that holds them; ``what`` names the step for the message.

        Raises
        ------
        InputError
            For a channel of another quantity or unit.
        """
        if self.measures != "height" or self.z_unit != "m":
            raise InputError(f"{self.record.ref} holds {self.channel} ({self.measures}) in {self.z_unit}; "
                             f"{what}")
        return self.array("height")

    @property
    def layout_sign(self) -> int:
        """The sign that turns this registered scan's heights into its layout's sense: −1 for a scan
        registered with polarity −1 (the resist master, whose pits are the written depth), else +1
        (a registration stored before polarity was recorded counts as +1).

        Raises
        ------
        InputError
            For a scan not registered to a layout.
        """
        if not self.registration:
            raise InputError(f"{self.record.ref} is not registered to a layout; run `labflow afm register` "
                             f"first")
        return -1 if self.registration.get("polarity", 1) < 0 else 1

    def layout_heights(self) -> np.ndarray:
        """The registered heights in the layout's sense, metres: the stored ``height`` array times
        :attr:`layout_sign` (its dtype kept)."""
        return self.layout_sign * self.array("height").read()


@dataclass(frozen=True)
class AfmSource(RecordKind):
    """A vendor AFM file kept byte for byte.

    Attributes
    ----------
    filename, sha256, size_bytes, format
        The file's name, digest (equal to that of the array ``file``), size in bytes and reader.
    extra
        Free-form notes.
    """

    KIND: ClassVar[str] = "afm_source"

    filename: str
    sha256: str
    size_bytes: int
    format: str
    extra: Mapping[str, Any] | None = None

    @property
    def file(self) -> StoredArray:
        """The file's bytes (uint8)."""
        return self.array("file")
