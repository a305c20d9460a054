"""``target``: an intensity a hologram is designed to form."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from labflow.records.base import RecordKind, StoredArray


@dataclass(frozen=True)
class Target(RecordKind):
    """A target image.

    Attributes
    ----------
    description
        What it shows.
    source
        The file it was read from (``filename``, ``sha256``, ``format``; other keys allowed).
    extra
        Free-form notes.
    """

    KIND: ClassVar[str] = "target"

    description: str
    source: Mapping[str, Any] | None = None
    extra: Mapping[str, Any] | None = None

    @property
    def intensity(self) -> StoredArray:
        """The target intensity, (H, W) or (channel, H, W)."""
        return self.array("intensity")
