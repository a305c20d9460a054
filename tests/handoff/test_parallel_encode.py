"""Tiles and bitmap bands encoded by several threads, written in order by one: the same bytes for any jobs."""

from __future__ import annotations

import datetime as dt
import os

import numpy as np
import pytest
import tifffile
from PIL import Image

from labflow.handoff import package
from labflow.handoff.package import ExportOptions, _write_bitmap, _write_vector, default_jobs, export_package
from tests.handoff.conftest import source

RNG = np.random.default_rng(24)
GRAY = np.repeat(RNG.integers(0, 64, (70, 90)), 2, axis=1).astype(np.uint16)  # runs of 2 px: rectangles


@pytest.mark.parametrize("tile_mm", [0, 0.02])
def test_gds_and_oasis_are_byte_identical_for_any_jobs(tmp_path, tile_mm, monkeypatch):
    monkeypatch.setattr(package, "BLOCK", 32)  # several blocks even in one flat cell
    files = {}
    for jobs in (1, 2, 3):
        paths = {"gds": tmp_path / f"{jobs}.gds", "oasis": tmp_path / f"{jobs}.oas"}
        _write_vector(paths, source(GRAY, 64), ExportOptions(tile_mm=tile_mm, jobs=jobs), "par",
                      np.arange(64), np.zeros(64, np.int64), now=dt.datetime(2026, 12, 23))
        files[jobs] = {f: p.read_bytes() for f, p in paths.items()}
    assert files[1] == files[2] == files[3]
    assert len(files[1]["gds"]) > 64 * 1000


@pytest.mark.parametrize("fmt", ["png", "tiff"])
def test_png_and_tiff_are_byte_identical_for_any_jobs_and_read_back_exactly(tmp_path, fmt, monkeypatch):
    monkeypatch.setattr(package, "BAND_BYTES", 8 * 180 * 4)  # bands of 4 rows: 18 of them
    gray = np.vstack([GRAY, GRAY[::-1] * 5]).astype(np.uint16)  # 140 x 180, levels up to 315
    files = {}
    for jobs in (1, 2, 3):
        _write_bitmap(tmp_path / f"{jobs}.{fmt}", fmt, source(gray, 1024), jobs)
        files[jobs] = (tmp_path / f"{jobs}.{fmt}").read_bytes()
    assert files[1] == files[2] == files[3]
    read = tifffile.imread if fmt == "tiff" else lambda p: np.asarray(Image.open(p))
    np.testing.assert_array_equal(read(tmp_path / f"3.{fmt}"), gray)
    if fmt == "tiff":
        with tifffile.TiffFile(tmp_path / "3.tiff") as tif:
            assert tif.pages[0].rowsperstrip == 4
    else:
        assert files[3].count(b"IDAT") == 140 // 4 + 1  # a deflate segment per band, then the stream's end


def test_a_png_and_tiff_package_written_by_three_jobs_passes_its_read_back(tmp_path, monkeypatch):
    monkeypatch.setattr(package, "BAND_BYTES", 8 * 180 * 16)
    pools, in_order = [], package.in_order

    def counted(fn, calls, jobs):
        pools.append(jobs)
        return in_order(fn, calls, jobs)

    monkeypatch.setattr(package, "in_order", counted)
    opt = ExportOptions(formats=("png", "tiff"), jobs=3)
    manifest = export_package(source(GRAY, 64), tmp_path / "pkg", opt)
    assert pools == [3, 3]  # the export's jobs reached both writers
    assert manifest["verification"]["ok"], manifest["verification"]["verdict"]
    assert [f["format"] for f in manifest["files"]] == ["png", "tiff", "preview"]


def test_jobs_default_to_the_cores_this_process_may_use():
    assert default_jobs() == len(os.sched_getaffinity(0))


def test_the_cli_takes_jobs_and_refuses_a_negative_count_in_one_line(tmp_path):
    from typer.testing import CliRunner

    from labflow.cli import app
    from labflow.store import Array, Store

    store = Store.create(tmp_path / "labstore")
    store.put("layout", "g", {"pitch_m": [1e-6, 1e-6], "levels": 64, "polarity": "depth"},
              {"gray": Array(GRAY, "1", pitch=(1e-6, 1e-6))})
    sizes = []
    for jobs in ("1", "2"):
        out = tmp_path / f"j{jobs}"
        res = CliRunner().invoke(app, ["handoff", "export", "layout:g", "--format", "oasis", "--jobs", jobs,
                                       "--tile-mm", "0.02", "-o", str(out), "--store", str(store.root)])
        assert res.exit_code == 0, res.output
        sizes.append(next(out.glob("*.oas")).read_bytes())
    assert sizes[0] == sizes[1]
    res = CliRunner().invoke(app, ["handoff", "export", "layout:g", "--jobs", "-1", "-o", str(tmp_path / "n"),
                                   "--store", str(store.root)])
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1 and "jobs" in res.output
    assert not (tmp_path / "n").exists()
