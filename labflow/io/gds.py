"""GDSII out and GDSII/OASIS in: a direct numpy stream writer of rectangles, and a gdstk reader.

Only the records a pixel layout needs are written: HEADER, BGNLIB, LIBNAME, UNITS, BGNSTR, STRNAME,
BOUNDARY (LAYER, DATATYPE, XY with the closing vertex, ENDEL), SREF (SNAME, XY), ENDSTR, ENDLIB
(GDSII Stream Format release 6). Each rectangle is one 64-byte BOUNDARY element built in a numpy
structured array, so the cost is a few array passes per block, not a Python call per shape.
Reading (:func:`read_vector`) goes through gdstk, a reader independent of this writer. Each cell's
own elements are counted first (:func:`cell_counts`) and the hierarchy summed once per cell
(:func:`hierarchy`), so that a file past the DWL 66 rules or the memory budget is refused before
anything is flattened (:func:`check_hierarchy`).
"""

from __future__ import annotations

import datetime as dt
import re
import struct
import tempfile
import warnings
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

    def packed(self, data: bytes | memoryview, n: int) -> None:
        """``n`` BOUNDARY elements already packed (:func:`pack_boundaries`) into the open cell."""
        self.file.write(data)
        self.elements += n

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

MAX_REF_DEPTH = 16  # Heidelberg DWL 66 conversion rule: references nested at most 16 deep
MAX_CELLS_AND_REFS = 8192  # DWL 66: cell definitions plus references, an array counted element by element
# peak memory of an import per flattened polygon and per vertex (gdstk and numpy objects), above the
# peak RSS measured for 10^5 rectangles (820 B each) and 10^5 six-vertex L-shapes (1,320 B each)
POLYGON_BYTES = 600
VERTEX_BYTES = 160


@dataclass(frozen=True)
class CellCounts:
    """What one cell holds itself, read from its elements without expanding any.

    Attributes
    ----------
    polygons, vertices : int
        Its own polygons (a path counted as the polygons it becomes) and their vertices, each
        repetition counted as its number of copies.
    references : tuple of (str, int)
        Each reference as (cell referenced, instances): 1, or an array's columns x rows.
    """

    polygons: int
    vertices: int
    references: tuple[tuple[str, int], ...]


def cell_counts(cell) -> CellCounts:
    """The :class:`CellCounts` of a gdstk cell."""
    def copies(e) -> int:
        return max(int(e.repetition.size), 1)

    polygons = sum(copies(p) for p in cell.polygons)
    vertices = sum(copies(p) * p.size for p in cell.polygons)
    for path in cell.paths:  # a path becomes num_paths polygons of about twice its spine's points
        polygons += copies(path) * path.num_paths
        vertices += copies(path) * path.num_paths * 2 * len(path.spine())
    refs = tuple((r.cell if isinstance(r.cell, str) else r.cell.name, copies(r)) for r in cell.references)
    return CellCounts(polygons, vertices, refs)


@dataclass(frozen=True)
class Hierarchy:
    """A file's cells and references summed up, each cell visited once.

    Attributes
    ----------
    depth : int
        Levels below and including the deepest top cell (1 = flat).
    references : int
        References in all cells, an array counted as its columns x rows.
    polygons, vertices : int
        Of the top cells flattened: every reference and repetition expanded.
    peak_polygons, peak_vertices : int
        Of the largest part flattened at once (:meth:`VectorFile.chunks`): a top cell's own
        elements, or one of its references with all it holds.
    undefined : list of str
        Cells referenced but not defined.
    """

    depth: int
    references: int
    polygons: int
    vertices: int
    peak_polygons: int
    peak_vertices: int
    undefined: list[str]


def hierarchy(cells: dict[str, CellCounts], tops: list[str], where: str) -> Hierarchy:
    """Depth, reference and flattened polygon counts of ``cells``, in time linear in cells and references.

    Each cell's totals are computed once, after those of the cells it references (an iterative
    depth-first walk), so a hierarchy where each cell references the next twice costs as little as
    a chain. Counts are exact Python integers however large the expansion.

    Raises
    ------
    InputError
        On a reference cycle, naming a cell on it.
    """
    depth: dict[str, int] = {}
    polys: dict[str, int] = {}
    verts: dict[str, int] = {}
    on_path: set[str] = set()
    for root in cells:
        if root in depth:
            continue
        on_path.add(root)
        stack = [(root, iter({d for d, _ in cells[root].references}))]
        while stack:
            name, todo = stack[-1]
            child = next(todo, None)
            if child is None:
                stack.pop()
                on_path.discard(name)
                c = cells[name]
                refs = [(d, k) for d, k in c.references if d in cells]
                depth[name] = 1 + max((depth[d] for d, _ in refs), default=0)
                polys[name] = c.polygons + sum(k * polys[d] for d, k in refs)
                verts[name] = c.vertices + sum(k * verts[d] for d, k in refs)
            elif child in on_path:
                raise InputError(f"{where}: cell {child!r} references itself (through {name!r}); a reference "
                                 f"cycle cannot be flattened, the file is damaged")
            elif child in cells and child not in depth:
                on_path.add(child)
                stack.append((child, iter({d for d, _ in cells[child].references})))
    peak = [(cells[t].polygons, cells[t].vertices) for t in tops]
    peak += [(k * polys[d], k * verts[d]) for t in tops for d, k in cells[t].references if d in cells]
    return Hierarchy(max((depth[t] for t in tops), default=0),
                     sum(k for c in cells.values() for _, k in c.references),
                     sum(polys[t] for t in tops), sum(verts[t] for t in tops),
                     max((p for p, _ in peak), default=0), max((v for _, v in peak), default=0),
                     sorted({d for c in cells.values() for d, _ in c.references} - set(cells)))


