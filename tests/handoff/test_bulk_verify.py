"""The GDS read-back in bulk and by band (labflow.io.gds_bulk, labflow.handoff.band_check): the same verdict
as the gdstk child, band after band against the layout record, damaged rectangles refused by name."""

from __future__ import annotations

import hashlib
import json

import gdstk
import numpy as np
import pytest

from labflow.handoff import band_check
from labflow.handoff.band_check import Summary
from labflow.handoff.package import ExportOptions, export_package
from labflow.handoff.verify import FileReport, _bulk_vector, _check_vector, verify_package
from labflow.io.gds_bulk import NotBulk, scan
from tests.handoff.conftest import LAYOUTS, source


def _package(tmp_path, name="odd-1024-levels", tile_mm=0.01, gray=None, levels=None):
    if gray is None:
        gray, levels = LAYOUTS[name]
    out = tmp_path / "pkg"
    manifest = export_package(source(gray, levels), out, ExportOptions(formats=("gds",), tile_mm=tile_mm))
    assert manifest["verification"]["ok"], manifest["verification"]["verdict"]
    return gray, levels, out, manifest


@pytest.mark.parametrize("tile_mm", [0, 0.01])
@pytest.mark.parametrize("name", ["odd-2-levels", "odd-1024-levels", "checkerboard"])
def test_bulk_read_back_agrees_with_the_gdstk_child(tmp_path, name, tile_mm):
    gray, levels, out, manifest = _package(tmp_path, name, tile_mm)
    path = out / manifest["files"][0]["path"]
    bulk, child = FileReport("a", "gds"), FileReport("b", "gds")
    summary = Summary(gray.shape, levels, str(gray.dtype), source(gray, levels))
    assert _bulk_vector(path, "gds", manifest, bulk, summary)
    image = _check_vector(path, "gds", manifest, child)
    assert not bulk.problems and not child.problems
    assert (bulk.polygons, bulk.vertices, bulk.per_level) == (child.polygons, child.vertices, child.per_level)
    want = Summary(gray.shape, levels, str(gray.dtype))
    want.add_image(image)
    assert summary.digest == want.digest == manifest["layout"]["sha256"]
    assert summary.first_difference is None and np.array_equal(summary.preview, want.preview)


def test_bands_are_compared_one_after_another_against_the_record(tmp_path, monkeypatch):
    gray = (np.add.outer(np.arange(60), np.arange(20)) % 7).astype(np.uint16)
    gray, levels, out, manifest = _package(tmp_path, gray=gray, levels=7, tile_mm=0.01)
    monkeypatch.setattr(band_check, "BAND_PIXELS", 200)  # 10 rows of 20 px a band
    rows = []
    changed = gray.copy()
    changed[47, 13] = (changed[47, 13] + 1) % 7
    summary = Summary(gray.shape, levels, "uint16", source(changed, levels))
    reply = {"problems": []}
    table = {(r["layer"], r["datatype"]): r["gray"] for r in manifest["level_table"] if "layer" in r}
    for row0, band in band_check.gds_bands(out / manifest["files"][0]["path"], manifest, table,
                                           reply["problems"], reply):
        rows.append((row0, band.shape[0]))
        summary.add(row0, band)
    assert rows == [(i, 10) for i in range(0, 60, 10)] and not reply["problems"]
    assert summary.first_difference == (47, 13, int(gray[47, 13]), int(changed[47, 13]))


def _tamper(out, manifest, change):
    """Apply ``change`` to the GDS's bytes and rewrite the manifest's size and sha256 to match."""
    path = out / manifest["files"][0]["path"]
    data = bytearray(path.read_bytes())
    change(data)
    path.write_bytes(bytes(data))
    m = json.loads((out / "manifest.json").read_text())
    m["files"][0].update(bytes=len(data), sha256=hashlib.sha256(data).hexdigest())
    (out / "manifest.json").write_text(json.dumps(m))
    return path


