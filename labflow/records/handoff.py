"""``handoff``: a writer package exported from a layout and proved against it."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from labflow.records.base import RecordKind


@dataclass(frozen=True)
class PackageFile:
    """One file of a package: its path in the package, format, size in bytes and digest."""

    path: str
    format: str
    bytes: int
    sha256: str


@dataclass(frozen=True)
class Verification:
    """The read-back check of a package: whether it holds, and the verdict in words."""

    ok: bool
    verdict: str


@dataclass(frozen=True)
class Handoff(RecordKind):
    """A writer package.

    Attributes
    ----------
    package
        Absolute path of the package folder when it was written.
    layout_sha256
        Digest of the layout's gray array the files were proved against.
    manifest_sha256
        Digest of the package's manifest.
    files
        The package's files.
    verification
        The read-back check.
    zip
        Path of the zip of the package, or ``None`` (stored as ``null``).
    extra
        Free-form notes.
    """

    KIND: ClassVar[str] = "handoff"
    NULLABLE: ClassVar[frozenset[str]] = frozenset({"zip"})

    package: str
    layout_sha256: str
    manifest_sha256: str
    files: tuple[PackageFile, ...]
    verification: Verification
    zip: str | None = None
    extra: Mapping[str, Any] | None = None
