"""The GDSII record stream checked against the format's grammar, independently of the reader that parses it.

gdstk reads leniently: a record it does not expect inside an element is skipped, and an element
whose first record was damaged (a BOUNDARY read as an ENDEL) is dropped without a word, so a one-
byte change can remove a polygon from the layout. :func:`check_records` walks every record of the
file (GDSII Stream Format release 6) and refuses, naming the byte offset, any record whose length
or data type differs from what its type requires, any record where the grammar has none, an
element without its required records, and anything but zero padding after ENDLIB.
Cost: one pass over the file in blocks (:func:`checked_records` lets a reader take the records in
that same pass); runs of plain BOUNDARY elements of one size (rectangles, as labflow and KLayout
write them, or any polygons with one vertex count) are checked a block of elements at a time with
numpy (their fixed bytes as masked 64-bit words), other records one by one (a few µs each).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from labflow.errors import InputError

NONE, BITS, INT16, INT32, REAL8, ASCII = 0, 1, 2, 3, 5, 6
# record type -> (name, data type, payload bytes or None when variable)
RECORDS = {
    0x00: ("HEADER", INT16, 2), 0x01: ("BGNLIB", INT16, 24), 0x02: ("LIBNAME", ASCII, None),
    0x03: ("UNITS", REAL8, 16), 0x04: ("ENDLIB", NONE, 0), 0x05: ("BGNSTR", INT16, 24),
    0x06: ("STRNAME", ASCII, None), 0x07: ("ENDSTR", NONE, 0), 0x08: ("BOUNDARY", NONE, 0),
    0x09: ("PATH", NONE, 0), 0x0A: ("SREF", NONE, 0), 0x0B: ("AREF", NONE, 0), 0x0C: ("TEXT", NONE, 0),
    0x0D: ("LAYER", INT16, 2), 0x0E: ("DATATYPE", INT16, 2), 0x0F: ("WIDTH", INT32, 4),
    0x10: ("XY", INT32, None), 0x11: ("ENDEL", NONE, 0), 0x12: ("SNAME", ASCII, None),
    0x13: ("COLROW", INT16, 4), 0x15: ("NODE", NONE, 0), 0x16: ("TEXTTYPE", INT16, 2),
    0x17: ("PRESENTATION", BITS, 2), 0x19: ("STRING", ASCII, None), 0x1A: ("STRANS", BITS, 2),
    0x1B: ("MAG", REAL8, 8), 0x1C: ("ANGLE", REAL8, 8), 0x1F: ("REFLIBS", ASCII, None),
    0x20: ("FONTS", ASCII, None), 0x21: ("PATHTYPE", INT16, 2), 0x22: ("GENERATIONS", INT16, 2),
    0x23: ("ATTRTABLE", ASCII, None), 0x26: ("ELFLAGS", BITS, 2), 0x2A: ("NODETYPE", INT16, 2),
    0x2B: ("PROPATTR", INT16, 2), 0x2C: ("PROPVALUE", ASCII, None), 0x2D: ("BOX", NONE, 0),
    0x2E: ("BOXTYPE", INT16, 2), 0x2F: ("PLEX", INT32, 4), 0x30: ("BGNEXTN", INT32, 4),
    0x31: ("ENDEXTN", INT32, 4), 0x34: ("STRCLASS", BITS, 2), 0x36: ("FORMAT", INT16, 2),
    0x37: ("MASK", ASCII, None), 0x38: ("ENDMASKS", NONE, 0), 0x39: ("LIBDIRSIZE", INT16, 2),
    0x3A: ("SRFNAME", ASCII, None), 0x3B: ("LIBSECUR", INT16, None),
}
LIBRARY_HEAD = {0x02, 0x1F, 0x20, 0x22, 0x23, 0x36, 0x37, 0x38, 0x39, 0x3A, 0x3B}  # between BGNLIB and UNITS
COMMON = {0x26, 0x2F, 0x2B, 0x2C}  # ELFLAGS, PLEX, PROPATTR, PROPVALUE: allowed in any element
# element record -> (records it may hold, records it must hold, XY points: (least, most))
ELEMENTS = {
    0x08: ({0x0D, 0x0E, 0x10}, {0x0D, 0x0E, 0x10}, (4, 8191)),
    0x09: ({0x0D, 0x0E, 0x21, 0x0F, 0x30, 0x31, 0x10}, {0x0D, 0x0E, 0x10}, (2, 8191)),
    0x0A: ({0x12, 0x1A, 0x1B, 0x1C, 0x10}, {0x12, 0x10}, (1, 1)),
    0x0B: ({0x12, 0x1A, 0x1B, 0x1C, 0x13, 0x10}, {0x12, 0x13, 0x10}, (3, 3)),
    0x0C: ({0x0D, 0x16, 0x17, 0x21, 0x0F, 0x1A, 0x1B, 0x1C, 0x10, 0x19}, {0x0D, 0x16, 0x10, 0x19}, (1, 1)),
    0x15: ({0x0D, 0x2A, 0x10}, {0x0D, 0x2A, 0x10}, (1, 50)),
    0x2D: ({0x0D, 0x2E, 0x10}, {0x0D, 0x2E, 0x10}, (5, 5)),
}
BLOCK = 1 << 22
_HEAD = bytes.fromhex("00040800" "00060d02")  # BOUNDARY, then LAYER's header
_DATATYPE, _ENDEL = bytes.fromhex("00060e02"), bytes.fromhex("00041100")
_MASK_10_14, _MASK_16_20, _MASK_LAST_4 = np.frombuffer(bytes.fromhex("0000ffffffff0000" "ffffffff00000000"
                                                                "00000000ffffffff"), np.uint64)
BOUNDARIES = -2  # record type of a run of plain BOUNDARY elements of one size, each complete and well formed


def _boundary_size(buf: bytes | memoryview, i: int) -> int:
    """Bytes of the plain BOUNDARY element (BOUNDARY, LAYER, DATATYPE, XY of 4..8191 points, ENDEL)
    that starts at ``buf[i]``, or 0 where none does."""
    if len(buf) - i < 24 or buf[i:i + 8] != _HEAD or buf[i + 10:i + 14] != _DATATYPE \
            or buf[i + 18:i + 20] != b"\x10\x03":
        return 0
    xy = int.from_bytes(buf[i + 16:i + 18], "big")  # the XY record's length, its header included
    size = 16 + xy + 4
    if xy % 8 != 4 or not 4 <= xy // 8 <= 8191 or len(buf) - i < size or buf[i + size - 4:i + size] != _ENDEL:
        return 0
    return size


def _run(buf: bytes | memoryview, i: int, size: int) -> int:
    """How many elements of ``size`` bytes like the one at ``buf[i]`` follow one another from there
    (up to 65536), comparing their fixed bytes (0:8, 10:14, 16:20 and the last 4) with numpy as
    64-bit words under masks (``size`` is a multiple of 8), 8192 elements at a time."""
    k = min((len(buf) - i) // size, 1 << 16)
    q = np.frombuffer(buf, np.uint64, k * size // 8, i).reshape(k, size // 8)
    first = q[0].copy()
    for lo in range(0, k, 1 << 13):
        part = q[lo:lo + (1 << 13)]
        good = part[:, 0] == first[0]
        for col, mask in ((1, _MASK_10_14), (2, _MASK_16_20), (size // 8 - 1, _MASK_LAST_4)):
            good &= ((part[:, col] ^ first[col]) & mask) == 0
        if not good.all():
            return lo + int(np.argmin(good))
    return k


def _records(path: Path):
    """(offset, record type, data type, payload length) of each record, read in blocks into one
    reused buffer; after ENDLIB, the offset of the first non-zero byte (or -1) as a final
    (offset, -1, 0, 0)."""
    with open(path, "rb") as f:
        store = bytearray(BLOCK + (1 << 16))  # a block and the start of a record cut by the one before
        whole = memoryview(store)

        def more(i: int, end: int) -> tuple[int, int]:
            """The unread bytes ``store[i:end]`` moved to the front and a block read after them: the
            new end and the bytes read."""
            rest = end - i
            store[:rest] = store[i:end]
            got = f.readinto(whole[rest:rest + BLOCK])
            return rest + got, got

        end, base, i = f.readinto(whole[:BLOCK]), 0, 0
        buf = whole[:end]
        while True:
            if end - i < 4:
                (end, _), base, i = more(i, end), base + i, 0
                buf = whole[:end]
                if end < 4:
                    if end:
                        raise InputError(f"{path}: byte {base}: {end} bytes where a record header "
                                         f"needs 4; the file is truncated or damaged")
                    raise InputError(f"{path}: ends at byte {base} without ENDLIB; the file is truncated")
            n, rtype, dtype = struct.unpack_from(">HBB", buf, i)
            if n < 4 or n % 2:
                raise InputError(f"{path}: byte {base + i}: record length {n}; GDSII records are at least 4 "
                                 f"bytes and even; the file is damaged")
            while end - i < n:
                (end, got), base, i = more(i, end), base + i, 0
                buf = whole[:end]
                if not got:
                    raise InputError(f"{path}: byte {base}: a {n}-byte record runs past the end of the "
                                     f"file; the file is truncated")
            size = _boundary_size(buf, i) if rtype == 0x08 else 0
            if size:  # a run of plain polygons of one size: checked a block of elements at a time
                run = _run(buf, i, size)
                yield base + i, BOUNDARIES, 0, run
                i += run * size
                continue
            yield base + i, rtype, dtype, n - 4
            i += n
            if rtype == 0x04:  # ENDLIB: only zero padding may follow
                rest, at = bytes(buf[i:]), base + i
                while rest:
                    if rest.strip(b"\0"):
                        yield at + len(rest) - len(rest.lstrip(b"\0")), -1, 0, 0
                        return
                    at, rest = at + len(rest), f.read(BLOCK)
                yield -1, -1, 0, 0
                return


STATES = {  # state -> (records allowed, state after each; an element record starts "element")
    "start": {0x00: "head"},
    "head": {0x01: "library"},
    "library": {**{r: "library" for r in LIBRARY_HEAD}, 0x03: "cells"},
    "cells": {0x05: "cell name", 0x04: "end"},
    "cell name": {0x06: "cell"},
    "cell": {**{r: "element" for r in ELEMENTS}, 0x34: "cell", 0x07: "cells"},
}


def check_records(path: Path | str) -> None:
    """Refuse a GDSII file whose record stream breaks the format's grammar, naming the byte offset.

    Raises
    ------
    InputError
        One line: the offset, the record and what the format requires there.
    """
    for _ in checked_records(path):
        pass


def checked_records(path: Path | str) -> Iterator[tuple[int, int, int, int]]:
    """The records of :func:`_records` (runs of plain BOUNDARY elements as one), each yielded once
    it is checked against the grammar, so that a reader walks the file once with its check; the
    check of the whole stream is done when the iterator is exhausted.

    Raises
    ------
    InputError
        As :func:`check_records`, at the record that breaks the grammar.
    """
    path = Path(path)
    state, element, seen = "start", 0, set[int]()
    for offset, rtype, dtype, size in _records(path):
        if rtype == -1:
            if offset >= 0:
                raise InputError(f"{path}: byte {offset}: data after ENDLIB; the file is damaged")
            return
        if rtype == BOUNDARIES:
            if state == "cell":
                yield offset, rtype, dtype, size
                continue
            rtype, dtype, size = 0x08, 0, 0  # a BOUNDARY where none may be: refused below
        spec = RECORDS.get(rtype)
        if spec is None:
            raise InputError(f"{path}: byte {offset}: record type {rtype:#04x} is not a GDSII record; the "
                             f"file is damaged")
        name, want, fixed = spec
        where = f"{path}: byte {offset}: record {name}"
        if dtype != want or (fixed is not None and size != fixed) or size % {INT32: 4, REAL8: 8}.get(want, 2):
            raise InputError(f"{where} has data type {dtype} and {size} bytes; the format requires type "
                             f"{want}{'' if fixed is None else f' and {fixed} bytes'}; the file is damaged")
        if state == "element":
            may, must, (least, most) = ELEMENTS[element]
            kind = RECORDS[element][0]
            if rtype == 0x11:  # ENDEL
                if must - seen:
                    missing = ", ".join(RECORDS[r][0] for r in sorted(must - seen))
                    raise InputError(f"{path}: byte {offset}: a {kind} element ends without {missing}; the "
                                     f"file is damaged")
                state = "cell"
            elif rtype not in may and rtype not in COMMON or rtype in seen and rtype not in (0x2B, 0x2C):
                raise InputError(f"{where} does not belong{' twice' if rtype in seen else ''} in a {kind} "
                                 f"element; the file is damaged")
            elif rtype == 0x10 and not least <= size // 8 <= most:
                raise InputError(f"{where} holds {size // 8} points; a {kind} has {least}"
                                 f"{'' if least == most else f' to {most}'}; the file is damaged")
            seen.add(rtype)
            yield offset, rtype, dtype, size
            continue
        after = STATES.get(state, {})
        if rtype not in after:
            expected = ", ".join(RECORDS[r][0] for r in after) or "nothing"
            raise InputError(f"{where} is out of place; the format allows {expected} here; the file is "
                             f"damaged")
        state = after[rtype]
        if state == "element":
            element, seen = rtype, set()
        yield offset, rtype, dtype, size
    raise InputError(f"{path}: ends without ENDLIB; the file is truncated")
