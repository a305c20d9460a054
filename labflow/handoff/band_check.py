"""A package's layout file checked band by band: rectangles painted a band of rows at a time and each band
compared with the layout's as it is made, so no whole-layout raster is ever held.

:func:`vector_bands` reads a GDSII file of rectangles (:mod:`labflow.io.gds_bulk`) or an OASIS file
(:mod:`labflow.io.oasis_bulk`) in bulk, numpy over the record stream, and paints the rectangles
onto the pitch grid one band at a time: a rectangle of one pixel is counted at that pixel and its
level set there; any other adds +1 at two corners and -1 at the other two of a difference grid
(one ``bincount`` per band), whose two cumulative sums give each pixel's cover count and level.
:class:`Summary` takes bands in order
from any reader (the bitmaps' too) and keeps what the verdict needs: the content hash, the pixels
per level, the rows and columns written, the preview's samples, and the first pixel that differs
from the layout record.

Memory: per job, one band (about :data:`BAND_PIXELS` pixels, 40 bytes each at the peak), up to
:data:`CORNERS` rectangle corners (24 bytes each) and one piece of rectangles being read, and
the gray (2 bytes a pixel) of up to two bands per job painted ahead, whatever the layout's size.
Time: each piece of rectangles is read once for the counts and once more per band it reaches
(bands hold whole tiles where they can); pieces and bands are shared among the jobs. An OASIS
file's scan tallies each piece as it decodes it (:class:`_Tally`: counts, box, offset from the
grid; 8 bytes a level per piece), so a clean piece is read only for its bands.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Iterator
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labflow.errors import InputError
from labflow.handoff.grid import MAX_EXTENT_M, Grid
from labflow.handoff.manifest import PREVIEW_PX, LayoutSource
from labflow.handoff.ordered import in_order
from labflow.handoff.paint import Fill
from labflow.io import oasis_bulk
from labflow.io.gds_bulk import NotBulk, scan

BAND_PIXELS = 1 << 24
CORNERS = 1 << 22  # rectangle corners summed at once (24 bytes each)
Bands = Iterator[tuple[int, np.ndarray]]  # (first row, gray levels of a band of rows), in order
MAX_CELLS_AND_REFS = 8192


@dataclass
class Summary:
    """What a stream of bands ``(first row, gray band)`` proves, for a layout of ``shape`` and ``levels``.

    Attributes
    ----------
    sha256 : hashlib object
        Over the pixels in ``dtype``, little-endian, C order (as the store hashes a layout).
    counts : numpy.ndarray
        Pixels per gray level (one entry more for any value at or beyond ``levels``).
    rows, cols : numpy.ndarray
        Whether each row and column holds a non-zero pixel.
    preview : numpy.ndarray
        Every ``step``-th pixel of the layout (step as :func:`labflow.handoff.manifest.preview_of`).
    first_difference : tuple or None
        (row, col, gray in the file, gray in the layout) of the first pixel that differs from the
        layout record, when one is given.
    """

    shape: tuple[int, int]
    levels: int
    dtype: str
    reference: LayoutSource | None = None
    sha256: Any = field(default_factory=hashlib.sha256)
    first_difference: tuple[int, int, int, int] | None = None
    rows_done: int = 0

    def __post_init__(self) -> None:
        h, w = self.shape
        self.step = max(1, math.ceil(max(h, w) / PREVIEW_PX))
        self.counts = np.zeros(self.levels + 1, np.int64)
        self.rows, self.cols = np.zeros(h, bool), np.zeros(w, bool)
        self.preview = np.zeros((math.ceil(h / self.step), math.ceil(w / self.step)), np.int64)
        self._ref: Iterator[np.ndarray] | None = None
        self._pending: np.ndarray | None = None
        self.max = 0

    def _reference_rows(self, n: int) -> np.ndarray:
        """The layout record's next ``n`` rows."""
        assert self.reference is not None
        if self._ref is None:
            self._ref = (b for _, b in self.reference.tiles((1024, max(self.shape[1], 1))))
        parts, have = [], 0
        while have < n:
            block = self._pending if self._pending is not None else np.asarray(next(self._ref))
            self._pending = None
            take = min(n - have, block.shape[0])
            parts.append(block[:take])
            if take < block.shape[0]:
                self._pending = block[take:]
            have += take
        return np.concatenate(parts) if len(parts) > 1 else parts[0]

    def add(self, row0: int, band: np.ndarray) -> None:
        """The next band of rows (bands must come in order, from row 0)."""
        if row0 != self.rows_done:
            raise ValueError(f"band at row {row0} after {self.rows_done} rows")
        self.rows_done += band.shape[0]
        self.sha256.update(np.ascontiguousarray(band.astype(np.dtype(self.dtype).newbyteorder("<"))).data)
        counts = np.bincount(band.ravel(), minlength=self.levels + 1)
        self.counts[:self.levels] += counts[:self.levels]
        self.counts[self.levels] += counts[self.levels:].sum()
        self.max = max(self.max, int(band.max(initial=0)))
        nz = band != 0
        self.rows[row0:row0 + band.shape[0]] = nz.any(1)
        self.cols |= nz.any(0)
        a = (-row0) % self.step
        sub = band[a::self.step, ::self.step]
        self.preview[(row0 + a) // self.step:(row0 + a) // self.step + sub.shape[0]] = sub
        if self.reference is not None and self.first_difference is None:
            want = self._reference_rows(band.shape[0])
            diff = band != want
            if diff.any():
                r, c = np.argwhere(diff)[0]
                self.first_difference = (row0 + int(r), int(c), int(band[r, c]), int(want[r, c]))

    def add_image(self, image: np.ndarray) -> None:
        """A whole image, in bands of 1024 rows."""
        for i in range(0, image.shape[0], 1024):
            self.add(i, image[i:i + 1024])

    @property
    def digest(self) -> str:
        return str(self.sha256.hexdigest())


@dataclass
class _Reader:
    """A vector file scanned by its bulk reader: the top cell, each cell's placements and pieces of
    rectangles, and how to read a piece (batches of ``(x0, y0, x1, y1, layer, datatype)`` in nm)."""

    top: str
    cells: int
    references: int
    refs: Callable[[str], list[tuple[str, int, int]]]
    pieces: Callable[[str], list[Any]]
    read: Callable[[Any, str], Iterator[tuple[np.ndarray, ...]]]
    unit_problem: str | None
    tallied: Callable[[Any, str], _Tally | None] = lambda piece, name: None


def _gds_reader(path: Path, cap: int) -> _Reader:
    sc = scan(path)
    units = None
    if not (math.isclose(sc.unit_m, 1e-6, rel_tol=1e-9) and math.isclose(sc.precision_m, 1e-9, rel_tol=1e-9)):
        units = (f"units are {sc.unit_m:g} m user / {sc.precision_m:g} m database; the manifest says "
                 f"1 µm / 1 nm")
    return _Reader(sc.top, len(sc.cells), sc.references, lambda name: sc.cells[name].refs, sc.pieces,
                   lambda piece, name: sc.batches(*piece), units)


def _oasis_reader(path: Path, cap: int, lay: _Layout, jobs: int) -> _Reader:
    tallies: dict[tuple[int, Any], _Tally] = {}

    def tally(piece: int, key: Any, rects: tuple[np.ndarray, ...]) -> None:
        tallies.setdefault((piece, key), _Tally()).add(rects, lay)

    sc = oasis_bulk.scan(path, cap, tally, jobs)
    units = (None if math.isclose(sc.precision_m, 1e-9, rel_tol=1e-9)
             else f"database unit is {sc.precision_m:g} m, not 1 nm")
    return _Reader(sc.top, len(sc.cells), sc.references, lambda name: sc.cells[name].refs,
                   lambda name: sc.cells[name].pieces, sc.read, units,
                   lambda piece, name: tallies.get((piece[0], sc.keys[name])))


def _placed(rd: _Reader) -> list[tuple[str, int, int]]:
    """(cell, x nm, y nm) of every placement of a cell with rectangles: the top cell at the origin,
    then each reference."""
    return [(rd.top, 0, 0)] * bool(rd.pieces(rd.top)) + [r for r in rd.refs(rd.top) if rd.pieces(r[0])]


def gds_bands(path, manifest: dict[str, Any], table: dict[tuple[int, int], int], problems: list[str],
              reply: dict[str, Any]) -> Iterator[tuple[int, np.ndarray]]:
    """:func:`vector_bands` of a GDSII file."""
    return vector_bands(path, "gds", manifest, table, problems, reply)


@dataclass(frozen=True)
class _Layout:
    """What a file's rectangles are checked against: the layout's size (px) and pitch (nm), and the
    level table as sorted keys ``layer * 65536 + datatype`` and their grays."""

    h: int
    w: int
    py: int
    px: int
    lut: np.ndarray
    grays: np.ndarray
    levels: int


@dataclass
class _Checked:
    """One placed piece of rectangles checked: the per-level counts of each batch read before the
    first problem, its bounding box (nm, as placed) and that problem."""

    counts: list[np.ndarray] = field(default_factory=list)
    lo: np.ndarray = field(default_factory=lambda: np.full(2, np.iinfo(np.int64).max))
    hi: np.ndarray = field(default_factory=lambda: np.full(2, np.iinfo(np.int64).min))
    problem: str | None = None


@dataclass
class _Tally:
    """One cell's rectangles in one piece as the scan decoded them, before placement: whether they are
    clean (every layer in the level table, every rectangle with area, every corner at one offset
    (nm) from the pixel grid) and, while they are, their count per level, bounding box (nm) and that
    offset. A clean piece placed so that the offset vanishes and the box stays inside the layout
    passes every check of :func:`_check_piece` with these counts and box, so it need not be read
    again; any other is read again and checked rectangle by rectangle."""

    clean: bool = True
    counts: np.ndarray | None = None
    lo: np.ndarray | None = None
    hi: np.ndarray | None = None
    offset: tuple[int, int] | None = None

    def add(self, rects: tuple[np.ndarray, ...], lay: _Layout) -> None:
        x0, y0, x1, y1, layer, datatype = rects
        if not self.clean or not x0.size:
            return
        key = layer * 65536 + datatype
        pos = np.clip(np.searchsorted(lay.lut, key), 0, max(lay.lut.size - 1, 0))
        rx, ry = x0 % lay.px, y0 % lay.py
        off = (int(rx[0]), int(ry[0]))
        if (not lay.lut.size or not (lay.lut[pos] == key).all() or ((x1 <= x0) | (y1 <= y0)).any()
                or (rx != off[0]).any() or (ry != off[1]).any() or (x1 % lay.px != off[0]).any()
                or (y1 % lay.py != off[1]).any() or self.offset not in (None, off)):
            self.clean, self.counts = False, None
            return
        self.offset = off
        counts = np.bincount(lay.grays[pos], minlength=lay.levels)
        lo, hi = np.array([x0.min(), y0.min()]), np.array([x1.max(), y1.max()])
        if self.counts is None or self.lo is None or self.hi is None:
            self.counts, self.lo, self.hi = counts, lo, hi
        else:
            self.counts += counts
            self.lo, self.hi = np.minimum(self.lo, lo), np.maximum(self.hi, hi)

    def placed(self, lay: _Layout, dx: int, dy: int) -> _Checked | None:
        """The check of these rectangles placed at ``(dx, dy)`` nm, where it passes without a read."""
        if not self.clean or self.counts is None or self.offset is None or self.lo is None or self.hi is None:
            return None
        if (self.offset[0] + dx) % lay.px or (self.offset[1] + dy) % lay.py:
            return None
        lo, hi = self.lo + (dx, dy), self.hi + (dx, dy)
        if max(np.abs(lo).max(), np.abs(hi).max()) > round(MAX_EXTENT_M * 1e9):
            return None
        if lo[0] < 0 or lo[1] < 0 or hi[0] > lay.w * lay.px or hi[1] > lay.h * lay.py:
            return None
        return _Checked([self.counts], lo, hi)


def _check_piece(rd: _Reader, lay: _Layout, piece: Any, name: str, dx: int, dy: int) -> _Checked:
    """The rectangles of cell ``name``'s ``piece`` placed at ``(dx, dy)`` nm, checked against ``lay``
    (from the scan's :class:`_Tally` where that suffices, else read again)."""
    tally = rd.tallied(piece, name)
    done = tally.placed(lay, dx, dy) if tally is not None else None
    if done is not None:
        return done
    out = _Checked()
    py, px, limit = lay.py, lay.px, round(MAX_EXTENT_M * 1e9)
    try:
        for x0, y0, x1, y1, layer, datatype in rd.read(piece, name):
            if not x0.size:
                continue
            key = layer * 65536 + datatype
            pos = np.clip(np.searchsorted(lay.lut, key), 0, max(lay.lut.size - 1, 0))
            known = (lay.lut[pos] == key) if lay.lut.size else np.zeros(key.size, bool)
            if not known.all():
                i = int(np.argmax(~known))
                out.problem = (f"polygon on layer {layer[i]}/{datatype[i]}, which the manifest's level table "
                               f"does not list")
                return out
            out.counts.append(np.bincount(lay.grays[pos], minlength=lay.levels))
            out.lo = np.minimum(out.lo, [x0.min() + dx, y0.min() + dy])
            out.hi = np.maximum(out.hi, [x1.max() + dx, y1.max() + dy])
            if np.abs(out.lo).max() > limit or np.abs(out.hi).max() > limit:
                out.problem = "coordinates beyond ±2000 mm of the origin"
                return out
            bad = (((x0 + dx) % px != 0) | ((x1 + dx) % px != 0) | ((y0 + dy) % py != 0)
                   | ((y1 + dy) % py != 0))
            if bad.any():
                i = int(np.argmax(bad))
                out.problem = (f"a polygon's vertex ({x0[i] + dx}, {y0[i] + dy}) nm is not on the "
                               f"{px} x {py} nm pixel grid")
                return out
            if ((x1 <= x0) | (y1 <= y0)).any():
                out.problem = "a rectangle with no area"
                return out
            if out.lo[0] < 0 or out.lo[1] < 0 or out.hi[0] > lay.w * px or out.hi[1] > lay.h * py:
                out.problem = f"polygons reach outside the layout's {lay.w} x {lay.h} px"
                return out
    except InputError as e:
        out.problem = str(e).split(": ", 1)[-1]
    return out


def _paint_band(rd: _Reader, lay: _Layout, units: list[tuple], written_all: bool, r0: int, r1: int
                ) -> tuple[np.ndarray | None, str | None]:
    """The gray of rows ``r0..r1`` from the placed pieces ``units`` that reach them, or the problem:
    filled (:class:`labflow.handoff.paint.Fill`), and painted again by cover counts where two
    rectangles cover one pixel, to name the first."""
    def painted(painter):
        for piece, name, dx, dy, top, bottom in units:
            if top < r1 and bottom > r0:
                for rects in rd.read(piece, name):
                    painter.add(rects, dx, dy)
        return painter.result()

    try:
        filled = painted(Fill((r0, r1), (lay.h, lay.w), (lay.py, lay.px), lay.lut, lay.grays))
        if filled is None:
            count, _ = painted(_Painter((r0, r1), (lay.h, lay.w), (lay.py, lay.px), lay.lut, lay.grays))
            over = count > 1
            if not over.any():
                return None, "the file changed while it was read"
            r, c = np.argwhere(over)[0]
            return None, (f"{int(over.sum())} pixel(s) covered by more than one polygon, first at (row "
                          f"{r0 + r}, col {c}): overlapping or nested polygons")
    except InputError as e:
        return None, str(e).split(": ", 1)[-1]
    gray, covered = filled
    if written_all and not covered.all():
        r, c = np.argwhere(~covered)[0]
        return None, f"pixel (row {r0 + r}, col {c}) is covered by no polygon"
    return gray, None


def vector_bands(path, fmt: str, manifest: dict[str, Any], table: dict[tuple[int, int], int],
                 problems: list[str], reply: dict[str, Any], jobs: int = 1
                 ) -> Iterator[tuple[int, np.ndarray]]:
    """The gray levels of a GDSII or OASIS file of rectangles, a band of rows at a time, checked as
    they come.

    The structure and the DWL 66 rules are checked into ``problems`` (worded as
    :mod:`labflow.handoff.vector_check` words them) and the counts into ``reply`` (``polygons``,
    ``vertices``, ``per_level``, ``top_cell``, ``cells``, ``references``); the bands stop at the first
    problem. An OASIS file is read by :mod:`labflow.io.oasis_bulk` only: what it does not read is a
    problem, never a reason to read the file another way.

    ``jobs`` threads check the pieces of rectangles and paint the bands
    (:func:`labflow.handoff.ordered.in_order`); the bands are the same rows and the results are taken
    in order, so the bands, the counts and the first problem are the same for any number of jobs.

    Raises
    ------
    NotBulk
        Before any band, when a GDSII file holds more than rectangles in plain cells (the caller then
        reads it with gdstk).
    """
    h, w = (int(v) for v in manifest["size_px"])
    grid = Grid.from_layout((h, w), tuple(manifest["pitch_m"]))
    py, px = grid.pitch
    keys = sorted(table)
    lay = _Layout(h, w, py, px, np.array([a * 65536 + b for a, b in keys], np.int64),
                  np.array([table[k] for k in keys], np.int64), max(table.values(), default=0) + 1)
    try:
        rd = _gds_reader(Path(path), h * w) if fmt == "gds" else _oasis_reader(Path(path), h * w, lay, jobs)
    except InputError as e:
        problems.append(str(e).split(": ", 1)[-1])
        return
    reply.update(top_cell=rd.top, cells=rd.cells, references=rd.references)
    if rd.unit_problem:
        problems.append(rd.unit_problem)
    if rd.cells + rd.references > MAX_CELLS_AND_REFS:
        problems.append(f"{rd.cells} cells and {rd.references} references exceed the DWL 66 limit of "
                        f"{MAX_CELLS_AND_REFS}")
    if problems:
        return
    per_level = np.zeros(lay.levels, np.int64)
    units = []  # (piece, cell, dx, dy, first row, last row + 1) of each piece as placed
    lo, hi = np.full(2, np.iinfo(np.int64).max), np.full(2, np.iinfo(np.int64).min)
    placed = [(rd, lay, piece, name, dx, dy) for name, dx, dy in _placed(rd) for piece in rd.pieces(name)]
    with closing(in_order(_check_piece, placed, jobs)) as checked:
        for (_, _, piece, name, dx, dy), got in zip(placed, checked):
            for counts in got.counts:
                per_level += counts
                if per_level.sum() > h * w:
                    problems.append(f"holds more rectangles than the layout's {h * w} pixels: they overlap")
                    return
            if got.problem:
                problems.append(got.problem)
                return
            if got.lo[0] > got.hi[0]:
                continue
            lo, hi = np.minimum(lo, got.lo), np.maximum(hi, got.hi)
            units.append((piece, name, dx, dy, h - int(got.hi[1]) // py, h - int(got.lo[1]) // py))
    reply.update(per_level={str(g): [int(n), 4 * int(n)] for g, n in enumerate(per_level) if n},
                 polygons=int(per_level.sum()), vertices=4 * int(per_level.sum()))
    want = manifest.get("bbox_m")
    if want is not None and reply["polygons"]:
        wnm = np.rint(np.array(want, float) * 1e9).astype(np.int64)
        if not (np.array_equal(lo, wnm[0]) and np.array_equal(hi, wnm[1])):
            problems.append(f"bounding box ({lo[0]}, {lo[1]})..({hi[0]}, {hi[1]}) nm differs from the "
                            f"manifest's ({wnm[0][0]}, {wnm[0][1]})..({wnm[1][0]}, {wnm[1][1]}) nm")
            return
    rows = max(1, min(h, BAND_PIXELS // max(w, 1)))
    span = int(np.median([u[5] - u[4] for u in units])) if units else rows
    if span <= rows:  # bands of whole tiles, so that a tile's pieces are read once more, not twice
        rows -= rows % span
    written_all = manifest.get("written_levels") == "all"
    bands = [(rd, lay, units, written_all, r0, min(r0 + rows, h)) for r0 in range(0, h, rows)]
    with closing(in_order(_paint_band, bands, jobs)) as painted:
        for (*_, r0, _), (gray, problem) in zip(bands, painted):
            if problem:
                problems.append(problem)
                return
            assert gray is not None
            yield r0, gray


class _Painter:
    """Cover count and gray of one band of rows, from placed rectangles added a piece at a time.

    A rectangle of one pixel is counted at its pixel (one entry) and its gray set there; any other
    adds its four corners to the difference grids (+1 at two, -1 at the other two). Entries wait
    in lists of at most :data:`CORNERS` and are summed then (one ``bincount`` each); the two parts
    are added in :meth:`result`, so a pixel covered twice counts 2 whichever parts cover it.
    """

    def __init__(self, band: tuple[int, int], shape: tuple[int, int], pitch: tuple[int, int],
                 lut: np.ndarray, grays: np.ndarray) -> None:
        self.band, self.shape, self.pitch, self.lut, self.grays = band, shape, pitch, lut, grays
        self.n = (band[1] - band[0] + 1) * (shape[1] + 1)
        self.count: np.ndarray | None = None  # the difference grids, made when a larger rectangle comes
        self.level: np.ndarray | None = None
        self.pixels = (band[1] - band[0]) * shape[1]
        self.hits: np.ndarray | None = None  # the one-pixel rectangles' count and gray
        self.gray: np.ndarray | None = None
        self.corners: list[np.ndarray] = []
        self.signs: list[np.ndarray] = []
        self.values: list[np.ndarray] = []
        self.singles: list[np.ndarray] = []
        self.waiting = 0

    def add(self, rects: tuple[np.ndarray, ...], dx: int, dy: int) -> None:
        (r0, r1), (h, w), (py, px) = self.band, self.shape, self.pitch
        x0, y0, x1, y1, layer, datatype = rects
        top = np.maximum(h - (y1 + dy) // py, r0)
        bottom = np.minimum(h - (y0 + dy) // py, r1)
        keep = top < bottom
        g = self.grays[np.searchsorted(self.lut, layer[keep] * 65536 + datatype[keep])]
        top, bottom = top[keep], bottom[keep]
        c0, c1 = (x0[keep] + dx) // px, (x1[keep] + dx) // px
        one = (bottom - top == 1) & (c1 - c0 == 1)
        if one.any():
            at = (top[one] - r0) * w + c0[one]
            if self.gray is None:
                self.gray = np.zeros(self.pixels, np.uint16)
            self.gray[at] = g[one]
            self.singles.append(at)
            self.waiting += at.size
            if one.all():
                self._wait()
                return
            more = ~one
            top, bottom, c0, c1, g = top[more], bottom[more], c0[more], c1[more], g[more]
        top, bottom = (top - r0) * (w + 1), (bottom - r0) * (w + 1)
        self.corners.append(np.concatenate([top + c0, bottom + c1, top + c1, bottom + c0]))
        g = g.astype(np.float64)
        self.signs.append(np.repeat([1.0, -1.0], 2 * g.size))  # +1 at (top, c0), (bottom, c1); -1 elsewhere
        self.values.append(np.tile(g, 4))
        self.waiting += 4 * g.size
        self._wait()

    def _wait(self) -> None:
        if self.waiting > CORNERS:
            self._flush()

    def _flush(self) -> None:
        if self.singles:
            hits = np.bincount(np.concatenate(self.singles), minlength=self.pixels)
            self.hits = hits if self.hits is None else self.hits + hits
        if self.corners:
            at, sign = np.concatenate(self.corners), np.concatenate(self.signs)
            count = np.bincount(at, sign, self.n)
            level = np.bincount(at, sign * np.concatenate(self.values), self.n)
            self.count = count if self.count is None else self.count + count
            self.level = level if self.level is None else self.level + level
        self.corners, self.signs, self.values, self.singles, self.waiting = [], [], [], [], 0

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """Cover count (int64) and gray (uint16) of the band's pixels."""
        self._flush()
        (r0, r1), (_, w) = self.band, self.shape
        shape = (r1 - r0, w)
        if self.count is None or self.level is None:  # one-pixel rectangles only, or none
            if self.hits is not None and self.gray is not None:
                return self.hits.reshape(shape), self.gray.reshape(shape)
            return np.zeros(shape, np.int64), np.zeros(shape, np.uint16)
        cover = self.count.reshape(r1 - r0 + 1, w + 1)
        level = self.level.reshape(r1 - r0 + 1, w + 1)
        for a in (cover, level):
            np.cumsum(a, axis=0, out=a)
            np.cumsum(a, axis=1, out=a)
        count = np.rint(cover[:-1, :-1]).astype(np.int64)
        gray = np.rint(level[:-1, :-1]).astype(np.uint16)
        if self.hits is not None and self.gray is not None:
            count += self.hits.reshape(shape)
            gray += self.gray.reshape(shape)
        return count, gray


def bulk_vector(path, fmt: str, manifest: dict[str, Any], table: dict[tuple[int, int], int], summary: Summary,
                reply: dict[str, Any], jobs: int = 1, told: Callable[[int], None] = lambda rows: None
                ) -> bool:
    """Check a GDSII or OASIS file band by band (``jobs`` threads, :func:`vector_bands`) into ``summary``
    and ``reply["problems"]``, ``told(rows checked)`` after each band; ``False`` (and nothing checked)
    where a GDSII file needs the general reader (:class:`~labflow.io.gds_bulk.NotBulk`)."""
    problems: list[str] = reply["problems"]
    try:
        for row0, band in vector_bands(path, fmt, manifest, table, problems, reply, jobs):
            summary.add(row0, band)
            told(summary.rows_done)
    except NotBulk:
        problems.clear()
        return False
    return True
