"""A GDSII file of rectangles read in bulk: numpy over the record stream, never a Python object per polygon.

:func:`scan` walks the records once, as :func:`labflow.io.gds_records.checked_records` proves
each keeps the format's grammar (the whole stream is proved before any finding is acted on), and
notes each cell's runs of plain 5-point BOUNDARY elements and its SREFs; :meth:`Scanned.batches`
then reads a piece of a run (at most 2**16 elements) into a buffer its thread reuses and decodes
it :data:`BATCH` elements at a time, while they are in the cache: equal coordinates are compared
on the words as stored, and only the corners, layer and datatype are converted from big-endian.
Only the shapes a pixel layout needs are read this way: rectangles (BOUNDARY of 5 points,
axis-aligned, closed, with area) in cells placed by plain SREFs (no STRANS, MAG, ANGLE) at most
one level below one top cell. Anything else (other polygons, paths, arrays, text, deeper
hierarchies, a damaged stream) raises :class:`NotBulk` with the reason, for the general reader
(gdstk) to take.

This reader shares no code with the writer (:class:`labflow.io.gds.GdsWriter`, which packs words
from a template): it finds every field by its record header and offset as the format defines them,
so a fault in the writer's template or packing shows as a mismatch here rather than cancelling out.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from labflow.errors import InputError
from labflow.io.gds_records import BOUNDARIES, checked_records

ELEMENT = 64  # bytes of a plain BOUNDARY of 5 points: 16 words
RUN = 1 << 16  # elements read at a time
BATCH = 1 << 13  # elements decoded at a time (their arrays stay in the cache)
_buffers = threading.local()  # each thread's read buffer


class NotBulk(Exception):
    """The file holds something the bulk reader leaves to the general reader; ``args[0]`` says what."""


class _Refusal(InputError):
    """A well-formed stream whose cells no writer can take: refused, not handed to the general reader."""


@dataclass
class Cell:
    """Where one cell's elements are: ``runs`` of (byte offset, elements); ``refs`` of (cell, x nm, y nm)."""

    runs: list[tuple[int, int]] = field(default_factory=list)
    refs: list[tuple[str, int, int]] = field(default_factory=list)


def real8(raw: bytes) -> float:
    """The GDSII 8-byte real: sign bit, excess-64 base-16 exponent, 56-bit mantissa."""
    exponent = (raw[0] & 0x7F) - 64
    value = int.from_bytes(raw[1:8], "big") / 2**56 * 16.0**exponent
    return -value if raw[0] & 0x80 else value


@dataclass
class Scanned:
    """The cells of a scanned file, its units and its one top cell."""

    path: Path
    cells: dict[str, Cell]
    top: str
    unit_m: float
    precision_m: float

    @property
    def references(self) -> int:
        return sum(len(c.refs) for c in self.cells.values())

    def pieces(self, name: str) -> list[tuple[int, int]]:
        """(byte offset, elements) of cell ``name``'s rectangles, at most :data:`RUN` elements each."""
        return [(offset + k * ELEMENT, min(RUN, count - k)) for offset, count in self.cells[name].runs
                for k in range(0, count, RUN)]

    def read(self, offset: int, n: int) -> tuple[np.ndarray, ...]:
        """``(x0, y0, x1, y1, layer, datatype)`` (int64, nm) of the ``n`` rectangles at ``offset``.

        Raises
        ------
        NotBulk
            For a 5-point BOUNDARY that is not an axis-aligned, closed rectangle with area.
        """
        parts = list(self.batches(offset, n))
        return tuple(np.concatenate([p[k] for p in parts]) for k in range(6))

    def batches(self, offset: int, n: int) -> Iterator[tuple[np.ndarray, ...]]:
        """:meth:`read` in batches of at most :data:`BATCH` rectangles, each decoded as it is taken.

        The bytes are read into one buffer per thread, reused from piece to piece, and decoded a
        batch at a time, so that the decoding works on bytes still in the cache.
        """
        buf = getattr(_buffers, "buf", None)
        if buf is None:
            buf = _buffers.buf = bytearray(RUN * ELEMENT)
        view = memoryview(buf)[:n * ELEMENT]
        with open(self.path, "rb") as f:
            got = os.preadv(f.fileno(), [view], offset)
        if got != n * ELEMENT:
            raise InputError(f"{self.path}: byte {offset}: the file changed while it was read")
        for i in range(0, n, BATCH):
            yield _rectangles(view[i * ELEMENT:min(i + BATCH, n) * ELEMENT])


