"""The streamed OASIS writer (labflow.io.oasis): read back by KLayout and gdstk pixel for pixel, with its
repetitions, modal variables, CBLOCKs, END record and CRC32; flipped bytes refused by verify's reader."""

from __future__ import annotations

import hashlib
import json
import random
import shutil
import tracemalloc
import zlib

import gdstk
import numpy as np
import pytest

from labflow.handoff.grid import Grid
from labflow.handoff.package import ExportOptions, LayoutSource, _write_vector, export_package
from labflow.handoff.raster import Polygons, rasterise
from labflow.handoff.rects import rectangles
from labflow.handoff.verify import verify_package
from labflow.io import oasis
from tests.handoff.conftest import LAYOUTS, klayout_polygons, source


def _gdstk_polygons(path) -> Polygons:
    lib = gdstk.read_oas(str(path), unit=1e-9)
    (top,) = lib.top_level()
    polys = top.get_polygons()
    pts = np.concatenate([np.rint(p.points).astype(np.int64) for p in polys])
    return Polygons(pts, np.r_[0, np.cumsum([len(p.points) for p in polys])].astype(np.int64),
                    np.array([p.layer for p in polys], np.int64))


def _grating() -> np.ndarray:
    gray = np.zeros((48, 60), np.uint16)
    gray[4:44, 2:58:4] = 9  # 14 equal lines: one row of equal rectangles
    gray[46:48, 1:59:3] = 3  # 20 squares, 2 rows: merged down into 20 rectangles of 2 rows
    gray[0:4:2, 0:60:6] = 5  # a 2 x 10 array of 1 px rectangles
    return gray


CASES = {**{k: v for k, v in LAYOUTS.items()}, "grating": (_grating(), 16)}


def _export(tmp_path, gray, levels, tile_mm, compress):
    out = tmp_path / "pkg"
    manifest = export_package(source(gray, levels), out, ExportOptions(formats=("oasis",), tile_mm=tile_mm,
                                                                       oasis_compress=compress))
    assert manifest["verification"]["ok"], manifest["verification"]["verdict"]
    return out / manifest["files"][0]["path"], manifest


@pytest.mark.parametrize("compress", [False, True])
@pytest.mark.parametrize("tile_mm", [0, 0.016])
@pytest.mark.parametrize("name", CASES)
def test_klayout_and_gdstk_read_every_pixel_back(tmp_path, name, tile_mm, compress):
    gray, levels = CASES[name]
    path = tmp_path / "l.oas"
    info = _write_vector({"oasis": path}, source(gray, levels), ExportOptions(tile_mm=tile_mm,
                                                                              oasis_compress=compress),
                         "l", np.arange(levels), np.zeros(levels, np.int64))
    assert gdstk.oas_validate(str(path))[0] is True
    grid = Grid(gray.shape, (1000, 1000))
    for polys in (klayout_polygons(path)[0], _gdstk_polygons(path)):
        raster = rasterise(polys, grid)
        assert raster.overlaps == 0
        assert np.array_equal(raster.gray, gray)
        assert np.array_equal(raster.count, (gray != 0).astype(int))
    assert info["cells"] == (1 if tile_mm == 0 else 1 + info["references"])


def test_repetitions_write_fewer_records_than_rectangles(tmp_path):
    gray = _grating()
    r = rectangles(gray)
    data, starts = oasis.rectangle_records(r.level, r.c0, gray.shape[0] - r.r1, r.c1 - r.c0, r.r1 - r.r0,
                                           (1000, 1000), np.arange(16), np.zeros(16, np.int64))
    assert len(r) == 14 + 20 + 20
    assert starts.size - 1 == 3  # one record per row or array: 14 lines, 20 columns, a 10 x 2 array
    plain = oasis.rectangle_records(r.level, r.c0, gray.shape[0] - r.r1, r.c1 - r.c0, r.r1 - r.r0,
                                    (1000, 1000), np.arange(16), np.zeros(16, np.int64), repeat=False)
    assert plain[1].size - 1 == len(r) and plain[0].size > 3 * data.size


