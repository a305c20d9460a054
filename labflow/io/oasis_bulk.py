"""An OASIS file of rectangles read in bulk for verify: numpy over the record stream, a piece at a time.

:func:`scan` proves what the file declares before it reads a shape: the magic, the 256-byte END
record at the very end and its validation signature (CRC32 or checksum32, over every byte before
it; a file without one is refused), the START record (version 1.0, its database unit) and the
table offsets (each must point at the first record of its table, and a strict table must be one
unbroken run). It then walks every record once: plain bytes a segment of at most
:data:`SEGMENT` bytes at a time, each CBLOCK inflated on its own (raw DEFLATE, exactly the
declared sizes, at most :data:`MAX_CBLOCK` bytes). Each segment is a *piece*: its place in the
file and the modal variables at its start, so that :meth:`Scanned.read` can decode it again
alone (only the bytes of the one cell asked for, from its CELL record or the piece's start to the
next CELL record), and expand its rectangles' repetitions :data:`RUN` rectangles at a time.
Memory is one segment (two where the scan reads the next CBLOCK ahead) and one run of rectangles,
whatever the file's size.

What is read: CELL (by number or name) with the modal variables reset, XYABSOLUTE/XYRELATIVE,
RECTANGLE (every field modal, squares too) with any of the twelve repetition types of the format,
PLACEMENT without magnification, rotation or mirroring (repetitions expanded), the name tables
(CELLNAME read; TEXTSTRING, PROPNAME, PROPSTRING, LAYERNAME parsed and passed over), PAD and CBLOCK.
Anything else (polygons, paths, trapezoids, circles, texts, properties, extensions, placements
with a transformation, cells more than one level below the top cell) is refused in one line
naming the record and its byte, never misread and never handed to another reader.

Runs of plain RECTANGLE records are decoded without a Python step per field: every byte that
could start one gets its record's end computed at once (each field only at the candidates that
give it), the chain of records is followed through those ends by pointer doubling over blocks of
candidates that each follow the one before (array gathers, no Python step per record), and the
fields of the run are decoded and their modal values carried forward with array operations; any record
outside that form (a repetition with a list of spacings, an over-long integer, a record cut
short) goes to the record-by-record reader, which is the definition the fast path must agree with.

This reader is independent of the writer (:mod:`labflow.io.oasis`): it shares no code with it,
decodes each field from the format's grammar rather than from the writer's tables, and accepts
every legal encoding (fields left modal or stated again, any repetition type, CBLOCKs anywhere
a record may be), so an error in the writer's encoding shows up as a refusal or as a pixel
difference rather than being undone by the same mistake in reverse.
"""

from __future__ import annotations

import dataclasses
import os
import zlib
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labflow.errors import InputError

MAGIC = b"%SEMI-OASIS\r\n"
END_BYTES = 256
SEGMENT = 1 << 22  # plain record bytes decoded at a time
MAX_CBLOCK = 1 << 26  # uncompressed bytes a CBLOCK may declare
RUN = 1 << 18  # records decoded, and rectangles expanded, at a time
MIN_RUN = 32  # fewer fast-form records in a row are read record by record (array set-up costs more)
MAX_INT_BYTES = 8  # an integer of 56 bits at most
LIMIT = 1 << 44  # |coordinate|, size or spacing in database units (17.6 m at 1 nm)
MAX_PLACEMENTS = 1 << 16
MAX_NAME = 1 << 16
RECTANGLE, PLACEMENT, PLACEMENT_T, CBLOCK = 20, 17, 18, 34
_S, _W, _H, _X, _Y, _R, _D, _L = 0x80, 0x40, 0x20, 0x10, 0x08, 0x04, 0x02, 0x01
REFUSED = {19: "TEXT", 21: "POLYGON", 22: "PATH", 23: "TRAPEZOID", 24: "TRAPEZOID", 25: "TRAPEZOID",
           26: "CTRAPEZOID", 27: "CIRCLE", 28: "PROPERTY", 29: "PROPERTY", 30: "XNAME", 31: "XNAME",
           32: "XELEMENT", 33: "XGEOMETRY"}
TABLES = ("CELLNAME", "TEXTSTRING", "PROPNAME", "PROPSTRING", "LAYERNAME", "XNAME")
_TABLE_OF = {3: 0, 4: 0, 5: 1, 6: 1, 7: 2, 8: 2, 9: 3, 10: 3, 11: 4, 12: 4}
# g-delta directions: east, north, west, south, north-east, north-west, south-west, south-east
_DX = np.array([1, 0, -1, 0, 1, -1, -1, 1], np.int64)
_DY = np.array([0, 1, 0, -1, 1, 1, -1, -1], np.int64)
_LATTICE = np.isin(np.arange(256), (0, 1, 2, 3, 8, 9))  # repetition types the fast path reads (by type byte)


class _Short(Exception):
    """A record runs past the end of the bytes at hand."""


class _Bad(Exception):
    """A record the reader refuses; ``args[0]`` says why."""


@dataclass(frozen=True)
class Repetition:
    """Where copies of an element go, in database units: a lattice ``i a + j b`` (0 <= i < nx,
    0 <= j < ny), or ``offsets`` listed (k x 2, the element's own place first)."""

    nx: int = 1
    ny: int = 1
    a: tuple[int, int] = (0, 0)
    b: tuple[int, int] = (0, 0)
    offsets: np.ndarray | None = None

    @property
    def count(self) -> int:
        return len(self.offsets) if self.offsets is not None else self.nx * self.ny


@dataclass
class Modal:
    """The modal variables between records (``-1``: not given yet) and the cell being read."""

    cell: Any = None
    layer: int = -1
    datatype: int = -1
    width: int = -1
    height: int = -1
    x: int = 0
    y: int = 0
    px: int = 0
    py: int = 0
    relative: bool = False
    repetition: Repetition | None = None
    placed: Any = None  # the modal placement cell

    def reset(self, cell: Any) -> None:
        """Every modal variable back to its state at the start of a cell, reading ``cell``."""
        for f in dataclasses.fields(self):
            setattr(self, f.name, f.default)
        self.cell = cell


