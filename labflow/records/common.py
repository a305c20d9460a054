"""Small objects several record kinds hold: the outside file a record, or each frame of it, was read from."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from labflow.capture.raw import RawFrame


@dataclass(frozen=True)
class Source:
    """The outside file a record was read from.

    Attributes
    ----------
    filename
        The file's name as given (no folder).
    sha256
        Digest of the file's bytes, 64 lower-case hex digits.
    format
        The reader that decoded it, where stated.
    """

    filename: str
    sha256: str
    format: str | None = None


def frame_sources(frames: Sequence[RawFrame]) -> tuple[Source, ...]:
    """The file each RAW frame was read from, in order."""
    return tuple(Source(f.source_name, f.sha256, f.format) for f in frames)
