"""OASIS out: a streamed numpy writer of rectangles with repetitions, modal variables and CBLOCKs.

Only the records a pixel layout needs are written (SEMI P39): the magic, START (version 1.0, the
database unit, tables in END), per cell a CELL by reference number, XYRELATIVE and RECTANGLE
records (or PLACEMENTs in a top cell), optionally packed into CBLOCKs (raw DEFLATE), then the
CELLNAME table and the 256-byte END with the table offsets and a CRC32 validation signature over
every byte before it.

Each block of rectangles is encoded on its own (:func:`rectangle_records`): equal rectangles of one
layer are grouped into rows of equal spacing (repetition type 2) and those rows into arrays
(type 1, or type 3 for a column), then every field that equals the record before's (the modal
variables: layer, datatype, width, height, position, repetition) is left out. A block begins
from no modal state, so it encodes the same bytes wherever and in whatever order it is encoded.
The cost is a few sorts and passes over the block's rectangles, never a Python object per shape;
memory is that of one block, whatever the layout's size.
"""

from __future__ import annotations

import zlib
from typing import BinaryIO

import numpy as np

from labflow.errors import InputError

MAGIC = b"%SEMI-OASIS\r\n"
START, END, CELLNAME, CELL_REF, XYRELATIVE, PLACEMENT, RECTANGLE, CBLOCK = 1, 2, 3, 13, 16, 17, 20, 34
END_BYTES = 256  # the END record's fixed length
CBLOCK_BYTES = 1 << 20  # uncompressed bytes of records per CBLOCK at most (a record is never split)
_S, _W, _H, _X, _Y, _R, _D, _L = 0x80, 0x40, 0x20, 0x10, 0x08, 0x04, 0x02, 0x01  # RECTANGLE info bits


def uint(value: int) -> bytes:
    """An OASIS unsigned integer: 7 bits a byte, least significant first, the top bit set on all but
    the last byte."""
    if value < 0:
        raise ValueError(f"{value} is negative")
    out = bytearray()
    while True:
        byte, value = value & 0x7F, value >> 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


def sint(value: int) -> bytes:
    """An OASIS signed integer: the magnitude shifted left by one, the sign in the lowest bit."""
    return uint(abs(value) << 1 | (value < 0))


def string(text: str) -> bytes:
    """An a-/n-string: its length, then its bytes (printable ASCII)."""
    raw = text.encode("ascii")
    return uint(len(raw)) + raw


