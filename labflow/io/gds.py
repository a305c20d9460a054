"""GDSII out and GDSII/OASIS in: a direct numpy stream writer of rectangles, and a gdstk reader.

Only the records a pixel layout needs are written: HEADER, BGNLIB, LIBNAME, UNITS, BGNSTR, STRNAME,
BOUNDARY (LAYER, DATATYPE, XY with the closing vertex, ENDEL), SREF (SNAME, XY), ENDSTR, ENDLIB
(GDSII Stream Format release 6). Each rectangle is one 64-byte BOUNDARY element built in a numpy
structured array, so the cost is a few array passes per block, not a Python call per shape.
Reading (:func:`read_vector`) goes through gdstk, a reader independent of this writer.
"""

from __future__ import annotations

import datetime as dt
import re
import struct
import tempfile
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from operator import attrgetter
from pathlib import Path
from typing import BinaryIO

import numpy as np

from labflow.errors import InputError

MAX_LAYER = 32767  # GDSII layer and datatype are signed 16-bit
NAME = re.compile(r"^[A-Za-z0-9_?$]{1,32}$")  # cell names: ASCII, no spaces, at most 32 characters

# one BOUNDARY element as 16 big-endian 32-bit words: BOUNDARY, LAYER hdr, layer|DATATYPE hdr len,
# DATATYPE hdr|datatype, XY hdr, 5 vertices (10 words), ENDEL
_TEMPLATE = np.array([0x0004_0800, 0x0006_0D02, 0x0000_0006, 0x0E02_0000, 0x002C_1003] + [0] * 10
                     + [0x0004_1100], dtype=np.int64).astype(np.uint32).view(np.int32)


def real8(value: float) -> bytes:
    """``value`` in the GDSII 8-byte real: sign bit, excess-64 base-16 exponent, 56-bit mantissa."""
    if value == 0:
        return bytes(8)
    sign, value = (0x80, -value) if value < 0 else (0, value)
    exponent = 64
    while value >= 1:
        value /= 16
        exponent += 1
    while value < 1 / 16:
        value *= 16
        exponent -= 1
    mantissa = round(value * 2**56)
    if mantissa >= 2**56:
        mantissa, exponent = mantissa >> 4, exponent + 1
    return bytes([sign | exponent]) + mantissa.to_bytes(7, "big")


def _record(rtype: int, dtype: int, payload: bytes = b"") -> bytes:
    if len(payload) % 2:
        payload += b"\0"
    return struct.pack(">HBB", 4 + len(payload), rtype, dtype) + payload


def _stamp(now: dt.datetime) -> bytes:
    t = (now.year, now.month, now.day, now.hour, now.minute, now.second)
    return struct.pack(">12h", *t, *t)