def flatten_bytes(polygons: int, vertices: int) -> int:
    """Memory to flatten and rasterise ``polygons`` with ``vertices`` in all, bytes (an estimate)."""
    return polygons * POLYGON_BYTES + vertices * VERTEX_BYTES


def require_memory(where: str, polygons: int, vertices: int, budget_bytes: int | None, part: str) -> None:
    """Refuse flattening ``polygons`` (``part`` says which) when it needs more than ``budget_bytes``
    (default: what this process may still allocate)."""
    from labflow.child_process import gigabytes, memory_budget_bytes

    if budget_bytes is None:
        budget_bytes = memory_budget_bytes()
    need = flatten_bytes(polygons, vertices)
    if need > budget_bytes:
        raise InputError(f"{where}: {part} holds {polygons:,} polygons ({vertices:,} vertices) with every "
                         f"reference and array expanded, about {gigabytes(need)} to flatten; this machine "
                         f"has {gigabytes(budget_bytes)} available; simplify the layout or import it where "
                         f"more memory is free")


def check_hierarchy(h: Hierarchy, cells: int, where: str, budget_bytes: int | None = None) -> None:
    """Refuse, before anything is flattened, a hierarchy past the DWL 66 rules (reference depth
    :data:`MAX_REF_DEPTH`, :data:`MAX_CELLS_AND_REFS` cells and references) or whose largest part
    flattened at once needs more than ``budget_bytes`` of memory."""
    if h.depth - 1 > MAX_REF_DEPTH:
        raise InputError(f"{where}: references are nested {h.depth - 1} deep; the DWL 66 allows at most "
                         f"{MAX_REF_DEPTH} (reference depth exceeds {MAX_REF_DEPTH}); flatten the hierarchy "
                         f"in the layout tool")
    if cells + h.references > MAX_CELLS_AND_REFS:
        raise InputError(f"{where}: {cells:,} cells and {h.references:,} references (an array counted "
                         f"element by element) exceed the DWL 66 limit of {MAX_CELLS_AND_REFS:,}; flatten "
                         f"or merge arrays in the layout tool")
    require_memory(where, h.peak_polygons, h.peak_vertices, budget_bytes, "its largest top-level part")


@dataclass(frozen=True, eq=False)
class VectorFile:
    """A GDS or OASIS file as gdstk reads it, with its top cell's polygons flattened chunk by chunk.

    Attributes
    ----------
    top_cells : list of str
        Names of the top cells (a writer needs exactly one).
    cells, references, depth : int
        Cell definitions, references in all cells (an array counted as its columns x rows), and
        hierarchy depth (1 = flat).
    unit_m, precision_m : float
        User unit and database unit of the file, metres (OASIS: user unit 1 µm by convention).
    undefined : list of str
        Cells referenced but not defined.
    polygons, vertices : int
        Of the top cells flattened (every reference and repetition expanded).
    """

    top_cells: list[str]
    cells: int
    references: int
    depth: int
    unit_m: float
    precision_m: float
    undefined: list[str]
    polygons: int = 0
    vertices: int = 0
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

    def flat(self, where: str = "layout", budget_bytes: int | None = None) -> Chunk:
        """All polygons of the top cell, flattened, as one chunk.

        Raises
        ------
        InputError
            Before flattening, when that needs more than ``budget_bytes`` (default: what this
            process may still allocate; see :func:`flatten_bytes`).
        """
        require_memory(where, self.polygons, self.vertices, budget_bytes, "its top cell")
        parts = list(self.chunks())
        if not parts:
            e = np.zeros(0, np.int64)
            return np.zeros((0, 2)), e, e, e
        return tuple(np.concatenate([p[i] for p in parts]) for i in range(4))  # type: ignore[return-value]


def _regroup(ref, cell) -> list:
    """The polygons of ``cell`` placed as reference ``ref`` places its (stand-in) cell."""
    import gdstk

    placed = gdstk.Reference(cell, ref.origin, ref.rotation, ref.magnification, ref.x_reflection)
    placed.repetition = ref.repetition
    return placed.get_polygons()