def _uint_lengths(v: np.ndarray) -> np.ndarray:
    """Bytes of the OASIS unsigned integer of each value of ``v`` (non-negative int64)."""
    top = int(v.max(initial=0)).bit_length()
    n = np.ones(v.shape, np.int64)
    for k in range(1, -(-top // 7)):
        n += v >= 1 << 7 * k
    return n


def encode(columns: list[tuple[np.ndarray, np.ndarray | None, bool]]) -> tuple[np.ndarray, np.ndarray]:
    """Records of fields, one record per row, as one byte array.

    Parameters
    ----------
    columns
        In the order the fields are written: ``(values, present, raw)``; ``values`` non-negative
        integers below 2**63 (one per record), ``present`` a mask of the records that hold the field
        (``None``: all), ``raw`` True for a single byte written as is (an info byte), else an
        unsigned integer.

    Returns
    -------
    bytes : numpy.ndarray
        uint8, the records one after another.
    starts : numpy.ndarray
        int64, the offset of each record in ``bytes``, and the total length at the end.

    Each field is worked on only at the records that hold it (a field most records leave modal
    costs what those few records cost), one array pass per byte of its longest value.
    """
    n = columns[0][0].size
    fields = []
    total = np.zeros(n, np.int64)
    for values, present, raw in columns:
        which = None if present is None else np.flatnonzero(present)
        v = np.asarray(values, np.int64)
        v = v if which is None else v[which]
        length = np.ones(v.size, np.int64) if raw else _uint_lengths(v)
        if which is None:
            total += length
        else:
            total[which] += length
        fields.append((v, length, raw, which))
    starts = np.zeros(n + 1, np.int64)
    np.cumsum(total, out=starts[1:])
    out = np.empty(int(starts[-1]), np.uint8)
    at = starts[:-1].copy()
    for v, length, raw, which in fields:
        here = at if which is None else at[which]
        if raw:
            out[here] = v
        else:
            shortest = int(length.min(initial=0))
            for k in range(int(length.max(initial=0))):
                byte = ((v >> 7 * k) & 0x7F).astype(np.uint8)
                byte |= (length > k + 1).view(np.uint8) << 7
                if k < shortest:  # every value has this byte
                    out[here + k] = byte
                else:
                    more = length > k
                    out[here[more] + k] = byte[more]
        if which is None:
            at += length
        else:
            at[which] += length
    return out, starts


def _order(*keys: np.ndarray) -> np.ndarray:
    """The order sorting by ``keys`` (first key most significant), all non-negative integers: one
    argsort of the keys packed into one uint64 where their bits fit, else a lexsort."""
    bits = [max(int(k.max(initial=0)).bit_length(), 1) for k in keys]
    if sum(bits) > 64:
        return np.lexsort(keys[::-1])
    packed = np.zeros(keys[0].shape, np.uint64)
    for k, b in zip(keys, bits):
        packed = (packed << np.uint64(b)) | k.astype(np.uint64)
    return np.argsort(packed, kind="stable")


def _chains(same: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Equally spaced runs in a sorted sequence.

    ``same[i]``: element ``i`` is in the group of ``i - 1``; ``pos`` strictly increases within a
    group. A link joins ``i - 1`` and ``i`` of one group; links of equal spacing in a row make a
    run, and a run of links that follows another of a different spacing gives up its first link
    (so no element is in two runs). Returns (first element of each run, elements in it, spacing;
    0 for a single element).
    """
    n = pos.size
    d = np.zeros(n, np.int64)
    d[1:] = pos[1:] - pos[:-1]
    valid = same.copy()
    valid[:1] = False
    prev_valid = np.r_[False, valid[:-1]]
    prev_d = np.r_[0, d[:-1]]
    first = valid & ~(prev_valid & (d == prev_d))
    chosen = valid & ~(first & prev_valid)
    heads = np.flatnonzero(~chosen)
    count = np.diff(np.r_[heads, n])
    step = np.where(count > 1, d[np.minimum(heads + 1, n - 1)], 0)
    return heads, count, step


def _same(*keys: np.ndarray) -> np.ndarray:
    """``out[i]``: every key equal at ``i`` and ``i - 1`` (``out[0]`` False)."""
    out = np.ones(keys[0].size, bool)
    out[:1] = False
    for k in keys:
        out[1:] &= k[1:] == k[:-1]
    return out


def rectangle_records(level: np.ndarray, x: np.ndarray, y: np.ndarray, w: np.ndarray, h: np.ndarray,
                      pitch: tuple[int, int], layer: np.ndarray, datatype: np.ndarray,
                      repeat: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """RECTANGLE records of one block of rectangles, in relative xy mode, from no modal state.

    Parameters
    ----------
    level, x, y, w, h
        Per rectangle, in pixels of the cell: gray level, lower-left corner (``y`` up) and size
        (all non-negative integers, ``w, h >= 1``).
    pitch
        (py, px) nm per pixel: the database unit is 1 nm.
    layer, datatype
        Lookup tables indexed by level.
    repeat
        Group equal rectangles into OASIS repetitions.

    Returns
    -------
    bytes, starts
        As :func:`encode`: the records, and where each starts (records are never split by a CBLOCK).
    """
    py, px = pitch
    level, x, y, w, h = (np.asarray(a, np.int64) for a in (level, x, y, w, h))
    if all(int(a.max(initial=0)) < 1 << 31 for a in (level, x, y, w, h)):  # sorted and gathered as int32
        level, x, y, w, h = (a.astype(np.int32) for a in (level, x, y, w, h))
    nx = ny = np.ones(level.size, level.dtype)
    dx = dy = np.zeros(level.size, level.dtype)
    if repeat and level.size:
        o = _order(level, y, h, w, x)  # rows: equal rectangles at one height, by x
        level, x, y, w, h = level[o], x[o], y[o], w[o], h[o]
        heads, nx, dx = (a.astype(level.dtype) for a in _chains(_same(level, y, h, w), x))
        level, x, y, w, h = level[heads], x[heads], y[heads], w[heads], h[heads]
        o = _order(level, x, w, h, nx, dx, y)  # arrays: equal rows above one another, by y
        level, x, y, w, h, nx, dx = level[o], x[o], y[o], w[o], h[o], nx[o], dx[o]
        heads, ny, dy = (a.astype(level.dtype) for a in _chains(_same(level, x, w, h, nx, dx), y))
        level, x, y, w, h, nx, dx = level[heads], x[heads], y[heads], w[heads], h[heads], nx[heads], dx[heads]
    o = _order(level, y, x)  # written by layer, then bottom to top, left to right
    level, x, y, w, h, nx, dx, ny, dy = (a[o] for a in (level, x, y, w, h, nx, dx, ny, dy))
    lay, dt = np.asarray(layer, np.int64)[level], np.asarray(datatype, np.int64)[level]
    nx, ny = nx.astype(np.int64), ny.astype(np.int64)
    x, y, w, h, dx, dy = (a.astype(np.int64) * p for a, p in ((x, px), (y, py), (w, px), (h, py), (dx, px),
                                                                (dy, py)))
    n = level.size

    def changed(v: np.ndarray) -> np.ndarray:
        out = np.ones(n, bool)
        out[1:] = v[1:] != v[:-1]
        return out

    has_l, has_d, has_w, has_h = changed(lay), changed(dt), changed(w), changed(h)
    has_x, has_y = changed(x), changed(y)
    has_x[:1] = has_y[:1] = True  # the first record states its position whatever the reset value
    ddx = np.diff(x, prepend=0)
    ddy = np.diff(y, prepend=0)
    rtype = np.select([(nx > 1) & (ny > 1), nx > 1, ny > 1], [1, 2, 3], 0)
    has_r = rtype > 0
    reps = np.flatnonzero(has_r)  # a repetition equal to the last one given is written as type 0
    rtype[reps[_same(*(a[reps] for a in (rtype, nx, ny, dx, dy)))]] = 0
    info = (_W * has_w | _H * has_h | _X * has_x | _Y * has_y | _R * has_r | _D * has_d | _L * has_l)
    sx = np.abs(ddx) << 1 | (ddx < 0)
    sy = np.abs(ddy) << 1 | (ddy < 0)
    p1 = np.select([rtype == 1, rtype == 2, rtype == 3], [nx - 2, nx - 2, ny - 2], 0)
    p2 = np.select([rtype == 1, rtype == 2, rtype == 3], [ny - 2, dx, dy], 0)
    return encode([(np.full(n, RECTANGLE), None, True), (info, None, True), (lay, has_l, False),
                   (dt, has_d, False), (w, has_w, False), (h, has_h, False), (sx, has_x, False),
                   (sy, has_y, False), (rtype, has_r, False), (p1, rtype > 0, False),
                   (p2, rtype > 0, False), (dx, rtype == 1, False), (dy, rtype == 1, False)])


def cblocks(records: np.ndarray, starts: np.ndarray, limit: int = CBLOCK_BYTES) -> bytes:
    """``records`` packed into CBLOCK records (raw DEFLATE) of at most ``limit`` uncompressed bytes each,
    split only where a record starts."""
    out = []
    cuts = [0]
    while cuts[-1] < starts[-1]:
        i = int(np.searchsorted(starts, cuts[-1] + limit, side="right")) - 1
        cuts.append(int(starts[max(i, int(np.searchsorted(starts, cuts[-1], side="right")))]))
    for a, b in zip(cuts[:-1], cuts[1:]):
        z = zlib.compressobj(6, zlib.DEFLATED, -15)
        packed = z.compress(records[a:b].tobytes()) + z.flush()
        out.append(bytes([CBLOCK]) + uint(0) + uint(b - a) + uint(len(packed)) + packed)
    return b"".join(out)


class OasisWriter:
    """Write an OASIS file to an open binary file, one cell at a time; 1 nm database unit.

    Use as::

        w = OasisWriter(f); w.begin_cell("A"); w.records(rectangle_records(...)); w.end_cell(); w.close()
    """

    def __init__(self, file: BinaryIO, dbu_m: float = 1e-9, compress: bool = False) -> None:
        self.file = file
        self.compress = compress
        self.crc = 0
        self.offset = 0
        self.cells: list[str] = []
        self.references = 0
        self.elements = 0
        self._at = (0, 0)
        steps = round(1e-6 / dbu_m)  # grid steps per micron, a whole number here
        self._write(MAGIC + bytes([START]) + string("1.0") + bytes([0]) + uint(steps) + uint(1))

    def _write(self, data: bytes) -> None:
        self.file.write(data)
        self.crc = zlib.crc32(data, self.crc)
        self.offset += len(data)

    def begin_cell(self, name: str) -> None:
        """Start cell ``name`` (printable ASCII without spaces, unique in the file)."""
        if not name or not name.isascii() or not name.isprintable() or " " in name or name in self.cells:
            raise InputError(f"OASIS cell name {name!r} must be unique, printable ASCII without spaces")
        self._write(bytes([CELL_REF]) + uint(len(self.cells)) + bytes([XYRELATIVE]))
        self.cells.append(name)
        self._at = (0, 0)  # the modal placement position, reset by each CELL

    def records(self, block: tuple[np.ndarray, np.ndarray]) -> None:
        """Encoded RECTANGLE records (:func:`rectangle_records`) into the open cell."""
        data, starts = block
        if data.size:
            self.encoded(cblocks(data, starts) if self.compress else data.tobytes(), starts.size - 1)

    def encoded(self, data: bytes, n: int) -> None:
        """``n`` RECTANGLE records already encoded (and packed in CBLOCKs if this file has them)."""
        self._write(data)
        self.elements += n

    def reference(self, cell: str, x: int, y: int) -> None:
        """A placement of the earlier ``cell`` with its origin at (x, y) nm, from the last one."""
        self._write(bytes([PLACEMENT, 0xF0]) + uint(self.cells.index(cell)) + sint(x - self._at[0])
                    + sint(y - self._at[1]))  # info: cell by number, x and y given
        self._at = (x, y)
        self.references += 1

    def end_cell(self) -> None:
        """Close the open cell (OASIS has no end-of-cell record; for symmetry with the GDS writer)."""

    def close(self) -> None:
        """Write the CELLNAME table and END (the file itself stays open for the caller)."""
        table = self.offset
        self._write(b"".join(bytes([CELLNAME]) + string(name) for name in self.cells))
        body = bytes([END]) + uint(1) + uint(table) + uint(0) * 10
        pad = END_BYTES - len(body) - 2 - 1 - 4  # the padding's 2-byte length, the scheme, the signature
        self._write(body + uint(pad) + bytes(pad) + uint(1))  # validation scheme 1: CRC32
        self.file.write(self.crc.to_bytes(4, "little"))  # over every byte before the signature
        self.offset += 4
