"""A zipped handoff package unpacked as hostile input: its central directory checked before any member.

Checked before extraction: every member a plain file name, given once, neither encrypted nor
compressed other than stored/deflated; every byte of the zip accounted for (local headers and data
back to back from offset 0, then the central directory and its end record, no comment, no data
descriptors: the zip labflow writes); ``manifest.json`` read with a size limit and checked
(:func:`labflow.handoff.manifest.parse_manifest`); every other member listed in the manifest and
every listed file a member, each declaring the size the manifest gives it (itself bounded by the
layout's size). Only then is each member streamed to disk, at most its declared size, its CRC-32
checked by :mod:`zipfile` at its end. A 4 GiB member is thus refused without being read.
"""

from __future__ import annotations

import shutil
import struct
import zipfile
import zlib
from pathlib import Path
from typing import Any

from labflow.errors import InputError
from labflow.handoff.manifest import MAX_MANIFEST_BYTES, max_file_bytes, parse_manifest

MANIFEST = "manifest.json"
MAX_MEMBERS = 64
EOCD = 22  # bytes of the end-of-central-directory record without a comment


def _plain(name: str) -> bool:
    return (bool(name) and not (set(name) & {"/", "\\", "\0"}) and not name.startswith(".")
            and len(name) <= 255)


def _layout_problem(path: Path, infos: list[zipfile.ZipInfo]) -> str | None:
    """Where the zip's bytes are not exactly its members, central directory and end record."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        f.seek(max(size - EOCD, 0))
        end = f.read(EOCD)
        if len(end) != EOCD or end[:4] != b"PK\x05\x06":
            return "does not end with a zip end record (it has a comment, trailing bytes or is cut short)"
        cd_size, cd_offset, comment = struct.unpack_from("<IIH", end, 12)
        if comment or cd_offset + cd_size + EOCD != size:
            return "has bytes outside its members and central directory"
        at = 0
        for info in sorted(infos, key=lambda i: i.header_offset):
            if info.header_offset != at:
                return f"has bytes between members (before {info.filename!r})"
            f.seek(at)
            local = f.read(30)
            if len(local) != 30 or local[:4] != b"PK\x03\x04":
                return f"member {info.filename!r} has no local header"
            flags, n, e = struct.unpack_from("<H", local, 6)[0], *struct.unpack_from("<HH", local, 26)
            if flags & 0x08:
                return f"member {info.filename!r} uses a data descriptor, which labflow does not write"
            at += 30 + n + e + info.compress_size
        if at != cd_offset:
            return "has bytes between its last member and its central directory"
    return None


def _members(path: Path, z: zipfile.ZipFile) -> tuple[dict[str, zipfile.ZipInfo], str | None]:
    """The members by name (the first of each name) and the first problem of the directory, if any."""
    infos = z.infolist()
    if len(infos) > MAX_MEMBERS:
        return {}, f"holds {len(infos)} members; a package has a few"
    members: dict[str, zipfile.ZipInfo] = {}
    problem = None
    for info in infos:
        name = info.filename
        if not _plain(name):
            problem = problem or f"zip member {name!r:.80} is not a plain file name"
        elif name in members:
            problem = problem or f"zip holds member {name!r} twice"
        elif info.flag_bits & 0x01 or info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            problem = problem or f"zip member {name!r} is encrypted or compressed other than deflate"
        else:
            members[name] = info
    return members, problem or _layout_problem(path, infos)


def unpack(path: Path, into: Path) -> tuple[bytes, dict[str, Any], str | None]:
    """Unpack the zip package ``path`` into the empty folder ``into``.

    Returns
    -------
    tuple
        (``manifest.json``'s bytes, the parsed manifest, the first problem or ``None``); with a
        problem, nothing or only part of the package was unpacked.

    Raises
    ------
    InputError
        When ``path`` is no readable zip or holds no valid manifest.
    """
    try:
        z = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError, NotImplementedError, EOFError, struct.error) as e:
        raise InputError(f"{path} is not a readable zip ({' '.join(str(e).split())[:120]}); the package is "
                         f"damaged") from None
    with z:
        members, problem = _members(path, z)
        if MANIFEST not in members:
            if problem:
                raise InputError(f"{path}: {problem}; the package is damaged")
            raise InputError(f"{path} holds no {MANIFEST}; is it a handoff package?")
        info = members[MANIFEST]
        if info.file_size > MAX_MANIFEST_BYTES:
            raise InputError(f"{path}: its {MANIFEST} declares {info.file_size} bytes; the package is "
                             f"damaged")
        try:
            with z.open(info) as f:
                raw = f.read(MAX_MANIFEST_BYTES + 1)
        except (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError, NotImplementedError) as e:
            detail = " ".join(str(e).split())[:120]
            raise InputError(f"{path}: its {MANIFEST} is damaged ({detail})") from None
        manifest = parse_manifest(raw, f"{path} {MANIFEST}")
        if problem:
            return raw, manifest, problem
        listed = {e["path"]: e["bytes"] for e in manifest["files"]}
        extra = next((n for n in members if n not in listed and n != MANIFEST), None)
        if extra is not None:
            return raw, manifest, f"zip holds {extra!r}, which the manifest does not list"
        lost = next((n for n in listed if n not in members), None)
        if lost is not None:
            return raw, manifest, f"{lost}: is missing from the package"
        limit = max_file_bytes(manifest)
        for name, want in listed.items():
            got = members[name].file_size
            if got != want or got > limit:
                return raw, manifest, (f"{name}: zip member declares {got} bytes; the manifest says {want}"
                                       + (f", over the {limit} a layout of this size may need" if got > limit
                                          else ""))
        for name, want in listed.items():
            try:
                with z.open(members[name]) as src, open(into / name, "wb") as dst:
                    shutil.copyfileobj(src, dst, 1 << 20)
                    if dst.tell() != want:
                        return raw, manifest, f"{name}: zip member holds {dst.tell()} bytes, not {want}"
            except (zipfile.BadZipFile, zlib.error, EOFError, ValueError, NotImplementedError) as e:
                return raw, manifest, f"{name}: zip member is damaged ({' '.join(str(e).split())[:120]})"
            except OSError as e:
                raise InputError(f"unpacking {path} into {into} failed ({e}); free disk space in the "
                                 f"temporary folder and verify again") from None
        (into / MANIFEST).write_bytes(raw)
    return raw, manifest, None
