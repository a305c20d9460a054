"""What a record page offers besides bundles: a ``report`` record's stored page, and the package a
``handoff`` record describes (its files and manifest, zipped).

A handoff record names its package folder and lists each file with its size and sha256, and the
manifest's sha256; the folder lies outside the store, where ``labflow handoff export`` wrote it.
A record may have come from elsewhere (a push), so nothing it names is trusted: a listed path must
stay inside the folder (no absolute path, no ``..``, no link), and each file is sent only when the
bytes read, as they are zipped, have the size and sha256 the record lists.
"""

from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path, PurePosixPath

import numpy as np

from labflow.errors import IntegrityError, NotFoundError, reason
from labflow.records import Handoff
from labflow.store.record import Record

MANIFEST = "manifest.json"
BLOCK = 1 << 22
# a stored report page is shown as it was made (its images are data: URIs, its styles inline), but in a
# sandbox of its own origin: its scripts cannot read this server's pages nor send anything anywhere
REPORT_POLICY = ("sandbox allow-scripts; default-src 'none'; img-src data:; style-src 'unsafe-inline'; "
                 "script-src 'unsafe-inline'; font-src data:")


def report_page(rec: Record) -> bytes:
    """The HTML page (UTF-8 bytes) a ``report`` record stores in its array ``html``.

    Raises
    ------
    NotFoundError
        When the record is not a report with a page.
    """
    info = rec.arrays.get("html")
    if rec.kind != "report" or info is None or len(info.shape) != 1 or np.dtype(info.dtype) != np.uint8:
        raise NotFoundError(f"{rec.ref} is not a report with a stored page (an array html of bytes)")
    return rec.read("html").tobytes()


def _listed(rec: Record) -> list[tuple[str, str, int | None]]:
    """``(path in the package, sha256, bytes or None)`` of the manifest and each file the record lists."""
    handoff = Handoff.from_record(rec)
    files: list[tuple[str, str, int | None]] = [(MANIFEST, handoff.manifest_sha256, None)]
    files += [(f.path, f.sha256, f.bytes) for f in handoff.files]
    for rel, _, _ in files:
        parts = PurePosixPath(rel).parts
        if not parts or rel.startswith("/") or "\\" in rel or any(p in ("..", ".") for p in parts) \
                or "\x00" in rel:
            raise IntegrityError(f"{rec.ref} lists a package file {rel[:80]!r} outside its package; "
                                 f"nothing was sent")
    return files


def _package_file(rec: Record, folder: Path, rel: str) -> Path:
    path = folder.joinpath(*PurePosixPath(rel).parts)
    here = folder
    for part in PurePosixPath(rel).parts:  # no link anywhere on the way
        here = here / part
        if here.is_symlink():
            raise IntegrityError(f"{rel} in the package of {rec.ref} ({folder}) is a link; nothing was sent")
    if not path.is_file():
        raise NotFoundError(f"the package of {rec.ref} is not whole at {folder} on this machine ({rel} is "
                            f"missing): it lies where `labflow handoff export` wrote it")
    return path


def _copy_checked(rec: Record, path: Path, rel: str, digest: str, size: int | None, out: zipfile.ZipFile,
                  name: str) -> None:
    """Copy ``path`` into ``out`` as ``name``, hashing what is read; refuse a size or sha256 not listed."""
    h, n = hashlib.sha256(), 0
    with open(path, "rb") as f, out.open(name, "w", force_zip64=True) as dest:
        while block := f.read(BLOCK):
            h.update(block)
            n += len(block)
            dest.write(block)
    if h.hexdigest() != digest or (size is not None and n != size):
        raise IntegrityError(f"{rel} in the package of {rec.ref} ({path.parent}) is not the file the record "
                             f"lists ({n} bytes, sha256 {h.hexdigest()[:12]}, listed "
                             f"{size if size is not None else '?'} bytes, {digest[:12]}): it changed since "
                             f"the package was made; nothing was sent")


def manifest(rec: Record) -> bytes:
    """The manifest of a ``handoff`` record's package, checked against the record's ``manifest_sha256``."""
    _require_handoff(rec)
    handoff = Handoff.from_record(rec)
    folder = Path(handoff.package)
    data = _package_file(rec, folder, MANIFEST).read_bytes()
    if hashlib.sha256(data).hexdigest() != handoff.manifest_sha256:
        raise IntegrityError(f"the manifest of the package of {rec.ref} ({folder}) is not the one the record "
                             f"lists: it changed since the package was made; nothing was sent")
    return data


def _require_handoff(rec: Record) -> None:
    if rec.kind != "handoff":
        raise NotFoundError(f"{rec.ref} is not a handoff record (it has no package)")


def package_zip(rec: Record, dest: Path) -> str:
    """Zip the package of a ``handoff`` record (its manifest and files, under a folder named as the
    record) into ``dest``, each file checked as it is read. Returns the name to download it as.

    Raises
    ------
    NotFoundError
        When the record is no handoff record, or its package is not (whole) on this machine.
    IntegrityError
        When the record lists a path outside its package, a file is a link, or a file's size or
        sha256 is not the record's. ``dest`` is then left incomplete, for the caller to delete.
    """
    _require_handoff(rec)
    folder = Path(Handoff.from_record(rec).package)
    files = _listed(rec)
    paths = [_package_file(rec, folder, rel) for rel, _, _ in files]  # all there, before any is read
    try:
        with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as out:
            for (rel, digest, size), path in zip(files, paths):
                _copy_checked(rec, path, rel, digest, size, out, f"{rec.name}/{rel}")
    except OSError as e:
        raise IntegrityError(f"reading the package of {rec.ref} at {folder} failed: {reason(e)}; "
                             f"nothing was sent") from e
    return f"handoff-{rec.name}-v{rec.version}.zip"
