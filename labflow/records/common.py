"""Small objects several record kinds hold: the outside file a record was read from."""

from __future__ import annotations

from dataclasses import dataclass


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