def cell_name(text: str) -> str:
    """``text`` made a valid cell name: ASCII letters, digits and ``_``, at most 32 characters."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", text)[:32] or "TOP"
    return name if name[0].isalpha() else f"L{name}"[:32]


def pack_boundaries(x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray,
                    layer: np.ndarray, datatype: np.ndarray) -> np.ndarray:
    """BOUNDARY elements of axis-aligned rectangles as one byte array (64 bytes each).

    Parameters
    ----------
    x0, y0, x1, y1
        Corners in database units (nm), ``x0 < x1`` and ``y0 < y1``; the vertices are written
        counter-clockwise from (x0, y0) with the closing vertex repeated, as GDSII requires.
    layer, datatype
        Per rectangle (or scalars), 0..32767.
    """
    n = np.size(x0)
    words = np.empty((16, n), np.int32)  # word-major: each word is one contiguous row to fill
    words[:] = _TEMPLATE[:, None]
    words[2] = (np.asarray(layer, np.int32) << 16) | 6
    words[3] = _TEMPLATE[3] | np.asarray(datatype, np.int32)
    for row, v in zip(range(5, 15), (x0, y0, x1, y0, x1, y1, x0, y1, x0, y0)):
        words[row] = v
    out = np.empty((n, 16), ">i4")
    out[:] = words.T  # element-major and big-endian in one pass
    return out.view(np.uint8)


class GdsWriter:
    """Write a GDSII library to an open binary file, one cell at a time.

    Database unit 1 nm, user unit 1 µm. Use as::

        w = GdsWriter(f, "LIB"); w.begin_cell("A"); w.rectangles(...); w.end_cell(); w.close()
    """

    def __init__(self, file: BinaryIO, library: str, now: dt.datetime | None = None,
                 dbu_m: float = 1e-9, user_unit_m: float = 1e-6) -> None:
        self.file = file
        self._stamp = _stamp(now or dt.datetime.now(dt.timezone.utc))
        self._open: str | None = None
        self.cells: list[str] = []
        self.references = 0
        self.elements = 0
        self.file.write(_record(0x00, 0x02, struct.pack(">h", 600)) + _record(0x01, 0x02, self._stamp)
                        + _record(0x02, 0x06, library.encode("ascii"))
                        + _record(0x03, 0x05, real8(dbu_m / user_unit_m) + real8(dbu_m)))

    def begin_cell(self, name: str) -> None:
        """Start cell ``name`` (ASCII, no spaces, unique in the library)."""
        if not NAME.match(name) or name in self.cells:
            raise InputError(f"GDS cell name {name!r} must be unique, ASCII letters/digits/_ and at most 32 "
                             f"characters")
        if self._open is not None:
            raise InputError(f"GDS cell {self._open} is still open; end it before {name}")
        self.file.write(_record(0x05, 0x02, self._stamp) + _record(0x06, 0x06, name.encode("ascii")))
        self._open = name
        self.cells.append(name)

    def rectangles(self, x0, y0, x1, y1, layer, datatype) -> None:
        """Axis-aligned rectangles (nm) into the open cell; see :func:`pack_boundaries`."""
        self.file.write(pack_boundaries(x0, y0, x1, y1, layer, datatype).data)
        self.elements += int(np.size(x0))

    def reference(self, cell: str, x: int, y: int) -> None:
        """An SREF to ``cell`` placed with its origin at (x, y) nm."""
        self.file.write(_record(0x0A, 0x00) + _record(0x12, 0x06, cell.encode("ascii"))
                        + _record(0x10, 0x03, struct.pack(">2i", x, y)) + _record(0x11, 0x00))
        self.references += 1

    def end_cell(self) -> None:
        """Close the open cell."""
        self.file.write(_record(0x07, 0x00))
        self._open = None

    def close(self) -> None:
        """End the library (the file itself stays open for the caller)."""
        if self._open is not None:
            self.end_cell()
        self.file.write(_record(0x04, 0x00))


Chunk = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True, eq=False)
class VectorFile:
    """A GDS or OASIS file as gdstk reads it, with its top cell's polygons flattened chunk by chunk.

    Attributes
    ----------
    top_cells : list of str
        Names of the top cells (a writer needs exactly one).
    cells, references, depth : int
        Cell definitions, references in all cells, and hierarchy depth (1 = flat).
    unit_m, precision_m : float
        User unit and database unit of the file, metres (OASIS: user unit 1 µm by convention).
    undefined : list of str
        Cells referenced but not defined.
    """

    top_cells: list[str]
    cells: int
    references: int
    depth: int
    unit_m: float
    precision_m: float
    undefined: list[str]
    _groups: Callable[[], Iterator[list]] | None = None

    def chunks(self) -> Iterator[Chunk]:
        """``(points nm (N, 2) float64, vertex counts, layer, datatype)``: the top cell's own
        polygons, then those of each reference in turn (transformed), so that only one reference's
        polygons exist in memory at a time."""
        if self._groups is None:
            return
        for polys in self._groups():
            n = len(polys)
            if not n:
                continue
            points = list(map(attrgetter("points"), polys))
            yield (np.concatenate(points), np.fromiter(map(len, points), np.int64, n),
                   np.fromiter(map(attrgetter("layer"), polys), np.int64, n),
                   np.fromiter(map(attrgetter("datatype"), polys), np.int64, n))

    def flat(self) -> Chunk:
        """All polygons of the top cell, flattened, as one chunk."""
        parts = list(self.chunks())
        if not parts:
            e = np.zeros(0, np.int64)
            return np.zeros((0, 2)), e, e, e
        return tuple(np.concatenate([p[i] for p in parts]) for i in range(4))  # type: ignore[return-value]


def _depth(name: str, deps: dict[str, list[str]], seen: tuple = ()) -> int:
    if name in seen:
        return 10**6  # a reference cycle
    return 1 + max((_depth(d, deps, seen + (name,)) for d in deps.get(name, ())), default=0)


def _regroup(ref, cell) -> list:
    """The polygons of ``cell`` placed as reference ``ref`` places its (stand-in) cell."""
    import gdstk

    placed = gdstk.Reference(cell, ref.origin, ref.rotation, ref.magnification, ref.x_reflection)
    placed.repetition = ref.repetition
    return placed.get_polygons()


def _read_gds_cells(path: Path) -> VectorFile:
    """A GDS read one cell at a time: gdstk's raw cells cost no memory until one is read, and
    each cell (with what it references) is read by gdstk from a small GDS of its own, then
    dropped after its last reference. :meth:`VectorFile.chunks` can be run once."""
    import gdstk

    unit, precision = gdstk.gds_units(str(path))
    raw = gdstk.read_rawcells(str(path))
    deps = {n: sorted({d.name for d in rc.dependencies(False)}) for n, rc in raw.items()}
    referenced = {d for ds in deps.values() for d in ds}
    tops = [n for n in raw if n not in referenced]

    def read(name: str, stubs: bool) -> gdstk.Cell:
        lib = gdstk.Library(unit=unit, precision=precision)
        lib.add(raw[name])
        if stubs:  # stand-ins for the cells it references, to read its references alone
            lib.add(*[gdstk.Cell(d) for d in deps[name]])
        else:
            lib.add(*raw[name].dependencies(True))
        with tempfile.TemporaryDirectory() as tmp:
            lib.write_gds(str(Path(tmp) / "cell.gds"))
            cells = gdstk.read_gds(str(Path(tmp) / "cell.gds"), unit=1e-9).cells
        return next(c for c in cells if isinstance(c, gdstk.Cell) and c.name == name)

    shells = {n: read(n, True) for n in raw if deps[n]}  # cells with references: their placements
    n_refs = sum(len(c.references) for c in shells.values())
    undefined = sorted({r.cell.name for c in shells.values() for r in c.references} - set(raw))
    n_cells = len(raw)
    for t in tops:  # a raw cell keeps its bytes once read, and its parents keep it: drop the tops now
        if t in shells:
            raw.pop(t)

    def groups() -> Iterator[list]:
        if tops[0] not in shells:  # a flat file: the top cell is all there is
            yield read(tops[0], False).get_polygons()
            raw.pop(tops[0], None)
            return
        shell = shells[tops[0]]
        yield shell.get_polygons(depth=0)
        uses = Counter(r.cell.name for r in shell.references)
        kept: dict[str, gdstk.Cell] = {}
        for ref in shell.references:
            name = ref.cell.name
            if name not in raw and name not in kept:
                continue
            cell = kept.get(name) or read(name, False)
            uses[name] -= 1
            if uses[name]:
                kept[name] = cell
            else:  # its last use: let gdstk free its bytes
                kept.pop(name, None)
                raw.pop(name, None)
            yield _regroup(ref, cell)

    return VectorFile(tops, n_cells, n_refs, max((_depth(t, deps) for t in tops), default=0),
                      float(unit), float(precision), undefined, groups if len(tops) == 1 else None)


def read_vector(path: Path | str, fmt: str | None = None) -> VectorFile:
    """Read a GDSII (``.gds``) or OASIS (``.oas``) file with gdstk; coordinates come out in nm.

    A GDS is read cell by cell (memory: one cell with its references); an OASIS file is read whole
    by gdstk (about 150 bytes per polygon). An OASIS file's validation signature (CRC32 or
    checksum32), when it has one, is checked first. GDSII declares record lengths (gdstk checks them)
    but no checksum, so a damaged coordinate reads as another valid layout: the layout record keeps
    the file's sha256. gdstk can abort the process on some damaged files; untrusted files are read
    in a child process (:func:`labflow.handoff.import_vector.rasterise_vector_file`).

    Raises
    ------
    InputError
        When gdstk cannot read the file, naming it and the reason.
    """
    import gdstk

    path = Path(path)
    fmt = fmt or ("oasis" if path.suffix.lower() in (".oas", ".oasis") else "gds")
    try:
        if fmt == "gds":
            return _read_gds_cells(path)
        valid, _ = gdstk.oas_validate(str(path))
        if valid is False:
            raise InputError(f"{path}: its OASIS validation signature (CRC32 or checksum) does not match "
                             f"its bytes; the file is damaged, export it again")
        precision = gdstk.oas_precision(str(path))
        lib = gdstk.read_oas(str(path), unit=1e-9)
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001  (gdstk raises plain errors for damaged files)
        raise InputError(f"{path}: gdstk cannot read it as {fmt.upper()} ({e})") from e
    cells = [c for c in lib.cells if isinstance(c, gdstk.Cell)]  # a library read from a file has no RawCell
    tops = [c for c in lib.top_level() if isinstance(c, gdstk.Cell)]

    def groups() -> Iterator[list]:
        yield tops[0].get_polygons(depth=0)
        for r in tops[0].references:
            yield r.get_polygons()

    deps = {c.name: sorted({r.cell if isinstance(r.cell, str) else r.cell.name for r in c.references})
            for c in cells}
    return VectorFile([c.name for c in tops], len(lib.cells), sum(len(c.references) for c in cells),
                      max((_depth(t.name, deps) for t in tops), default=0), 1e-6, float(precision),
                      [r.cell for c in cells for r in c.references if isinstance(r.cell, str)],
                      groups if len(tops) == 1 else None)