def _first_rectangle(data: bytearray) -> int:
    return bytes(data).index(bytes.fromhex("00040800" "00060d02"))


def _set_word(data: bytearray, at: int, value: int) -> None:
    data[at:at + 4] = int(value).to_bytes(4, "big", signed=True)


@pytest.mark.parametrize("what, words, expect", [
    ("a rectangle moved by 1 nm off the pixel grid", {5: 1, 7: 1, 9: 1, 11: 1, 13: 1}, "pixel grid"),
    ("a rectangle moved one pixel right, over its neighbour", {5: 1000, 7: 1000, 9: 1000, 11: 1000, 13: 1000},
     "more than one polygon"),
    ("a rectangle on a layer the level table does not list", {2: (30000 << 16) | 6}, "level table"),
])
def test_a_damaged_rectangle_is_refused_by_name(tmp_path, what, words, expect):
    gray, levels, out, manifest = _package(tmp_path, tile_mm=0)

    def change(data):
        at = _first_rectangle(data)
        for k, delta in words.items():
            old = int.from_bytes(data[at + 4 * k:at + 4 * k + 4], "big", signed=True)
            _set_word(data, at + 4 * k, delta if k == 2 else old + delta)

    path = _tamper(out, manifest, change)
    scan(path)  # still a file of plain rectangles: the bulk reader, not gdstk, refuses it
    report = verify_package(out, source(gray, levels))
    assert not report.ok and expect in report.verdict, (what, report.verdict)
    assert "\n" not in report.verdict


def test_a_changed_level_is_found_at_its_pixel(tmp_path):
    gray, levels, out, manifest = _package(tmp_path, tile_mm=0)
    table = {(r["layer"], r["datatype"]): r["gray"] for r in manifest["level_table"] if "layer" in r}
    at = {}

    def change(data):
        i = _first_rectangle(data)
        layer = int.from_bytes(data[i + 8:i + 10], "big")
        other = next(lay for (lay, _), g in table.items() if lay != layer)
        at["gray"] = table[(other, 0)]
        data[i + 8:i + 10] = other.to_bytes(2, "big")
        x0, y1 = (int.from_bytes(data[i + 4 * k:i + 4 * k + 4], "big", signed=True) for k in (5, 10))
        at["pixel"] = (gray.shape[0] - y1 // 1000, x0 // 1000)

    _tamper(out, manifest, change)
    report = verify_package(out, source(gray, levels))
    r, c = at["pixel"]
    assert not report.ok
    assert f"first mismatching pixel (row {r}, col {c}): gray {at['gray']} in the file" in report.verdict


def test_a_file_of_other_shapes_goes_to_the_general_reader(tmp_path):
    lib = gdstk.Library(unit=1e-6, precision=1e-9)
    cell = lib.new_cell("TOP")
    cell.add(gdstk.Polygon([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)], layer=1))  # an L: 6 vertices
    lib.write_gds(str(tmp_path / "l.gds"))
    with pytest.raises(NotBulk):
        scan(tmp_path / "l.gds")
    lib = gdstk.Library(unit=1e-6, precision=1e-9)  # 4 vertices, in a rectangle's 64 bytes, not one
    lib.new_cell("TOP").add(gdstk.Polygon([(0, 0), (2, 0), (2, 2), (1, 3)], layer=1))
    lib.write_gds(str(tmp_path / "q.gds"))
    sc = scan(tmp_path / "q.gds")
    with pytest.raises(NotBulk):
        sc.read(*sc.pieces(sc.top)[0])
    report = FileReport("q", "gds")
    manifest = {"size_px": [3, 2], "pitch_m": [1e-6, 1e-6], "bbox_m": None, "written_levels": "gray 0",
                "level_table": [{"gray": 1, "layer": 1, "datatype": 0}]}
    assert not _bulk_vector(tmp_path / "q.gds", "gds", manifest, report, Summary((3, 2), 2, "uint16"))
    assert not report.problems
