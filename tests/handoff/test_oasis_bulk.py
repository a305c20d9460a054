"""The OASIS reader verify uses (labflow.io.oasis_bulk): agrees with KLayout and gdstk, reads every repetition
type, and refuses damaged or unsupported files in one line, never with a traceback or a wrong verdict."""

from __future__ import annotations

import random
import zlib
from pathlib import Path

import gdstk
import numpy as np
import pytest

from labflow.errors import InputError
from labflow.handoff import band_check
from labflow.handoff import verify as verify_mod
from labflow.handoff.band_check import Summary, vector_bands
from labflow.handoff.grid import Grid
from labflow.handoff.package import ExportOptions, _write_vector, export_package
from labflow.handoff.raster import rasterise
from labflow.handoff.verify import verify_package
from labflow.io import oasis_bulk
from labflow.io.oasis import CELL_REF, CELLNAME, END, MAGIC, RECTANGLE, START, sint, string, uint
from tests.handoff.conftest import LAYOUTS, klayout_polygons, source

SEED = 24
XYABSOLUTE = 15


def _grating() -> np.ndarray:
    gray = np.zeros((48, 60), np.uint16)
    gray[4:44, 2:58:4] = 9
    gray[46:48, 1:59:3] = 3
    gray[0:4:2, 0:60:6] = 5
    return gray


CASES = {**LAYOUTS, "grating": (_grating(), 16)}


def _write(path: Path, gray: np.ndarray, levels: int, tile_mm: float, compress: bool) -> Path:
    opt = ExportOptions(tile_mm=tile_mm, oasis_compress=compress)
    _write_vector({"oasis": path}, source(gray, levels), opt, "l", np.arange(levels),
                  np.zeros(levels, np.int64))
    return path


def _manifest(shape) -> dict:
    return {"size_px": list(shape), "pitch_m": [1e-6, 1e-6], "bbox_m": None, "written_levels": "gray 0"}


def _bands(path: Path, shape, levels: int) -> tuple[np.ndarray | None, list[str]]:
    """The file's gray image read band by band through the bulk reader, or None and the problems."""
    problems: list[str] = []
    table = {(g, 0): g for g in range(levels)}
    image = np.zeros(shape, np.int64)
    for row0, band in vector_bands(path, "oasis", _manifest(shape), table, problems, {}):
        image[row0:row0 + band.shape[0]] = band
    return (None if problems else image), problems


def _signed(data: bytes) -> bytes:
    """``data`` with its CRC32 validation signature made to match its bytes again."""
    return data[:-4] + zlib.crc32(data[:-4]).to_bytes(4, "little")


@pytest.mark.parametrize("compress", [False, True])
@pytest.mark.parametrize("tile_mm", [0, 0.016])
@pytest.mark.parametrize("name", CASES)
def test_the_bulk_reader_and_klayout_read_the_same_pixels(tmp_path, name, tile_mm, compress):
    gray, levels = CASES[name]
    path = _write(tmp_path / "l.oas", gray, levels, tile_mm, compress)
    image, problems = _bands(path, gray.shape, levels)
    assert not problems
    klayout = rasterise(klayout_polygons(path)[0], Grid(gray.shape, (1000, 1000)))
    assert np.array_equal(image, gray) and np.array_equal(klayout.gray, gray)


def _gdstk_file(path: Path, validation: str, compression: int, extra=None) -> list[tuple]:
    """A gdstk-written OASIS with a rectangle under each repetition kind gdstk writes; its rectangles
    as gdstk reads them back (lower-left, upper-right nm, layer)."""
    lib = gdstk.Library(unit=1e-6, precision=1e-9)
    cell = lib.new_cell("A")
    reps = [gdstk.Repetition(3, 2, spacing=(2, 3)), gdstk.Repetition(4, 1, spacing=(2, 0)),
            gdstk.Repetition(1, 3, spacing=(0, 2)), gdstk.Repetition(2, 3, v1=(3, 1), v2=(-1, 4)),
            gdstk.Repetition(3, 1, v1=(2, 2), v2=(0, 1)), gdstk.Repetition(x_offsets=[0, 3, 7]),
            gdstk.Repetition(y_offsets=[0, 5, 6]), gdstk.Repetition(offsets=[(0, 0), (5, 1), (9, 9)]), None]
    for k, rep in enumerate(reps):
        rect = gdstk.rectangle((40 * k, 0), (40 * k + 1, 1 + k % 2), layer=k + 1)
        rect.repetition = rep if rep is not None else rect.repetition
        cell.add(rect)
    top = lib.new_cell("TOP")
    top.add(gdstk.Reference(cell, (100, 200)), gdstk.rectangle((0, 0), (2, 1), layer=20))
    if extra is not None:
        extra(lib, top, cell)
    lib.write_oas(str(path), compression_level=compression, validation=validation)
    (back,) = gdstk.read_oas(str(path), unit=1e-9).top_level()
    corners = [(np.rint(np.asarray(p.points)).astype(int), p.layer) for p in back.get_polygons()]
    return sorted((tuple(pts.min(0)), tuple(pts.max(0)), layer) for pts, layer in corners)