def _rectangles(raw: bytes | memoryview) -> tuple[np.ndarray, ...]:
    """The rectangles of ``n`` 64-byte BOUNDARY elements given as their bytes.

    Equal coordinates are found on the words as stored (equal bytes, equal values: no byte swap);
    only the two opposite corners, the layer and the datatype are converted.
    """
    w = np.frombuffer(raw, np.uint32).reshape(-1, 16)  # word k of each element, big-endian as stored
    closed = (w[:, 13] == w[:, 5]) & (w[:, 14] == w[:, 6])  # the 5th vertex is the 1st
    across = (w[:, 6] == w[:, 8]) & (w[:, 7] == w[:, 9]) & (w[:, 10] == w[:, 12]) & (w[:, 11] == w[:, 5])
    down = (w[:, 5] == w[:, 7]) & (w[:, 8] == w[:, 10]) & (w[:, 9] == w[:, 11]) & (w[:, 12] == w[:, 6])
    be = w.view(">i4")
    xa, ya, xc, yc = (be[:, k].astype(np.int64) for k in (5, 6, 9, 10))  # vertex 1 and vertex 3
    x0, x1 = np.minimum(xa, xc), np.maximum(xa, xc)  # opposite corners of either form
    y0, y1 = np.minimum(ya, yc), np.maximum(ya, yc)
    good = closed & (across | down) & (x0 < x1) & (y0 < y1)
    if not good.all():
        raise NotBulk("a 4-vertex polygon that is not an axis-aligned rectangle")
    layer = be[:, 2].astype(np.int64) >> 16  # LAYER's int16 payload, then DATATYPE's header length
    datatype = ((be[:, 3].astype(np.int64) & 0xFFFF) ^ 0x8000) - 0x8000  # DATATYPE's header, its payload
    return x0, y0, x1, y1, layer, datatype


def scan(path: Path | str) -> Scanned:
    """The cells, references and units of a GDSII file of rectangles.

    Raises
    ------
    InputError
        Where a reference names no cell, a cell is defined twice, or the file has not exactly one
        top cell.
    NotBulk
        For anything but rectangles in cells placed by plain SREFs at most one level deep, and for
        a record stream that breaks the format's grammar (:func:`check_records`).
    """
    path = Path(path)
    try:
        return _scan(path)
    except _Refusal:
        raise
    except InputError as e:  # a damaged stream: the general reader decides, as for any other file
        raise NotBulk(str(e)) from e


def _scan(path: Path) -> Scanned:
    """:func:`scan` in one walk over the records as :func:`checked_records` checks them; a problem
    of the elements or cells found on the way is raised once the whole stream is proved well formed.

    Raises
    ------
    InputError
        Where the stream breaks the format's grammar.
    NotBulk, _Refusal
        As :func:`scan`.
    """
    cells: dict[str, Cell] = {}
    cell: Cell | None = None
    units = (0.0, 0.0)
    with open(path, "rb") as f:
        fd = f.fileno()

        def payload(offset: int, size: int) -> bytes:
            return os.pread(fd, size, offset + 4)

        ref: list = []
        element = -1  # the offset of a BOUNDARY read record by record (one cut by a read block)
        records = checked_records(path)
        problem: Exception | None = None
        try:
            for offset, rtype, _, size in records:
                if element >= 0:  # its records must sit where the 64-byte form has them
                    if (rtype, offset - element, size) not in ((0x0D, 4, 2), (0x0E, 10, 2), (0x10, 16, 40),
                                                               (0x11, 60, 0)):
                        raise NotBulk("elements other than plain rectangles and references")
                    if rtype == 0x11:
                        assert cell is not None
                        cell.runs.append((element, 1))
                        element = -1
                    continue
                if rtype == 0x08:
                    element = offset
                elif rtype == BOUNDARIES:
                    if int.from_bytes(os.pread(fd, 2, offset + 16), "big") != 44:
                        raise NotBulk("polygons of more than 4 vertices")
                    assert cell is not None
                    cell.runs.append((offset, size))
                elif rtype == 0x03:
                    raw = payload(offset, 16)
                    units = (real8(raw[8:]) / real8(raw[:8]), real8(raw[8:]))
                elif rtype == 0x06:
                    name = payload(offset, size).rstrip(b"\0").decode("ascii", "replace")
                    if name in cells:
                        raise _Refusal(f"{path}: byte {offset}: cell {name!r} is defined twice; the file is "
                                       f"damaged")
                    cell = cells[name] = Cell()
                elif rtype == 0x0A:
                    ref = [None, None]
                elif rtype == 0x12:
                    ref[0] = payload(offset, size).rstrip(b"\0").decode("ascii", "replace")
                elif rtype == 0x10 and ref:
                    ref[1] = tuple(int(v) for v in np.frombuffer(payload(offset, 8), ">i4"))
                elif rtype == 0x11 and ref:
                    assert cell is not None
                    cell.refs.append((ref[0], *ref[1]))
                    ref = []
                elif rtype in (0x1A, 0x1B, 0x1C):
                    raise NotBulk("a reference with a transformation")
                elif rtype in (0x09, 0x0B, 0x0C, 0x15, 0x2D, 0x26, 0x2F, 0x2B, 0x2C):
                    raise NotBulk("elements other than plain rectangles and references")
        except (NotBulk, _Refusal) as e:  # the rest of the stream is still checked first, as ever
            problem = e
            for _ in records:
                pass
    if problem is not None:
        raise problem
    named = {r[0] for c in cells.values() for r in c.refs}
    undefined = sorted(named - set(cells))
    if undefined:
        raise _Refusal(f"{path}: references undefined cell {undefined[0]!r}")
    tops = [n for n in cells if n not in named]
    if len(tops) != 1:
        raise _Refusal(f"{path}: has {len(tops)} top cells; a writer needs exactly one")
    if any(cells[r[0]].refs for r in cells[tops[0]].refs):
        raise NotBulk("references more than one level deep")
    return Scanned(path, cells, tops[0], units[0], units[1])