def _read_gds_cells(path: Path, budget_bytes: int | None) -> VectorFile:
    """A GDS read one cell at a time: gdstk's raw cells cost no memory until one is read, and
    each cell (with what it references) is read by gdstk from a small GDS of its own, then
    dropped after its last reference. Each cell is first read alone (its references to stand-ins)
    to count what it holds, and the hierarchy is checked (:func:`check_hierarchy`) before
    anything is flattened. :meth:`VectorFile.chunks` can be run once."""
    import gdstk

    unit, precision = gdstk.gds_units(str(path))
    raw = gdstk.read_rawcells(str(path))
    deps = {n: sorted({d.name for d in rc.dependencies(False)}) for n, rc in raw.items()}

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

    counts: dict[str, CellCounts] = {}
    shells: dict[str, gdstk.Cell] = {}  # cells with references: their placements
    for name in raw:
        cell = read(name, True)
        counts[name] = cell_counts(cell)
        if deps[name] or len(raw) == 1:  # a flat file's one cell is kept: it is all there is
            shells[name] = cell
    referenced = {d for ds in deps.values() for d in ds}
    tops = [n for n in raw if n not in referenced]
    h = hierarchy(counts, tops, str(path))
    check_hierarchy(h, len(raw), str(path), budget_bytes)
    for t in tops:  # a raw cell keeps its bytes once read, and its parents keep it: drop the tops now
        if t in shells:
            raw.pop(t)

    def groups() -> Iterator[list]:
        shell = shells.get(tops[0])
        if shell is None or not deps[tops[0]]:  # a top cell without defined references
            yield (shell or read(tops[0], False)).get_polygons()
            raw.pop(tops[0], None)
            return
        yield shell.get_polygons(depth=0)
        uses = Counter(r.cell.name for r in shell.references if not isinstance(r.cell, str))
        kept: dict[str, gdstk.Cell] = {}
        for ref in shell.references:
            if isinstance(ref.cell, str):
                continue  # an undefined cell (in Hierarchy.undefined)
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

    return VectorFile(tops, len(counts), h.references, h.depth, float(unit), float(precision), h.undefined,
                      h.polygons, h.vertices, groups if len(tops) == 1 else None)


def read_vector(path: Path | str, fmt: str | None = None, budget_bytes: int | None = None) -> VectorFile:
    """Read a GDSII (``.gds``) or OASIS (``.oas``) file with gdstk; coordinates come out in nm.

    A GDS is read cell by cell (memory: one cell with its references); an OASIS file is read whole
    by gdstk (about 150 bytes per polygon). An OASIS file's validation signature (CRC32 or
    checksum32), when it has one, is checked first. GDSII declares record lengths (gdstk checks them)
    but no checksum, so a damaged coordinate reads as another valid layout: the layout record keeps
    the file's sha256. gdstk can abort the process on some damaged files; untrusted files are read
    in a child process (:func:`labflow.handoff.import_vector.rasterise_vector_file`).

    Parameters
    ----------
    budget_bytes
        Memory the flattening may use, bytes (default: what this process may still allocate).

    Raises
    ------
    InputError
        When gdstk cannot read the file, naming it and the reason; and, before anything is
        flattened, for a reference cycle, a hierarchy past the DWL 66 rules or one that cannot be
        flattened in ``budget_bytes`` (:func:`check_hierarchy`).
    """
    import gdstk

    path = Path(path)
    fmt = fmt or ("oasis" if path.suffix.lower() in (".oas", ".oasis") else "gds")
    try:
        with warnings.catch_warnings():  # an undefined cell: in VectorFile.undefined, for the caller to name
            warnings.filterwarnings("ignore", "Missing reference", RuntimeWarning)
            if fmt == "gds":
                return _read_gds_cells(path, budget_bytes)
            valid, _ = gdstk.oas_validate(str(path))
            if valid is False:
                raise InputError(f"{path}: its OASIS validation signature (CRC32 or checksum) does not match "
                                 f"its bytes; the file is damaged, export it again")
            precision = gdstk.oas_precision(str(path))
            lib = gdstk.read_oas(str(path), unit=1e-9)
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001  (gdstk raises plain errors for damaged files)
        detail = " ".join(str(e).split())  # one line, whatever the file's bytes put in it
        raise InputError(f"{path}: gdstk cannot read it as {fmt.upper()} ({detail})") from e
    cells = [c for c in lib.cells if isinstance(c, gdstk.Cell)]  # a library read from a file has no RawCell
    tops = [c for c in lib.top_level() if isinstance(c, gdstk.Cell)]
    h = hierarchy({c.name: cell_counts(c) for c in cells}, [t.name for t in tops], str(path))
    check_hierarchy(h, len(lib.cells), str(path), budget_bytes)

    def groups() -> Iterator[list]:
        yield tops[0].get_polygons(depth=0)
        for r in tops[0].references:
            if not isinstance(r.cell, str):  # an undefined cell (in Hierarchy.undefined)
                yield r.get_polygons()

    return VectorFile([c.name for c in tops], len(lib.cells), h.references, h.depth, 1e-6, float(precision),
                      h.undefined, h.polygons, h.vertices, groups if len(tops) == 1 else None)