@dataclass
class Batch:
    """Rectangle records of one cell with their repetitions, one entry per record (int64, dbu).

    ``nx, ny, ax, ay, bx, by``: each record's lattice; ``base`` >= 0 where its copies are listed
    instead, at rows ``base..base + nx`` of ``table``.
    """

    cell: Any
    layer: np.ndarray
    datatype: np.ndarray
    x: np.ndarray
    y: np.ndarray
    w: np.ndarray
    h: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    bx: np.ndarray
    by: np.ndarray
    base: np.ndarray
    table: np.ndarray

    @property
    def counts(self) -> np.ndarray:
        return self.nx * self.ny

    def rectangles(self, lo: int, hi: int) -> tuple[np.ndarray, ...]:
        """``(x0, y0, x1, y1, layer, datatype)`` of this batch's rectangles ``lo..hi`` (copies in
        record order)."""
        if hi <= self.nx.size and not (self.nx[:hi] * self.ny[:hi] - 1).any():
            s = slice(lo, hi)  # one copy of each record up to ``hi``: rectangle k is record k
            return (self.x[s], self.y[s], self.x[s] + self.w[s], self.y[s] + self.h[s], self.layer[s],
                    self.datatype[s])
        ends = np.cumsum(self.counts)
        k = np.arange(lo, hi, dtype=np.int64)
        r = np.searchsorted(ends, k, side="right")
        j = k - (ends[r] - self.counts[r])
        nx = self.nx[r]
        i1, i2 = j % nx, j // nx
        ox = i1 * self.ax[r] + i2 * self.bx[r]
        oy = i1 * self.ay[r] + i2 * self.by[r]
        listed = self.base[r] >= 0
        if listed.any():
            at = self.base[r][listed] + j[listed]
            ox[listed], oy[listed] = self.table[at, 0], self.table[at, 1]
        x0, y0 = self.x[r] + ox, self.y[r] + oy
        return x0, y0, x0 + self.w[r], y0 + self.h[r], self.layer[r], self.datatype[r]


def _one(cell: Any, layer: int, datatype: int, x: int, y: int, w: int, h: int, rep: Repetition | None
         ) -> Batch:
    """A batch of one record."""
    rep = rep or Repetition()
    listed = rep.offsets is not None
    table = rep.offsets if rep.offsets is not None else np.zeros((0, 2), np.int64)
    v = [layer, datatype, x, y, w, h, rep.count if listed else rep.nx, 1 if listed else rep.ny, *rep.a,
         *rep.b, 0 if listed else -1]
    return _batch(cell, [np.array([int(a)], np.int64) for a in v], table)


def _batch(cell: Any, v: list[np.ndarray], table: np.ndarray) -> Batch:
    """A batch from its per-record arrays in :class:`Batch`'s field order."""
    return Batch(cell, v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8], v[9], v[10], v[11], v[12], table)


def _checked(value: int, what: str) -> int:
    if abs(value) > LIMIT:
        raise _Bad(f"{what} {value} is beyond the ±{LIMIT} database units labflow reads")
    return value


class _Cursor:
    """Fields read one at a time from ``data`` at ``pos`` (the record-by-record reader)."""

    def __init__(self, data: bytes, pos: int = 0) -> None:
        self.data, self.pos = data, pos

    def byte(self) -> int:
        if self.pos >= len(self.data):
            raise _Short
        self.pos += 1
        return self.data[self.pos - 1]

    def uint(self) -> int:
        value = 0
        for k in range(MAX_INT_BYTES):
            b = self.byte()
            value |= (b & 0x7F) << 7 * k
            if b < 0x80:
                return value
        raise _Bad(f"an integer longer than {MAX_INT_BYTES} bytes")

    def sint(self) -> int:
        v = self.uint()
        return -(v >> 1) if v & 1 else v >> 1

    def string(self) -> bytes:
        n = self.uint()
        if n > MAX_NAME:
            raise _Bad(f"a string of {n} bytes (labflow reads names of at most {MAX_NAME})")
        if self.pos + n > len(self.data):
            raise _Short
        self.pos += n
        return self.data[self.pos - n:self.pos]

    def real(self) -> float:
        kind = self.uint()
        if kind in (0, 1):
            return float(self.uint()) * (-1 if kind else 1)
        if kind in (2, 3, 4, 5):
            num = self.uint() if kind >= 4 else 1
            den = self.uint()
            if den == 0:
                raise _Bad("a real number divided by zero")
            return num / den * (-1 if kind % 2 else 1)
        if kind in (6, 7):
            size = 4 if kind == 6 else 8
            if self.pos + size > len(self.data):
                raise _Short
            self.pos += size
            return float(np.frombuffer(self.data[self.pos - size:self.pos], "<f4" if size == 4 else "<f8")[0])
        raise _Bad(f"a real number of type {kind} (the format defines 0..7)")

    def gdelta(self) -> tuple[int, int]:
        v = self.uint()
        if v & 1 == 0:
            d, m = (v >> 1) & 7, v >> 4
            return int(_DX[d]) * m, int(_DY[d]) * m
        x = -(v >> 2) if v & 2 else v >> 2
        return x, self.sint()

    def repetition(self, cap: int) -> Repetition | None:
        """A repetition (``None`` for type 0: the last one given)."""
        kind = self.uint()
        if kind == 0:
            return None
        if kind in (1, 2, 3, 8, 9):
            n1 = self.uint() + 2
            n2 = self.uint() + 2 if kind in (1, 8) else 1
            if kind == 1:
                a, b = (self.uint(), 0), (0, self.uint())
            elif kind == 2:
                a, b = (self.uint(), 0), (0, 0)
            elif kind == 3:
                n1, n2, a, b = 1, n1, (0, 0), (0, self.uint())
            elif kind == 8:
                a, b = self.gdelta(), self.gdelta()
            else:
                a, b = self.gdelta(), (0, 0)
            if n1 * n2 > cap:
                raise _Bad(f"a repetition of more than {cap} copies")
            reach = (n1 - 1) * (abs(a[0]) + abs(a[1])) + (n2 - 1) * (abs(b[0]) + abs(b[1]))
            _checked(reach, "a repetition reaching")
            return Repetition(n1, n2, a, b)
        if kind in (4, 5, 6, 7, 10, 11):
            n = self.uint() + 2
            if n > cap:
                raise _Bad(f"a repetition of more than {cap} copies")
            if n - 1 > len(self.data) - self.pos:
                raise _Short
            grid = self.uint() if kind in (5, 7, 11) else 1
            steps = np.zeros((n, 2), np.int64)
            for i in range(1, n):
                if kind >= 10:
                    steps[i] = self.gdelta()
                else:
                    steps[i, 0 if kind < 6 else 1] = self.uint()
            _checked(int(np.abs(steps).sum()) * grid, "a repetition reaching")
            return Repetition(offsets=np.cumsum(steps * grid, axis=0))
        raise _Bad(f"a repetition of type {kind} (the format defines 0..11)")


