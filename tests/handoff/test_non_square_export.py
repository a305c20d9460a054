"""A layout with more rows than columns (the paper's 32,160 x 21,440 px element, scaled down): one export
of GDS, OASIS and 16-bit TIFF keeps its extent in every format, and the TIFF writer holds a band, not
the image."""

from __future__ import annotations

import tracemalloc

import gdstk
import numpy as np
import tifffile

from labflow.handoff import package
from labflow.handoff.grid import Grid
from labflow.handoff.package import ExportOptions, export_package
from labflow.handoff.raster import rasterise
from labflow.io import bitmap
from tests.handoff.conftest import klayout_polygons, source

RNG = np.random.default_rng(2144)
ROWS, COLS = 230, 150  # 3 x 2 cells of 100 px at tile_mm 0.1, the last of each partial
GRAY = np.repeat(RNG.integers(1, 1024, (ROWS, COLS // 2)), 2, axis=1).astype(np.uint16)  # no gray 0


def test_one_export_of_a_non_square_layout_keeps_its_extent_in_gds_oasis_and_tiff(tmp_path, monkeypatch):
    monkeypatch.setattr(package, "BAND_BYTES", 8 * COLS * 40)  # TIFF strips of 40 rows: 6, the last 30
    manifest = export_package(source(GRAY, 1024), tmp_path / "pkg", ExportOptions(
        formats=("gds", "oasis", "tiff"), tile_mm=0.1, jobs=2), name="tall")
    assert manifest["verification"]["ok"] and manifest["size_px"] == [ROWS, COLS]
    assert manifest["gds"]["cells"] == 3 * 2 + 1
    files = {f["format"]: tmp_path / "pkg" / f["path"] for f in manifest["files"]}
    for fmt, read in (("gds", gdstk.read_gds), ("oasis", gdstk.read_oas)):
        (top,) = read(str(files[fmt]), unit=1e-6).top_level()
        # in µm: x spans the columns, y the rows
        np.testing.assert_allclose(top.bounding_box(), [[0, 0], [COLS, ROWS]], atol=1e-6)
        raster = rasterise(klayout_polygons(files[fmt])[0], Grid((ROWS, COLS), (1000, 1000)))
        assert raster.overlaps == 0 and np.array_equal(raster.gray, GRAY), fmt
    with open(files["tiff"], "rb") as f:
        assert f.read(4) == b"II*\0"  # classic little-endian TIFF (version 42), far below 4 GiB
    with tifffile.TiffFile(files["tiff"]) as tif:
        page = tif.pages[0]
        assert not tif.is_bigtiff and page.shape == (ROWS, COLS) and page.rowsperstrip == 40
        assert list(page.databytecounts) == [2 * COLS * 40] * 5 + [2 * COLS * 30]
        np.testing.assert_array_equal(page.asarray(), GRAY)


def test_the_tiff_writer_holds_a_band_not_the_image(tmp_path):
    h, w, rows = 8000, 1500, 100  # a 24 MB image in 80 bands of 0.3 MB
    base = np.arange(rows * w, dtype=np.uint16).reshape(rows, w) % 1021
    bands = ((base + r) % 1021 for r in range(0, h, rows))
    tracemalloc.start()
    try:
        bitmap.write_tiff(tmp_path / "tall.tif", (h, w), bands, rows)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2 * h * w / 8  # the whole image would be 24 MB; a few bands are about 1 MB
    image = tifffile.imread(tmp_path / "tall.tif")
    np.testing.assert_array_equal(image[::rows], (base[0] + np.arange(0, h, rows)[:, None]) % 1021)
    np.testing.assert_array_equal(image[-rows:], (base + h - rows) % 1021)


def test_a_tiff_whose_pixels_pass_the_classic_limit_is_a_bigtiff_read_back_exactly(tmp_path, monkeypatch):
    monkeypatch.setattr(bitmap, "CLASSIC_TIFF_BYTES", GRAY.nbytes - 1)  # as a 4 GiB image would be
    bitmap.write_tiff(tmp_path / "big.tif", GRAY.shape, [GRAY[:100], GRAY[100:200], GRAY[200:]], 100)
    with open(tmp_path / "big.tif", "rb") as f:
        assert f.read(4) == b"II+\0"  # BigTIFF (version 43)
    with tifffile.TiffFile(tmp_path / "big.tif") as tif:
        assert tif.is_bigtiff
        np.testing.assert_array_equal(tif.pages[0].asarray(), GRAY)
    monkeypatch.setattr(bitmap, "CLASSIC_TIFF_BYTES", GRAY.nbytes)
    bitmap.write_tiff(tmp_path / "classic.tif", GRAY.shape, [GRAY], ROWS)
    assert (tmp_path / "classic.tif").read_bytes()[:4] == b"II*\0"
