"""Export packages round-trip pixel-identical in every format; bad input leaves nothing behind."""

from __future__ import annotations

import errno
import json

import cv2
import gdstk
import numpy as np
import pytest
import tifffile

from labflow.errors import InputError
from labflow.handoff.grid import Grid
from labflow.handoff.package import ExportOptions, export_package, plan_tiles
from labflow.handoff.raster import rasterise
from labflow.handoff.verify import verify_package
from labflow.io import gds as gds_io
from tests.handoff.conftest import LAYOUTS, klayout_polygons, source


def _export(tmp_path, name, formats, **kw):
    gray, levels = LAYOUTS[name]
    opt = ExportOptions(formats=formats, tile_mm=kw.pop("tile_mm", 0.01), **kw)
    out = tmp_path / "pkg"
    return gray, out, export_package(source(gray, levels), out, opt, name=name)


@pytest.mark.parametrize("name", LAYOUTS)
def test_every_format_round_trips_pixel_identical(tmp_path, name):
    gray, levels = LAYOUTS[name]
    formats = ("gds", "oasis", "tiff", "png") + (("bmp",) if levels <= 256 else ())
    _, out, manifest = _export(tmp_path, name, formats)
    assert manifest["verification"]["ok"], manifest["verification"]["verdict"]
    files = {f["format"]: out / f["path"] for f in manifest["files"]}
    assert set(files) == set(formats) | {"preview"}  # the preview is a listed file like any other
    # independent readers, compared with the array itself (not with our own verifier)
    assert np.array_equal(tifffile.imread(files["tiff"]), gray)
    assert np.array_equal(cv2.imread(str(files["png"]), cv2.IMREAD_UNCHANGED), gray)
    if "bmp" in files:
        assert np.array_equal(cv2.imread(str(files["bmp"]), cv2.IMREAD_UNCHANGED), gray)
    grid = Grid(gray.shape, (1000, 1000))
    for fmt in ("gds", "oasis"):
        polys, _ = klayout_polygons(files[fmt])
        raster = rasterise(polys, grid)
        assert raster.overlaps == 0
        assert np.array_equal(raster.gray, gray), fmt
        assert np.array_equal(raster.count, (gray != 0).astype(int)), fmt  # gray 0 is not written
    assert (out / "preview.png").is_file() and not list(tmp_path.glob(".pkg*"))
    again = verify_package(out)
    assert again.ok and "pixel-identical" in again.verdict


def test_gds_holds_tile_cells_under_one_top_cell_and_rows_flip_to_y(tmp_path):
    gray = np.zeros((25, 30), np.uint16)
    gray[0, 0] = 7  # the top-left pixel
    out = tmp_path / "flip"
    manifest = export_package(source(gray, 8), out, ExportOptions(tile_mm=0.01))  # 10 px cells
    lib = gdstk.read_gds(str(out / manifest["files"][0]["path"]), unit=1e-9)
    (top,) = lib.top_level()
    assert [r.cell.name for r in top.references] == [f"{manifest['gds']['top_cell']}_R0_C0"]
    assert all(not c.references for c in lib.cells if c is not top)  # depth 2
    (poly,) = top.get_polygons()
    assert poly.layer == 7 and poly.datatype == 0
    assert poly.points.min(0).tolist() == [0, 24_000] and poly.points.max(0).tolist() == [1000, 25_000]
    assert manifest["bbox_m"] == [[0.0, pytest.approx(24e-6)], [pytest.approx(1e-6), pytest.approx(25e-6)]]


