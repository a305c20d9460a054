"""``dataset``: pairs of layout crops and measured heights that train a litho model."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from labflow.records.base import RecordKind, StoredArray


@dataclass(frozen=True)
class Dataset(RecordKind):
    """Training pairs: ``inputs`` on the input grid, ``targets`` (heights, m) on the output grid.

    Attributes
    ----------
    input_pitch_m, output_pitch_m
        Sample spacing (dy, dx) of the inputs and of the targets, metres (also the pitch of the
        two arrays where they state one; checked equal on read).
    pairs
        One object per pair: where it was cut from (scan, layout, crop, split).
    extra
        Free-form notes.
    """

    KIND: ClassVar[str] = "dataset"
    GRIDS: ClassVar[Mapping[str, str]] = {"inputs": "input_pitch_m", "targets": "output_pitch_m"}

    input_pitch_m: tuple[float, float]
    output_pitch_m: tuple[float, float]
    pairs: tuple[Mapping[str, Any], ...]
    extra: Mapping[str, Any] | None = None

    @property
    def inputs(self) -> StoredArray:
        """Layout crops (N, h, w)."""
        return self.array("inputs")

    @property
    def targets(self) -> StoredArray:
        """Measured heights (N, rh, rw), metres."""
        return self.array("targets")
