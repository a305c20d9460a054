"""``layout``: the gray levels a writer exposes, on the writer's grid."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from labflow.records.base import RecordKind, StoredArray
from labflow.records.common import Source


@dataclass(frozen=True)
class Layout(RecordKind):
    """A layout: integer gray levels 0..L-1 on the writer's grid.

    Attributes
    ----------
    pitch_m
        Sample spacing (dy, dx), metres; also the pitch of the array ``gray``, written from this
        field (:meth:`grid_array`) and checked equal on read.
    levels
        Number of gray levels L.
    polarity
        ``"depth"`` (removed from the resist master) or ``"height"`` (of the replica).
    level_height_m
        Depth (or height) of one level, metres, where the levels are linear.
    writer, description, source, extra
        The writer it is meant for, a note, the file it was imported from, free-form notes.
    """

    KIND: ClassVar[str] = "layout"
    GRIDS: ClassVar[Mapping[str, str]] = {"gray": "pitch_m"}

    pitch_m: tuple[float, float]
    levels: int
    polarity: str
    description: str | None = None
    level_height_m: float | None = None
    writer: str | None = None
    source: Source | None = None
    extra: Mapping[str, Any] | None = None

    @property
    def gray(self) -> StoredArray:
        """The gray levels (units ``"1"``), read whole, by tiles or by region when asked."""
        return self.array("gray")