def _rectangles(path: Path) -> list[tuple]:
    sc = oasis_bulk.scan(path, 10**6)
    out = []
    for cell, dx, dy in [(sc.top, 0, 0), *sc.cells[sc.top].refs]:
        for piece in sc.cells[cell].pieces:
            for x0, y0, x1, y1, layer, _ in sc.read(piece, cell):
                out += [((int(a) + dx, int(b) + dy), (int(c) + dx, int(d) + dy), int(g))
                        for a, b, c, d, g in zip(x0, y0, x1, y1, layer)]
    return sorted(out)


@pytest.mark.parametrize("validation", ["crc32", "checksum32"])
@pytest.mark.parametrize("compression", [0, 6])
def test_a_file_gdstk_wrote_reads_as_gdstk_reads_it(tmp_path, validation, compression):
    want = _gdstk_file(tmp_path / "g.oas", validation, compression)
    assert len(want) == 36 and _rectangles(tmp_path / "g.oas") == want


def test_the_fast_path_agrees_with_the_record_by_record_reader(tmp_path, monkeypatch):
    gray = (np.add.outer(np.arange(70) // 3, np.arange(90) // 2) % 23).astype(np.uint16)
    gray[::7, ::5] = 0
    for compress in (False, True):
        path = _write(tmp_path / f"{compress}.oas", gray, 23, 0.032, compress)
        fast = _rectangles(path)
        with monkeypatch.context() as m:
            m.setattr(oasis_bulk._Segment, "run", lambda self, p, modal, cap: (p, None))
            slow = _rectangles(path)
        assert fast == slow and len(fast) > 100


def _file(records: bytes) -> bytes:
    """An OASIS file of cell 0 ("TOP") holding ``records`` (after XYABSOLUTE), CRC32-signed."""
    body = MAGIC + bytes([START]) + string("1.0") + bytes([0]) + uint(1000) + uint(1)
    body += bytes([CELL_REF]) + uint(0) + bytes([XYABSOLUTE]) + records
    table = len(body)
    body += bytes([CELLNAME]) + string("TOP")
    end = bytes([END]) + uint(1) + uint(table) + uint(0) * 10
    pad = oasis_bulk.END_BYTES - len(end) - 2 - 1 - 4
    return _signed(body + end + uint(pad) + bytes(pad) + uint(1) + bytes(4))


def test_every_listed_repetition_type_and_squares_read_as_the_format_defines(tmp_path):
    def rect(info, *fields):
        return bytes([RECTANGLE, info]) + b"".join(fields)

    records = (rect(0x80 | 0x40 | 0x10 | 0x08 | 0x04 | 0x02 | 0x01, uint(1), uint(0), uint(10), sint(0),
                    sint(0),
                    uint(5), uint(1), uint(3), uint(20), uint(30))  # a square; type 5: 3 copies, grid 3
               + rect(0x40 | 0x20 | 0x10 | 0x04 | 0x02 | 0x01, uint(2), uint(0), uint(4), uint(6), sint(1000),
                      uint(7), uint(0), uint(2), uint(50))  # type 7: 2 copies, grid 2, space 50 in y
               + rect(0x10 | 0x04, sint(2000), uint(11), uint(1), uint(10),  # type 11: 3 copies, grid 10
                      uint(4 << 4 | 4 << 1), uint(1 << 2 | 2 | 1) + sint(-3))  # NE by 4; (-1, -3)
               + rect(0x10 | 0x04, sint(3000), uint(0)))  # type 0: the last repetition again
    path = tmp_path / "r.oas"
    path.write_bytes(_file(records))
    sq = [((x, 0), (x + 10, 10), 1) for x in (0, 60, 150)]
    tall = [((1000, y), (1004, y + 6), 2) for y in (0, 100)]
    listed = [((x0 + dx, dy), (x0 + dx + 4, dy + 6), 2) for x0 in (2000, 3000)
              for dx, dy in ((0, 0), (40, 40), (30, 10))]
    assert _rectangles(path) == sorted(sq + tall + listed)


def _verdict(tmp_path, data: bytes, gray: np.ndarray, levels: int) -> tuple[list[str], bool]:
    """Problems of ``data`` read as the layout's OASIS, and whether it read as the very layout."""
    path = tmp_path / "x.oas"
    path.write_bytes(data)
    summary = Summary(gray.shape, levels, "uint16", source(gray, levels))
    problems: list[str] = []
    try:
        table = {(g, 0): g for g in range(levels)}
        for row0, band in vector_bands(path, "oasis", _manifest(gray.shape), table, problems, {}):
            summary.add(row0, band)
    except InputError as e:  # the reader's own refusals all end up in problems
        pytest.fail(f"raised instead of a problem: {e}")
    assert all("\n" not in p for p in problems)
    if not problems and summary.first_difference is not None:
        problems.append(f"pixels differ from the layout's at {summary.first_difference}")
    same = not problems and summary.rows_done == gray.shape[0]
    return problems, same


@pytest.mark.parametrize("compress", [False, True])
def test_truncation_at_every_byte_is_refused_signed_or_not(tmp_path, compress):
    gray, levels = LAYOUTS["odd-2-levels"]
    data = _write(tmp_path / "l.oas", gray, levels, 0.016, compress).read_bytes()
    start = len(MAGIC) + 8
    cuts = range(start, len(data) - oasis_bulk.END_BYTES)
    if len(cuts) > 200:
        cuts = sorted(random.Random(SEED).sample(cuts, 200))
    for k in cuts:
        problems, same = _verdict(tmp_path, data[:k], gray, levels)
        assert problems and not same, k
        # the records cut at k, then the original END signed again: still never the layout
        problems, same = _verdict(tmp_path, _signed(data[:k] + data[-oasis_bulk.END_BYTES:]), gray, levels)
        assert problems and not same, (k, problems)


@pytest.mark.parametrize("compress", [False, True])
def test_flipped_bytes_signed_again_are_refused_or_read_as_the_layout(tmp_path, compress):
    gray, levels = LAYOUTS["odd-1024-levels"]
    data = _write(tmp_path / "l.oas", gray, levels, 0.016, compress).read_bytes()
    rng = random.Random(SEED)
    refused = 0
    for _ in range(80):
        at, xor = rng.randrange(len(data) - 4), rng.randrange(1, 256)
        bad = bytearray(data)
        bad[at] ^= xor
        problems, same = _verdict(tmp_path, bytes(bad), gray, levels)
        assert problems and "validation signature" in problems[0]
        problems, same = _verdict(tmp_path, _signed(bytes(bad)), gray, levels)
        assert bool(problems) != same, at  # refused, or read as the very layout
        refused += bool(problems)
    assert refused > 50


def _cblock_file(tmp_path) -> tuple[bytes, int, np.ndarray, int]:
    gray, levels = LAYOUTS["odd-1024-levels"]
    data = _write(tmp_path / "l.oas", gray, levels, 0, True).read_bytes()
    return data, data.index(bytes([oasis_bulk.CBLOCK, 0])), gray, levels


@pytest.mark.parametrize("field, value, expect", [
    (1, 1 << 40, "more than labflow reads"),  # inflated size beyond what may be declared
    (1, 7, "inflates to more than 7 bytes"),  # smaller than the records it holds
    (2, 1 << 40, "compressed bytes"),  # more compressed bytes than the file has
    (0, 3, "compression type 3"),
])
def test_declared_cblock_sizes_are_checked(tmp_path, field, value, expect):
    data, at, gray, levels = _cblock_file(tmp_path)
    c = oasis_bulk._Cursor(data, at + 1)
    fields = [c.uint() for _ in range(3)]
    fields[field] = value
    new = data[:at + 1] + b"".join(uint(v) for v in fields) + data[c.pos:]
    problems, same = _verdict(tmp_path, _signed(new), gray, levels)
    assert problems and expect in problems[0] and not same, problems


def test_a_repetition_of_more_copies_than_pixels_is_refused_before_it_is_expanded(tmp_path):
    records = bytes([RECTANGLE, 0x40 | 0x20 | 0x10 | 0x08 | 0x04 | 0x02 | 0x01]) + uint(1) + uint(0) \
        + uint(1000) + uint(1000) + sint(0) + sint(0) + uint(1) + uint(1 << 30) + uint(1 << 30) + uint(1000) \
        + uint(1000)
    gray = np.ones((4, 4), np.uint16)
    problems, same = _verdict(tmp_path, _file(records), gray, 2)
    assert problems and "a repetition of more than 16 copies" in problems[0]


def test_a_wrong_signature_and_no_signature_are_refused(tmp_path):
    gray, levels = LAYOUTS["odd-2-levels"]
    data = _write(tmp_path / "l.oas", gray, levels, 0, False).read_bytes()
    problems, _ = _verdict(tmp_path, data[:-1] + bytes([data[-1] ^ 1]), gray, levels)
    assert "validation signature (CRC32)" in problems[0] and "damaged" in problems[0]
    unsigned = data[:-5] + uint(0) + bytes(4)  # scheme 0: no signature
    problems, _ = _verdict(tmp_path, unsigned, gray, levels)
    assert "no validation signature" in problems[0]


def test_a_wrong_table_offset_is_refused(tmp_path):
    gray, levels = LAYOUTS["odd-2-levels"]
    data = _write(tmp_path / "l.oas", gray, levels, 0, False).read_bytes()
    at = len(data) - oasis_bulk.END_BYTES + 2  # END, the CELLNAME table's flag, then its offset
    table = oasis_bulk._Cursor(data, at).uint()
    assert len(uint(table)) == len(uint(table - 1))
    new = data[:at] + uint(table - 1) + data[at + len(uint(table)):]
    problems, _ = _verdict(tmp_path, _signed(new), gray, levels)
    assert f"the CELLNAME table is declared at byte {table - 1}, but its first record is at byte {table}" \
        in problems[0]


def _two_levels(lib, top, cell):
    middle = lib.new_cell("B")
    middle.add(gdstk.Reference(cell))
    top.add(gdstk.Reference(middle, (0, 500)))


@pytest.mark.parametrize("what, extra, expect", [
    ("a polygon", lambda lib, top, cell: cell.add(gdstk.Polygon([(0, 0), (3, 0), (3, 1), (1, 2)], layer=1)),
     "POLYGON record"),
    ("a rotated placement",
     lambda lib, top, cell: top.add(gdstk.Reference(cell, (500, 0), rotation=np.pi / 2)), "rotated"),
    ("a text", lambda lib, top, cell: top.add(gdstk.Label("x", (0, 0))), "TEXT record"),
    ("two levels of cells", _two_levels, "more than one level below"),
])
def test_what_the_reader_does_not_read_is_refused_in_one_line(tmp_path, what, extra, expect):
    _gdstk_file(tmp_path / "g.oas", "crc32", 0, extra)
    with pytest.raises(InputError) as e:
        oasis_bulk.scan(tmp_path / "g.oas", 10**6)
    assert expect in str(e.value) and "\n" not in str(e.value), what


def test_verify_reads_every_oasis_in_bulk_and_never_through_gdstk(tmp_path, monkeypatch):
    monkeypatch.setattr(verify_mod, "_check_vector", lambda *a: pytest.fail("an OASIS went to gdstk"))
    gray, levels = LAYOUTS["odd-1024-levels"]
    manifest = export_package(source(gray, levels), tmp_path / "pkg", ExportOptions(formats=("oasis",),
                                                                                       tile_mm=0.016))
    assert manifest["verification"]["ok"]
    monkeypatch.setattr(band_check, "BAND_PIXELS", 41 * 5)  # bands of 5 rows: each compared as it comes
    report = verify_package(tmp_path / "pkg", source(gray, levels))
    assert report.ok and report.files[0].polygons == manifest["verification"]["files"][0]["polygons"]


@pytest.mark.parametrize("segment", [61, 97])
def test_cells_split_across_segments_and_sharing_them_read_the_same(tmp_path, monkeypatch, segment):
    monkeypatch.setattr(oasis_bulk, "SEGMENT", segment)
    for name in ("grating", "odd-1024-levels"):
        gray, levels = CASES[name]
        path = _write(tmp_path / f"{name}.oas", gray, levels, 0.016, False)
        sc = oasis_bulk.scan(path, gray.size)
        ranges = [r for c in sc.cells.values() for r in c.pieces]
        assert any(len(c.pieces) > 1 for c in sc.cells.values())  # a cell read from several pieces
        assert any(b > 0 for _, b, _ in ranges) and any(e > 0 for _, _, e in ranges)  # pieces shared
        image, problems = _bands(path, gray.shape, levels)
        assert not problems and np.array_equal(image, gray), name