def test_modal_variables_leave_out_what_the_record_before_gave():
    # two 2 x 3 px rectangles of layer 4 side by side but 5 px apart, then one of layer 6 at the same y
    data, starts = oasis.rectangle_records(np.array([4, 4, 6]), np.array([0, 5, 20]), np.array([1, 1, 1]),
                                           np.array([2, 2, 2]), np.array([3, 3, 3]), (1000, 1000),
                                           np.arange(8), np.zeros(8, np.int64), repeat=False)
    records = [bytes(data[a:b]) for a, b in zip(starts[:-1], starts[1:])]
    sx = oasis.sint
    assert records[0] == bytes([20, 0x40 | 0x20 | 0x10 | 0x08 | 0x02 | 0x01, 4, 0]) + oasis.uint(2000) \
        + oasis.uint(3000) + sx(0) + sx(1000)
    assert records[1] == bytes([20, 0x10]) + sx(5000)  # only x changes, relative to the last
    assert records[2] == bytes([20, 0x10 | 0x01, 6]) + sx(15000)


def test_integers_strings_and_the_end_record_follow_the_format(tmp_path):
    assert oasis.uint(0) == b"\0" and oasis.uint(127) == b"\x7f" and oasis.uint(128) == b"\x80\x01"
    assert oasis.uint(2**21 + 5) == bytes([0x85, 0x80, 0x80, 0x01])
    assert oasis.sint(-1) == b"\x03" and oasis.sint(64) == b"\x80\x01" and oasis.sint(-3) == b"\x07"
    values = np.random.default_rng(3).integers(0, 2**40, 200)
    present = values % 3 != 0
    data, starts = oasis.encode([(values, present, False), (values % 256, None, True)])
    want = b"".join((oasis.uint(int(v)) if p else b"") + bytes([int(v) % 256])
                    for v, p in zip(values, present))
    assert bytes(data) == want and starts[-1] == len(want)
    path, _ = _export(tmp_path, *LAYOUTS["odd-1024-levels"], 0, True)
    raw = path.read_bytes()
    assert raw.startswith(oasis.MAGIC + bytes([oasis.START]) + oasis.string("1.0"))
    end = raw[-oasis.END_BYTES:]
    assert end[0] == oasis.END and end[-5] == 1  # validation scheme 1: CRC32
    assert int.from_bytes(end[-4:], "little") == zlib.crc32(raw[:-4])
    table = end[2:]  # cellname table: flag 1 (strict), then its offset
    offset, k = 0, 0
    while True:
        offset |= (table[k] & 0x7F) << 7 * k
        if not table[k] & 0x80:
            break
        k += 1
    assert end[1] == 1 and raw[offset] == oasis.CELLNAME


def test_cblocks_split_only_between_records_and_inflate_to_them():
    gray = LAYOUTS["odd-2-levels"][0]
    r = rectangles(gray)
    data, starts = oasis.rectangle_records(r.level, r.c0, gray.shape[0] - r.r1, r.c1 - r.c0, r.r1 - r.r0,
                                           (1000, 1000), np.arange(2), np.zeros(2, np.int64))
    packed = oasis.cblocks(data, starts, limit=64)
    out, at, blocks = b"", 0, 0
    while at < len(packed):
        assert packed[at] == oasis.CBLOCK and packed[at + 1] == 0  # DEFLATE
        fields, k = [], at + 2
        for _ in range(2):
            v, s = 0, 0
            while True:
                v |= (packed[k] & 0x7F) << s
                s, k = s + 7, k + 1
                if not packed[k - 1] & 0x80:
                    break
            fields.append(v)
        chunk = zlib.decompress(packed[k:k + fields[1]], -15)
        assert len(chunk) == fields[0] <= max(64, int(np.diff(starts).max()))
        assert len(out) in set(starts.tolist())  # each block starts on a record
        out, at, blocks = out + chunk, k + fields[1], blocks + 1
    assert out == data.tobytes() and blocks > 1