class _Taken:
    """The fields of one run of records, each taken from the segment's when first asked for (a field
    no candidate gives: zeros)."""

    def __init__(self, fields: dict[str, np.ndarray | None], taken: slice | np.ndarray, n: int) -> None:
        self.fields, self.taken, self.n = fields, taken, n

    def __getitem__(self, name: str) -> np.ndarray:
        v = self.fields[name]
        return np.zeros(self.n, np.int64) if v is None else v[self.taken]


class _Segment:
    """Complete records as bytes, with what the fast path needs computed once per segment."""

    def __init__(self, raw: bytes) -> None:
        self.raw, self.n = raw, len(raw)
        n = self.n  # a segment is at most MAX_CBLOCK bytes: positions fit int32
        self.b = np.frombuffer(raw + bytes(32), np.uint8)  # zeros after: no field read runs off the end
        starts = np.flatnonzero(self.b[:n] == RECTANGLE)
        self.end, ok, fields = self._fields(starts)
        self.starts = starts  # every byte that could start a record, ``ok`` where of the fast form
        self.fields = fields  # decoded once, taken by each run (``None``: a field no candidate gives)
        slot = np.full(n + 2, -1, np.int32)  # the candidate starting at each byte, if any
        slot[starts] = np.arange(starts.size, dtype=np.int32)
        follows = slot[np.minimum(self.end, n + 1)]  # the candidate at each one's end, if any
        nodes = ok & (follows >= 0) & ok[np.maximum(follows, 0)]
        self.follows = np.where(nodes, follows, starts.size)
        self.ok = ok

    def _read(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The unsigned integers at ``q``: their values, where each ends, and whether each ends within
        :data:`MAX_INT_BYTES` bytes (a longer one is no fast-form record's, its value and end are
        then of no use). One gather per byte of the longest; an integer running past the segment
        ends in the zeros after it, at or beyond ``n + 1``, which the record's end check refuses."""
        v = np.zeros(q.size, np.int64)
        e = q.copy()
        at = np.minimum(q, self.n)  # from the segment's end on, zeros: an integer of one byte
        going = np.ones(q.size, bool)  # the integer has not ended before byte k
        for k in range(MAX_INT_BYTES):
            byte = self.b[at + k]
            if k:
                byte *= going
            v |= (byte & 0x7F).astype(np.int64) << 7 * k
            e += going
            going &= byte >= 0x80
            if not going.any():
                break
        return v, e, ~going

    def _fields(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """For RECTANGLE records at ``p``: their ends, whether each is of the fast form (complete,
        short integers, a lattice repetition), and their fields."""
        b = self.b
        info = b[np.minimum(p + 1, self.n)].astype(np.int64)
        q = p + 2
        ok = p + 2 <= self.n
        out: dict[str, np.ndarray | None] = {"info": info}

        def integer(has: np.ndarray, name: str) -> None:
            """The field ``name`` where ``has``, decoded at those candidates only (a field that few
            records give, a modal one, costs what those few cost)."""
            nonlocal q, ok
            which = np.flatnonzero(has)
            if not which.size:  # a field no record gives: zeros, and nothing to step over
                out[name] = None
                return
            if which.size == p.size:
                out[name], q, short = self._read(q)
                ok &= short
                return
            v = np.zeros(p.size, np.int64)
            v[which], e, short = self._read(q[which])
            ok[which] &= short
            out[name] = v
            q = q.copy()
            q[which] = e

        for bit, name in ((_L, "layer"), (_D, "datatype"), (_W, "w"), (_H, "h"), (_X, "x"), (_Y, "y")):
            integer((info & bit) != 0, name)
        ok &= ~((info & _S != 0) & (info & _H != 0))
        has_r = (info & _R) != 0
        kind = np.where(has_r, b[np.minimum(q, self.n)], 0)
        ok &= _LATTICE[kind]
        kind = kind.astype(np.int64)
        q = np.where(has_r, q + 1, q)
        out["rep"] = kind
        slots = [(kind > 0, np.zeros(p.size, bool)), ((kind > 0) & (kind != 9), kind == 9),
                 (kind == 1, kind == 8), (kind == 1, kind == 8)]
        for s, (plain, delta) in enumerate(slots):
            integer(plain, f"u{s}")
            form2 = delta & ((b[np.minimum(q, self.n)] & 1) != 0)
            integer(delta, f"g{s}")
            integer(form2, f"h{s}")
            out[f"f{s}"] = form2
        ok &= q <= self.n
        return q, ok, out

    def _chain(self, p: int) -> np.ndarray:
        """The fast-form records that follow one another from ``p`` (at most :data:`RUN`), as indices
        into the candidate starts: each candidate's successor is the candidate at its end.

        Over a window of candidates that grows until the chain ends inside it, the candidates are
        cut into blocks whose records each follow the one before (the next candidate, the common
        case); the chain is followed from block to block by pointer doubling, so its cost is that
        of the window plus that of the blocks, not of a gather per record and doubling step.
        """
        first = int(np.searchsorted(self.starts, p))
        if first == self.starts.size or self.starts[first] != p or not self.ok[first]:
            return np.zeros(0, np.int64)
        window = 4 * MIN_RUN
        while True:
            follows = self.follows[first:first + window] - first
            n = follows.size
            nxt = np.minimum(follows, n)  # n: the chain's end, or beyond the window
            cut = nxt != np.arange(1, n + 1)
            cut[-1] = True
            ends = np.flatnonzero(cut)  # the last candidate of each block
            leave = nxt[ends]  # where the chain goes from each block's end
            jump = np.append(np.where(leave < n, np.searchsorted(ends, np.minimum(leave, n - 1)), ends.size),
                             ends.size)  # ends.size: the chain leaves the window
            path = np.zeros(1, np.int64)
            while path[-1] != ends.size:
                path = np.concatenate([path, jump[path]])
                jump = jump[jump]
            path = path[:np.searchsorted(path, ends.size)]  # the blocks the chain passes, rising
            begin = np.r_[0, leave[path[:-1]]]  # where the chain enters each
            size = ends[path] - begin + 1
            before = np.cumsum(size) - size
            records = np.arange(min(int(size.sum()), RUN))
            at = np.searchsorted(before, records, side="right") - 1
            chain = begin[at] + records - before[at]
            ended = self.follows[first + chain[-1]] == self.starts.size
            if chain.size == RUN or ended or first + n == self.starts.size:
                return first + chain
            window *= 4

    def run(self, p: int, m: Modal, cap: int) -> tuple[int, Batch | None]:
        """The fast-form RECTANGLE records from ``p`` (at most :data:`RUN`) as one batch, ``m`` moved
        past them; ``(p, None)`` where fewer than :data:`MIN_RUN` records from ``p`` are of the fast form."""
        r = self._chain(p)
        if r.size < MIN_RUN:
            return p, None
        whole = r[-1] - r[0] + 1 == r.size  # no candidate inside the run's records: a view will do
        f = _Taken(self.fields, slice(int(r[0]), int(r[-1]) + 1) if whole else r, r.size)
        p = int(self.end[r[-1]])
        info, n = f["info"], r.size
        at = np.arange(n)

        def modal(has: np.ndarray, v: np.ndarray, carry: int, what: str | None) -> np.ndarray:
            """Each record's value: its own where ``has``, else the last one given (``carry`` before
            any; ``what`` names a variable that must have been given)."""
            if has.all():
                return v
            last = np.maximum.accumulate(np.where(has, at, -1))
            out = v[np.maximum(last, 0)]
            if (last < 0).any():
                if what is not None and carry < 0:
                    raise _Bad(f"a RECTANGLE leaves its {what} modal before any record gives it")
                out[last < 0] = carry
            return out

        def signed(v: np.ndarray) -> np.ndarray:
            return np.where(v & 1, -(v >> 1), v >> 1)

        layer = modal(info & _L != 0, f["layer"], m.layer, "layer")
        datatype = modal(info & _D != 0, f["datatype"], m.datatype, "datatype")
        square = info & _S != 0
        w = modal(info & _W != 0, f["w"], m.width, "width")
        h = modal((info & _H != 0) | square, np.where(square, w, f["h"]), m.height, "height")
        for name, v in (("width", w), ("height", h)):
            _checked(int(v.max(initial=0)), f"a {name}")
        xy = []
        for bit, name, carry in ((_X, "x", m.x), (_Y, "y", m.y)):
            has, d = info & bit != 0, signed(f[name])
            _checked(int(np.abs(d).max(initial=0)), f"a RECTANGLE's {name}")
            if m.relative:
                v = carry + np.cumsum(np.where(has, d, 0))
            else:
                v = modal(has, d, carry, None)
            _checked(int(np.abs(v).max(initial=0)), f"a RECTANGLE's {name}")
            xy.append(v)
        kind = f["rep"]
        has_r = info & _R != 0
        given = has_r & (kind > 0)

        if not has_r.any():  # no record of the run repeats: one copy each
            reps = [np.broadcast_to(np.int64(v), n) for v in (1, 1, 0, 0, 0, 0, -1)]  # read-only views
            table = np.zeros((0, 2), np.int64)
        else:
            def delta(s: int) -> tuple[np.ndarray, np.ndarray]:
                g, hh, form2 = f[f"g{s}"], f[f"h{s}"], f[f"f{s}"]
                d, mag = (g >> 1) & 7, g >> 4
                return (np.where(form2, np.where(g & 2, -(g >> 2), g >> 2), _DX[d] * mag),
                        np.where(form2, signed(hh), _DY[d] * mag))

            u0, u1, u2, u3 = (f[f"u{s}"] for s in range(4))
            g1, g2, g3 = delta(1), delta(2), delta(3)
            zero = np.zeros(n, np.int64)
            nx = np.select([kind == 3, kind > 0], [1, u0 + 2], 1)
            ny = np.select([kind == 3, (kind == 1) | (kind == 8)], [u0 + 2, u1 + 2], 1)
            ax = np.select([(kind == 1) | (kind == 2), kind == 8, kind == 9],
                           [np.where(kind == 1, u2, u1), g2[0], g1[0]], 0)
            ay = np.select([kind == 8, kind == 9], [g2[1], g1[1]], 0)
            bx = np.where(kind == 8, g3[0], 0)
            by = np.select([kind == 1, kind == 3, kind == 8], [u3, u1, g3[1]], 0)
            if (nx.astype(float) * ny > cap).any():
                raise _Bad(f"a repetition of more than {cap} copies")
            reach = (nx - 1).astype(float) * (np.abs(ax) + np.abs(ay)) + (ny - 1).astype(float) * (
                np.abs(bx) + np.abs(by))
            _checked(int(reach.max(initial=0)), "a repetition reaching")
            reps = [nx, ny, ax, ay, bx, by, zero - 1]
            table = np.zeros((0, 2), np.int64)
            last = np.maximum.accumulate(np.where(given, at, -1))
            reuse = has_r & (kind == 0)
            if (reuse & (last < 0)).any():
                before = m.repetition
                if before is None:
                    raise _Bad("a RECTANGLE reuses the modal repetition before any record gives one")
                if before.offsets is not None:
                    table = before.offsets
                listed = before.offsets is not None
                cv = [before.count if listed else before.nx, 1 if listed else before.ny, *before.a, *before.b,
                      0 if listed else -1]
            src = np.maximum(last, 0)
            for k, v in enumerate(reps):
                filled = np.where(reuse, v[src], v)
                if (reuse & (last < 0)).any():
                    filled[reuse & (last < 0)] = cv[k]
                reps[k] = np.where(has_r, filled, [1, 1, 0, 0, 0, 0, -1][k])
        batch = _batch(m.cell, [layer, datatype, xy[0], xy[1], w, h, *reps], table)
        m.layer, m.datatype, m.width, m.height = (int(a[-1]) for a in (layer, datatype, w, h))
        m.x, m.y = int(xy[0][-1]), int(xy[1][-1])
        if given.any():  # the last repetition given becomes the modal one
            k = int(np.flatnonzero(given)[-1])
            m.repetition = Repetition(int(nx[k]), int(ny[k]), (int(ax[k]), int(ay[k])),
                                      (int(bx[k]), int(by[k])))
        return p, batch


class _Sink:
    """What a walk over the records reports to (the scan keeps structure, a read keeps rectangles)."""

    def cell(self, key: Any, where: int, at: int) -> None: ...

    def rectangles(self, batch: Batch) -> None: ...

    def placement(self, cell: Any, target: Any, x: int, y: int, rep: Repetition | None) -> None: ...

    def record(self, rtype: int, where: int, name: bytes | None = None,
               number: int | None = None) -> None: ...


def _walk(seg: _Segment, m: Modal, sink: _Sink, cap: int, offset: int, nested: bool
          ) -> tuple[int, bool]:
    """Decode ``seg``'s records from its start into ``sink``; ``(where it stopped, at a CBLOCK)``:
    at its end, before a record cut at the end of the bytes, or (``nested`` False) before a CBLOCK.
    ``offset``: the file offset of ``seg`` (``-1`` inside a CBLOCK, whose records are located by it)."""
    p = 0
    c = _Cursor(seg.raw)
    while p < seg.n:
        rtype = seg.raw[p]
        where = offset + p if offset >= 0 else -1
        try:
            if rtype == RECTANGLE:
                q, batch = seg.run(p, m, cap)
                if batch is None:
                    c.pos = p + 1
                    batch, q = _rectangle(c, m, cap)
                sink.record(RECTANGLE, where)
                sink.rectangles(batch)
                p = q
                continue
            if rtype == CBLOCK:
                if nested:
                    raise _Bad("a CBLOCK inside a CBLOCK")
                return p, True
            c.pos = p + 1
            if rtype in (13, 14):
                key: Any = c.uint() if rtype == 13 else c.string()
                m.reset(key)
                sink.cell(key, where, p)
            elif rtype in (15, 16):
                m.relative = rtype == 16
            elif rtype in (PLACEMENT, PLACEMENT_T):
                _placement(c, m, sink, rtype)
            elif rtype in _TABLE_OF:
                name = c.string()
                number = c.uint() if rtype % 2 == 0 else None
                if rtype in (11, 12):
                    for _ in range(2):  # the layer and datatype intervals
                        kind = c.uint()
                        if kind > 4:
                            raise _Bad(f"a LAYERNAME interval of type {kind} (the format defines 0..4)")
                        for _ in range((kind > 0) + (kind == 4)):
                            c.uint()
                sink.record(rtype, where, name, number)
            elif rtype == 0:
                pass
            elif rtype in REFUSED:
                raise _Bad(f"holds a {REFUSED[rtype]} record, which labflow's verify reader does not read "
                           f"(a handoff OASIS holds rectangles and placements only)")
            elif rtype == 1:
                raise _Bad("a second START record")
            elif rtype == 2:
                raise _Bad("an END record before the file's last 256 bytes")
            else:
                raise _Bad(f"record type {rtype}, which the format does not define")
            if rtype not in _TABLE_OF:
                sink.record(rtype, where)
            p = c.pos
        except _Short:
            return p, False
        except _Bad as e:
            raise _Bad(f"{'' if offset < 0 else f'byte {offset + p}: '}{e}") from None
    return p, False


def _rectangle(c: _Cursor, m: Modal, cap: int) -> tuple[Batch, int]:
    """One RECTANGLE record read field by field (after its type byte)."""
    info = c.byte()
    layer = c.uint() if info & _L else m.layer
    datatype = c.uint() if info & _D else m.datatype
    w = c.uint() if info & _W else m.width
    if info & _S and info & _H:
        raise _Bad("a square RECTANGLE that also gives a height")
    h = w if info & _S else c.uint() if info & _H else m.height
    x = c.sint() if info & _X else None
    y = c.sint() if info & _Y else None
    rep = None
    if info & _R:
        rep = c.repetition(cap) or m.repetition
        if rep is None:
            raise _Bad("a RECTANGLE reuses the modal repetition before any record gives one")
    for value, what in ((layer, "layer"), (datatype, "datatype"), (w, "width"), (h, "height")):
        if value < 0:
            raise _Bad(f"a RECTANGLE leaves its {what} modal before any record gives it")
        _checked(value, f"a {what}")
    for d, what in ((x, "x"), (y, "y")):
        if d is not None:
            _checked(d, f"a RECTANGLE's {what}")
    if x is not None:
        m.x = _checked(m.x + x if m.relative else x, "a RECTANGLE's x")
    if y is not None:
        m.y = _checked(m.y + y if m.relative else y, "a RECTANGLE's y")
    m.layer, m.datatype, m.width, m.height = layer, datatype, w, h
    if rep is not None:
        m.repetition = rep
    return _one(m.cell, layer, datatype, m.x, m.y, w, h, rep), c.pos


def _placement(c: _Cursor, m: Modal, sink: _Sink, rtype: int) -> None:
    info = c.byte()
    target = m.placed
    if info & 0x80:
        target = c.uint() if info & 0x40 else c.string()
    elif target is None:
        raise _Bad("a PLACEMENT leaves its cell modal before any placement gives one")
    if rtype == PLACEMENT:
        if info & 0x07:
            raise _Bad("a PLACEMENT rotated or mirrored, which labflow's verify reader does not read")
    else:
        if info & 0x07:
            raise _Bad("a PLACEMENT magnified, rotated or mirrored, which labflow's verify reader does not "
                       "read")
    x = c.sint() if info & 0x20 else None
    y = c.sint() if info & 0x10 else None
    rep = None
    if info & 0x08:
        rep = c.repetition(MAX_PLACEMENTS) or m.repetition
        if rep is None:
            raise _Bad("a PLACEMENT reuses the modal repetition before any record gives one")
        m.repetition = rep
    if x is not None:
        m.px = _checked(m.px + x if m.relative else x, "a PLACEMENT's x")
    if y is not None:
        m.py = _checked(m.py + y if m.relative else y, "a PLACEMENT's y")
    m.placed = target
    if m.cell is None:
        raise _Bad("a PLACEMENT outside any cell")
    sink.placement(m.cell, target, m.px, m.py, rep)


@dataclass
class Piece:
    """A segment of the file: ``offset`` and ``size`` of its bytes (compressed, for a CBLOCK, which
    inflates to ``inflated`` bytes), and the modal variables at its start."""

    offset: int
    size: int
    inflated: int
    modal: Modal


@dataclass
class Cell:
    """A cell's pieces, its rectangles and its placements.

    Each piece is ``[index into Scanned.pieces, first byte, end byte]`` of the cell's records in that
    piece's bytes (inflated, for a CBLOCK): from its CELL record, or from the piece's start where the
    cell began in an earlier piece, to the next CELL record (``-1``: to the piece's end).
    """

    pieces: list[list[int]] = field(default_factory=list)
    rectangles: int = 0
    refs: list[tuple[Any, int, int]] = field(default_factory=list)


Tally = Callable[[int, Any, tuple[np.ndarray, ...]], None]


class _Structure(_Sink):
    def __init__(self, cap: int, tally: Tally | None = None) -> None:
        self.cap, self.tally = cap, tally
        self.cells: dict[Any, Cell] = {}
        self.piece = -1
        self.names: list[tuple[int, bytes, int | None, int]] = []
        self.first: dict[int, int] = {}
        self.runs: dict[int, int] = {}  # table -> how many separate runs of its records
        self.last = -1
        self.current: Cell | None = None
        self.began = (-1, 0)  # the piece and byte of the current cell's CELL record

    def cell(self, key: Any, where: int, at: int) -> None:
        if key in self.cells:
            raise _Bad(f"cell {key!r} is defined twice")
        if self.current is not None and self.current.pieces and self.current.pieces[-1][0] == self.piece:
            self.current.pieces[-1][2] = at
        self.current = self.cells[key] = Cell()
        self.began = (self.piece, at)

    def rectangles(self, batch: Batch) -> None:
        if batch.cell is None:
            raise _Bad("a RECTANGLE outside any cell")
        cell = self.cells[batch.cell]
        if not cell.pieces or cell.pieces[-1][0] != self.piece:
            cell.pieces.append([self.piece, self.began[1] if self.began[0] == self.piece else 0, -1])
        total = int(batch.counts.sum())
        cell.rectangles += total
        if cell.rectangles > self.cap:
            raise _Bad(f"cell {batch.cell!r} holds more rectangles than the layout's {self.cap} pixels")
        if self.tally is not None:
            for lo in range(0, total, RUN):
                self.tally(self.piece, batch.cell, batch.rectangles(lo, min(lo + RUN, total)))

    def placement(self, cell: Any, target: Any, x: int, y: int, rep: Repetition | None) -> None:
        refs = self.cells[cell].refs
        rep = rep or Repetition()
        if len(refs) + rep.count > MAX_PLACEMENTS:
            raise _Bad(f"more than {MAX_PLACEMENTS} placements in cell {cell!r}")
        if rep.offsets is not None:
            offsets = [tuple(int(v) for v in o) for o in rep.offsets]
        else:
            offsets = [(i * rep.a[0] + j * rep.b[0], i * rep.a[1] + j * rep.b[1])
                       for j in range(rep.ny) for i in range(rep.nx)]
        refs += [(target, x + dx, y + dy) for dx, dy in offsets]

    def record(self, rtype: int, where: int, name: bytes | None = None, number: int | None = None) -> None:
        table = _TABLE_OF.get(rtype, -1)
        if table >= 0:
            self.first.setdefault(table, where)
            if table != self.last:
                self.runs[table] = self.runs.get(table, 0) + 1
            if table == 0:
                assert name is not None
                self.names.append((rtype, name, number, where))
        self.last = table


class _Collect(_Sink):
    def __init__(self, cell: Any) -> None:
        self.want = cell
        self.batches: list[Batch] = []

    def rectangles(self, batch: Batch) -> None:
        if batch.cell == self.want:
            self.batches.append(batch)


@dataclass
class Scanned:
    """The cells of a scanned OASIS file (by name), its database unit and its one top cell."""

    path: Path
    cells: dict[str, Cell]
    top: str
    unit_m: float
    precision_m: float
    pieces: list[Piece]
    keys: dict[str, Any]  # name -> the key its records use (a reference number or the name)
    cap: int

    @property
    def references(self) -> int:
        return sum(len(c.refs) for c in self.cells.values())

    def read(self, piece: list[int], name: str) -> Iterator[tuple[np.ndarray, ...]]:
        """``(x0, y0, x1, y1, layer, datatype)`` (int64, nm) of cell ``name``'s rectangles in ``piece``
        (one of :attr:`Cell.pieces`), at most :data:`RUN` at a time.

        Raises
        ------
        InputError
            Where the file changed since it was scanned.
        """
        sink = _Collect(self.keys[name])
        index, begin, end = piece
        pc = self.pieces[index]
        modal = Modal() if begin else dataclasses.replace(pc.modal)  # a CELL record at begin resets it
        try:
            seg = _Segment(_piece_bytes(self.path, pc)[begin:None if end < 0 else end])
            _walk(seg, modal, sink, self.cap, -1, pc.inflated >= 0)
        except (_Bad, OSError) as e:
            raise InputError(f"{self.path}: the file changed while it was read ({e})") from e
        for batch in sink.batches:
            total = int(batch.counts.sum())
            for lo in range(0, total, RUN):
                yield batch.rectangles(lo, min(lo + RUN, total))


def _inflate(raw: bytes, size: int, where: str) -> bytes:
    z = zlib.decompressobj(-15)
    try:
        out = z.decompress(raw, size + 1)
    except zlib.error as e:
        raise _Bad(f"{where} is not DEFLATE data ({e})") from None
    if len(out) != size:
        raise _Bad(f"{where} inflates to {'more than ' if len(out) > size else ''}{min(len(out), size)} "
                   f"bytes; it declares {size}")
    if not z.eof or z.unused_data:
        raise _Bad(f"{where}: its DEFLATE stream does not end where its {len(raw)} declared bytes do")
    return out


def _piece_bytes(path: Path, pc: Piece) -> bytes:
    with open(path, "rb") as f:
        raw = os.pread(f.fileno(), pc.size, pc.offset)
    if len(raw) != pc.size:
        raise _Bad("fewer bytes than when it was scanned")
    return _inflate(raw, pc.inflated, f"the CBLOCK at byte {pc.offset}") if pc.inflated >= 0 else raw


def _signature(path: Path, size: int, scheme: int) -> int:
    """CRC32 (scheme 1) or the byte sum modulo 2**32 (scheme 2) of every byte before the last four."""
    value = 0
    with open(path, "rb") as f:
        left = size - 4
        while left > 0:
            chunk = f.read(min(left, 1 << 24))
            if not chunk:
                raise _Bad("the file shrank while it was read")
            left -= len(chunk)
            if scheme == 1:
                value = zlib.crc32(chunk, value)
            else:
                value = (value + int(np.frombuffer(chunk, np.uint8).sum(dtype=np.uint64))) & 0xFFFFFFFF
    return value


def _tables(c: _Cursor) -> list[tuple[int, int]]:
    return [(c.uint(), c.uint()) for _ in TABLES]


def _head(path: Path, size: int) -> tuple[int, float, list[tuple[int, int]]]:
    """The START record's end, database unit (m) and table offsets; the END record and signature checked."""
    with open(path, "rb") as f:
        head = f.read(min(size, 4096))
        f.seek(size - END_BYTES)
        end = f.read(END_BYTES)
    if not head.startswith(MAGIC):
        raise _Bad("does not begin with the OASIS magic %SEMI-OASIS")
    scheme = end[-5]  # the validation scheme, when the file ends in a 4-byte signature
    if scheme in (1, 2):  # checked first: a damaged byte anywhere is told as such
        declared = int.from_bytes(end[-4:], "little")
        actual = _signature(path, size, scheme)
        if declared != actual:
            raise _Bad(f"its validation signature ({'CRC32' if scheme == 1 else 'checksum32'}) "
                       f"{declared:08x} differs from that of its bytes, {actual:08x}: the file is damaged")
    c = _Cursor(head, len(MAGIC))
    try:
        if c.byte() != 1:
            raise _Bad("has no START record after its magic")
        version = c.string()
        if version != b"1.0":
            raise _Bad(f"START gives version {version!r}; labflow reads OASIS 1.0")
        unit = c.real()
        if not (np.isfinite(unit) and unit > 0):
            raise _Bad(f"START gives {unit} grid steps per micron")
        flag = c.uint()
        if flag > 1:
            raise _Bad(f"START gives offset-flag {flag} (the format defines 0 or 1)")
        tables = _tables(c) if flag == 0 else []
    except _Short:
        raise _Bad("its START record is cut short") from None
    start = c.pos
    if start > size - END_BYTES:
        raise _Bad("its START record runs into its END record")
    e = _Cursor(end)
    try:
        if e.byte() != 2:
            raise _Short
        if flag == 1:
            tables = _tables(e)
        pad = e.uint()  # the padding string's length, then its bytes
        e.pos += pad
        scheme = e.uint()
    except (_Short, _Bad):
        raise _Bad(f"does not end in a {END_BYTES}-byte END record with a validation signature (truncated "
                   f"or damaged)") from None
    if scheme == 0:
        raise _Bad("END declares no validation signature; labflow verifies only files that carry a "
                   "CRC32 or checksum32")
    if scheme > 2 or e.pos != END_BYTES - 4:
        raise _Bad(f"its END record is not {END_BYTES} bytes ending in a validation scheme (1 or 2) and a "
                   f"4-byte validation signature (truncated or damaged)")
    return start, 1e-6 / unit, tables


def scan(path: Path | str, cap: int, tally: Tally | None = None, jobs: int = 1) -> Scanned:
    """The cells, placements and database unit of an OASIS file of rectangles, every declared size,
    offset and signature checked.

    Parameters
    ----------
    cap
        The most rectangles (or copies in one repetition) a cell may hold: the layout's pixels.
    tally
        Called with ``(piece index, cell key, rectangles)`` for the rectangles as they are decoded, in
        the batches :meth:`Scanned.read` yields for that piece and cell (``(x0, y0, x1, y1, layer,
        datatype)``, int64, nm; the key is :attr:`Scanned.keys`' of the cell's name), so that a caller
        can learn from the one decode what it would otherwise read again. A rectangle is tallied
        only once the scan has checked its record; a file the scan refuses may have been tallied
        in part.
    jobs
        Above 1, a second thread inflates and indexes the next CBLOCK while one is walked (the
        walk itself, and every check, stay in file order).

    Raises
    ------
    InputError
        In one line, for a damaged file and for anything this reader does not read (see the module
        docstring), with the byte where it is.
    """
    path = Path(path)
    try:
        return _scan(path, cap, tally, jobs)
    except _Bad as e:
        raise InputError(f"{path}: {e}") from None
    except OSError as e:
        raise InputError(f"{path}: cannot be read ({e})") from None


def _scan(path: Path, cap: int, tally: Tally | None, jobs: int) -> Scanned:
    size = path.stat().st_size
    if size < len(MAGIC) + 8 + END_BYTES:
        raise _Bad(f"is {size} bytes, too few for an OASIS file (truncated?)")
    start, precision, tables = _head(path, size)
    body_end = size - END_BYTES
    s = _Structure(cap, tally)
    pieces: list[Piece] = []
    m = Modal()
    at = start
    ahead: dict[tuple[int, int, int], Future[_Segment]] = {}
    with open(path, "rb") as f, ThreadPoolExecutor(1) if jobs > 1 else nullcontext() as pool:
        fd = f.fileno()
        while at < body_end:
            raw = os.pread(fd, min(SEGMENT, body_end - at), at)
            snapshot = dataclasses.replace(m)
            s.piece = len(pieces)
            p, cblock = _walk(_Segment(raw), m, s, cap, at, False)
            if p:
                pieces.append(Piece(at, p, -1, snapshot))
            if cblock:
                c = _Cursor(raw, p + 1)
                try:
                    kind, inflated, packed = c.uint(), c.uint(), c.uint()
                except _Short:
                    if p == 0 and at + len(raw) == body_end:
                        raise _Bad(f"byte {at}: its CBLOCK header runs into the END record") from None
                    at += p
                    continue
                where = f"the CBLOCK at byte {at + p}"
                if kind != 0:
                    raise _Bad(f"{where} gives compression type {kind}; the format defines only 0 (DEFLATE)")
                if inflated > MAX_CBLOCK:
                    raise _Bad(f"{where} declares {inflated} bytes inflated, more than labflow reads "
                               f"({MAX_CBLOCK})")
                data = at + c.pos
                if packed > body_end - data:
                    raise _Bad(f"{where} declares {packed} compressed bytes; {body_end - data} remain "
                               f"before the END record")
                pc = Piece(data, packed, inflated, dataclasses.replace(m))
                s.piece = len(pieces)
                pieces.append(pc)
                s.record(CBLOCK, at + p)
                job = ahead.pop((data, packed, inflated), None)
                if pool is not None:  # the next CBLOCK inflated and indexed while this one is walked
                    ahead.clear()
                    nxt = _cblock_at(fd, data + packed, body_end)
                    if nxt is not None:
                        ahead[nxt] = pool.submit(_segment_of, path, *nxt)
                inner = job.result() if job is not None else _segment_of(path, data, packed, inflated)
                try:
                    q, _ = _walk(inner, m, _Located(s, at + p), cap, -1, True)
                except _Bad as e:
                    raise _Bad(f"{where}: {e}") from None
                if q != inner.n:
                    raise _Bad(f"{where}: a record at its byte {q} runs past the CBLOCK's end")
                at = data + packed
            elif p == 0:
                raise _Bad(f"byte {at}: a record runs " + ("into the END record (truncated or damaged)"
                                                          if at + len(raw) == body_end else
                                                          f"over {SEGMENT} bytes"))
            else:
                at += p
    return _resolve(path, s, tables, precision, pieces, cap)


def _segment_of(path: Path, data: int, packed: int, inflated: int) -> _Segment:
    return _Segment(_piece_bytes(path, Piece(data, packed, inflated, Modal())))


def _cblock_at(fd: int, at: int, body_end: int) -> tuple[int, int, int] | None:
    """``(data offset, compressed, inflated bytes)`` of a CBLOCK at ``at`` worth reading ahead (its
    header whole and within the declared limits, at most :data:`SEGMENT` bytes inflated), else
    ``None``; the scan checks it again when it gets there."""
    c = _Cursor(os.pread(fd, min(32, max(body_end - at, 0)), at))
    try:
        if c.byte() != CBLOCK:
            return None
        kind, inflated, packed = c.uint(), c.uint(), c.uint()
    except (_Short, _Bad):
        return None
    data = at + c.pos
    worth = kind == 0 and inflated <= SEGMENT and packed <= body_end - data
    return (data, packed, inflated) if worth else None


class _Located(_Sink):
    """A sink for a CBLOCK's records: each located at the CBLOCK's own offset."""

    def __init__(self, inner: _Structure, where: int) -> None:
        self.inner, self.where = inner, where

    def cell(self, key: Any, where: int, at: int) -> None:
        self.inner.cell(key, self.where, at)

    def rectangles(self, batch: Batch) -> None:
        self.inner.rectangles(batch)

    def placement(self, cell: Any, target: Any, x: int, y: int, rep: Repetition | None) -> None:
        self.inner.placement(cell, target, x, y, rep)

    def record(self, rtype: int, where: int, name: bytes | None = None, number: int | None = None) -> None:
        self.inner.record(rtype, self.where, name, number)


def _text(raw: bytes) -> str:
    if not raw or not all(0x21 <= b <= 0x7E for b in raw):
        raise _Bad(f"a cell name {raw[:40]!r} that is not printable ASCII")
    return raw.decode("ascii")


def _resolve(path: Path, s: _Structure, tables: list[tuple[int, int]], precision: float, pieces: list[Piece],
             cap: int) -> Scanned:
    """Names for the cells, the table offsets checked, the top cell found."""
    for k, (strict, offset) in enumerate(tables):
        if strict > 1:
            raise _Bad(f"the {TABLES[k]} table's flag is {strict} (the format defines 0 or 1)")
        if offset and s.first.get(k) != offset:
            raise _Bad(f"the {TABLES[k]} table is declared at byte {offset}, but its first record is "
                       f"{'at byte ' + str(s.first[k]) if k in s.first else 'nowhere'}")
        if strict and offset and s.runs.get(k, 0) > 1:
            raise _Bad(f"the strict {TABLES[k]} table at byte {offset} is broken by other records")
    kinds = {t for t, _, _, _ in s.names}
    if len(kinds) > 1:
        raise _Bad("CELLNAME records both with and without reference numbers")
    by_number: dict[int, str] = {}
    names: set[str] = set()
    for i, (_, raw, number, _) in enumerate(s.names):
        name = _text(raw)
        n = i if number is None else number
        if n in by_number or name in names:
            raise _Bad(f"two CELLNAME records give {'number ' + str(n) if n in by_number else name!r}")
        by_number[n] = name
        names.add(name)

    def named(key: Any) -> str:
        if isinstance(key, int):
            if key not in by_number:
                raise _Bad(f"cell number {key} has no CELLNAME record")
            return by_number[key]
        return _text(key)

    cells: dict[str, Cell] = {}
    keys: dict[str, Any] = {}
    for key, cell in s.cells.items():
        name = named(key)
        if name in cells:
            raise _Bad(f"cell {name!r} is defined twice")
        cell.refs = [(named(t), x, y) for t, x, y in cell.refs]
        cells[name], keys[name] = cell, key
    placed = {r[0] for c in cells.values() for r in c.refs}
    missing = sorted(placed - set(cells))
    if missing:
        raise _Bad(f"places cell {missing[0]!r}, which it does not define")
    tops = [n for n in cells if n not in placed]
    if len(tops) != 1:
        raise _Bad(f"has {len(tops)} top cells; a writer needs exactly one")
    if any(cells[r[0]].refs for r in cells[tops[0]].refs):
        raise _Bad("places cells more than one level below the top cell, which labflow's verify reader "
                   "does not read")
    return Scanned(path, cells, tops[0], 1e-6, precision, pieces, keys, cap)