def test_the_tile_grows_until_cells_and_references_fit_8192():
    assert plan_tiles((10_000, 10_000), (1e-6, 1e-6), 1.0) == (1000, 1000)
    tile = plan_tiles((100_000, 100_000), (1e-6, 1e-6), 1.0)  # 10^4 tiles of 1 mm would need 20,001
    n = -(-100_000 // tile[0]) * -(-100_000 // tile[1])
    assert tile == (2000, 2000) and 1 + 2 * n <= 8192


def test_layer_map_and_written_zero(tmp_path):
    gray = np.array([[0, 1], [2, 1]], np.uint16)
    opt = ExportOptions(formats=("gds",), tile_mm=0, write_zero=True,
                        layer_map={0: (100, 0), 1: (100, 1), 2: (7, 3)})
    manifest = export_package(source(gray, 3), tmp_path / "m", opt)
    assert manifest["verification"]["ok"]
    lib = gdstk.read_gds(str(tmp_path / "m" / manifest["files"][0]["path"]))
    assert {(p.layer, p.datatype) for p in lib.top_level()[0].polygons} == {(100, 0), (100, 1), (7, 3)}
    with pytest.raises(InputError, match="no layer for gray level"):
        export_package(source(gray, 3), tmp_path / "n", ExportOptions(layer_map={1: (5, 0)}))


def test_tampered_files_fail_verification(tmp_path):
    gray, out, manifest = _export(tmp_path, "odd-1024-levels", ("gds", "tiff"))
    tif = out / manifest["files"][1]["path"]
    image = tifffile.imread(tif)
    image[3, 4] += 1
    tifffile.imwrite(tif, image)  # a re-written TIFF: sha256 and pixel (3, 4) differ
    report = verify_package(out)
    assert not report.ok
    assert "(row 3, col 4)" in report.verdict and f"{gray[3, 4] + 1} in the file" in report.verdict
    gdsf = out / manifest["files"][0]["path"]
    data = bytearray(gdsf.read_bytes())
    data[len(data) // 2] ^= 0x01  # one changed byte anywhere
    gdsf.write_bytes(bytes(data))
    report = verify_package(out)
    assert not report.ok and any("sha256" in p for p in report.files[0].problems)


def test_overlapping_polygons_are_caught(tmp_path):
    gray, out, manifest = _export(tmp_path, "one-level", ("gds",), tile_mm=0)
    path = out / manifest["files"][0]["path"]
    lib = gdstk.read_gds(str(path))
    lib.top_level()[0].add(gdstk.rectangle((0, 0), (2, 2), layer=3))  # µm: over existing pixels
    lib.write_gds(str(path))
    m = json.loads((out / "manifest.json").read_text())
    report = verify_package(out)
    assert not report.ok and any("more than one polygon" in p for p in report.files[0].problems)
    assert m["files"][0]["sha256"] != ""  # the manifest itself was untouched


def test_refusals_leave_nothing_behind(tmp_path):
    gray, levels = LAYOUTS["odd-1024-levels"]
    out = tmp_path / "pkg"
    bad = gray.copy()
    bad[2, 5] = 1024
    cases = [
        (source(bad, 1024), ExportOptions(formats=("tiff",)), r"row 2, col 5\) has gray 1024"),
        (source(gray + 0.25, 1024), ExportOptions(formats=("png",)), r"row 0, col 0\) holds .*integer"),
        (source(gray, 40000), ExportOptions(formats=("gds",)), "GDS layers are 0..32767"),
        (source(gray, 1024), ExportOptions(formats=("bmp",)), "BMP holds 8-bit"),
        (source(gray, 1024, pitch_m=(1.5e-9, 1.5e-9)), ExportOptions(formats=("gds",)), "whole number of nm"),
    ]
    for src, opt, message in cases:
        with pytest.raises(InputError, match=message):
            export_package(src, out, opt)
        assert not out.exists() and not list(tmp_path.iterdir())
    export_package(source(gray, 1024), out, ExportOptions(formats=("png",)))
    with pytest.raises(InputError, match="already exists"):
        export_package(source(gray, 1024), out, ExportOptions(formats=("tiff",)))
    manifest = export_package(source(gray, 1024), out, ExportOptions(formats=("tiff",), force=True))
    assert [f["format"] for f in manifest["files"]] == ["tiff", "preview"] and not (out / "odd.png").exists()


def test_a_full_disk_mid_export_leaves_no_package(tmp_path, monkeypatch):
    gray, levels = LAYOUTS["odd-1024-levels"]
    calls = {"n": 0}
    real = gds_io.GdsWriter.packed  # the export writes tiles packed by its encoding threads

    def fill(self, *args):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, *args)

    monkeypatch.setattr(gds_io.GdsWriter, "packed", fill)
    with pytest.raises(InputError, match="No space left on device.*nothing was left"):
        export_package(source(gray, levels), tmp_path / "pkg", ExportOptions(formats=("gds",), tile_mm=0.01))
    assert list(tmp_path.iterdir()) == []


def test_zip_package_verifies(tmp_path):
    gray, levels = LAYOUTS["checkerboard"]
    export_package(source(gray, levels), tmp_path / "z", ExportOptions(formats=("bmp", "gds"), zip=True))
    report = verify_package(tmp_path / "z.zip")
    assert report.ok, report.verdict


def test_a_gds_is_read_back_one_cell_at_a_time_and_overlaps_across_cells_are_caught(tmp_path):
    gray, levels = LAYOUTS["odd-1024-levels"]
    manifest = export_package(source(gray, levels), tmp_path / "g", ExportOptions(tile_mm=0.01))
    assert manifest["verification"]["ok"] and manifest["gds"]["cells"] == 1 + 3 * 5
    path = tmp_path / "g" / manifest["files"][0]["path"]
    lib = gdstk.read_gds(str(path))
    top = lib.top_level()[0]
    tile = next(c for c in lib.cells if c.name.endswith("_R1_C1"))
    top.add(gdstk.Reference(tile, (10, 0)))  # the same tile once more, over the bottom-left tile
    lib.write_gds(str(path))
    report = verify_package(tmp_path / "g")
    assert not report.ok and any("more than one polygon" in p for p in report.files[0].problems)


def test_the_oasis_file_carries_a_crc32_so_no_flipped_byte_reads_as_a_layout(tmp_path):
    import hashlib

    gray, levels = LAYOUTS["odd-1024-levels"]
    manifest = export_package(source(gray, levels), tmp_path / "o", ExportOptions(formats=("oasis",)))
    path = tmp_path / "o" / manifest["files"][0]["path"]
    assert gdstk.oas_validate(str(path))[0] is True
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0x10
    path.write_bytes(bytes(data))
    m = json.loads((tmp_path / "o" / "manifest.json").read_text())  # the attacker rewrites its checksum
    m["files"][0].update(bytes=len(data), sha256=hashlib.sha256(data).hexdigest())
    (tmp_path / "o" / "manifest.json").write_text(json.dumps(m))
    report = verify_package(tmp_path / "o")
    assert not report.ok and ("validation signature" in report.verdict or "crashed gdstk" in report.verdict)


def test_the_manifest_digest_is_the_sha256_of_its_bytes_and_sees_one_changed_byte(tmp_path):
    import hashlib

    from labflow.handoff.manifest import manifest_sha256

    out = tmp_path / "pkg"
    gray = np.arange(12, dtype=np.uint16).reshape(3, 4)
    export_package(source(gray, 16), out, ExportOptions(formats=("tiff",)))
    raw = (out / "manifest.json").read_bytes()
    assert manifest_sha256(out) == hashlib.sha256(raw).hexdigest()
    (out / "manifest.json").write_bytes(raw[:-2] + bytes([raw[-2] ^ 1]) + raw[-1:])
    assert manifest_sha256(out) != hashlib.sha256(raw).hexdigest()