def _lazy_source(rows: int, cols: int) -> LayoutSource:
    """A ``rows x cols`` grating made tile by tile, never held whole."""
    def tiles(t):
        for i in range(0, rows, t[0]):
            for j in range(0, cols, t[1]):
                r, c = np.arange(i, min(i + t[0], rows)), np.arange(j, min(j + t[1], cols))
                yield (slice(i, i + r.size), slice(j, j + c.size)), ((r[:, None] // 3 + c[None, :]) % 5
                                                                     ).astype(np.uint16)

    return LayoutSource((rows, cols), (1e-6, 1e-6), 5, "uint16", "", tiles)


def test_memory_stays_that_of_one_tile_whatever_the_layout_size(tmp_path):
    peaks = []
    for cols in (512, 4096):
        tracemalloc.start()
        _write_vector({"oasis": tmp_path / f"{cols}.oas"}, _lazy_source(512, cols),
                      ExportOptions(tile_mm=0.256), "lazy", np.arange(5), np.zeros(5, np.int64))
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    assert peaks[1] < 1.5 * peaks[0]  # 8 times the pixels, not 8 times the memory


SEED = 24


@pytest.mark.slow
def test_flipped_bytes_are_refused_by_the_reader_verify_uses(tmp_path):
    """Each seeded flip is refused by its CRC32; with the CRC forged to match, it is refused in one
    line or reads as the very layout (verify's gdstk child never crashes labflow nor says OK wrongly)."""
    gray, levels = LAYOUTS["odd-1024-levels"]
    path, _ = _export(tmp_path, gray, levels, 0.016, True)
    base = tmp_path / "pkg"
    rng = random.Random(SEED)
    size = path.stat().st_size
    for i in range(3):
        at, xor = rng.randrange(size), rng.randrange(1, 256)
        for forge in (False, True):
            work = tmp_path / f"case{i}{forge}"
            shutil.copytree(base, work)
            target = work / path.name
            data = bytearray(target.read_bytes())
            data[at] ^= xor
            if forge and at < size - 4:
                data[-4:] = zlib.crc32(bytes(data[:-4])).to_bytes(4, "little")
            target.write_bytes(bytes(data))
            m = json.loads((work / "manifest.json").read_text())  # the attacker rewrites its checksum too
            m["files"][0].update(bytes=len(data), sha256=hashlib.sha256(data).hexdigest())
            (work / "manifest.json").write_text(json.dumps(m))
            report = verify_package(work, source(gray, levels))
            assert "\n" not in report.verdict
            if not forge or at >= size - 4:
                assert not report.ok and "validation signature" in report.verdict, (at, report.verdict)
            elif report.ok:
                assert report.files[0].identical


def test_the_cli_writes_cblocks_unless_told_not_to(tmp_path):
    from typer.testing import CliRunner

    from labflow.cli import app
    from labflow.store import Array, Store

    store = Store.create(tmp_path / "labstore")
    gray = LAYOUTS["odd-1024-levels"][0]
    store.put("layout", "noise", {"pitch_m": [1e-6, 1e-6], "levels": 1024, "polarity": "depth"},
              {"gray": Array(gray, "1", pitch=(1e-6, 1e-6))})
    sizes = {}
    for flag in ("--oasis-cblock", "--no-oasis-cblock"):
        out = tmp_path / flag.strip("-")
        res = CliRunner().invoke(app, ["handoff", "export", "layout:noise", "--format", "oasis", "-o",
                                       str(out), flag, "--store", str(store.root)])
        assert res.exit_code == 0, res.output
        (path,) = out.glob("*.oas")
        raster = rasterise(klayout_polygons(path)[0], Grid(gray.shape, (1000, 1000)))
        assert np.array_equal(raster.gray, gray)
        sizes[flag] = path.stat().st_size
    assert sizes["--oasis-cblock"] < 0.8 * sizes["--no-oasis-cblock"]


def test_verify_gives_a_compressed_oasis_the_time_its_geometry_needs(tmp_path):
    from labflow.handoff.import_vector import read_timeout_s
    from labflow.handoff.verify import child_timeout_s

    gray = _grating()
    path, manifest = _export(tmp_path, np.tile(gray, (4, 4)), 16, 0, True)
    polygons = sum(r.get("polygons", 0) for r in manifest["level_table"])
    assert 64 * polygons > 10 * path.stat().st_size  # far fewer bytes than its geometry
    timeout = child_timeout_s(path, manifest)
    assert timeout == read_timeout_s(64 * polygons) > read_timeout_s(path.stat().st_size)
