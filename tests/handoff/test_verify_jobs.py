"""Verify reads a GDS or an OASIS band by band in several threads: the same bands, counts and verdict
for any number of jobs, on good files and on damaged ones."""

from __future__ import annotations

import hashlib
import random
import threading
import zlib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.handoff import band_check
from labflow.handoff.band_check import vector_bands
from labflow.handoff.package import ExportOptions, _write_vector, export_package
from labflow.handoff.verify import verify_package
from tests.handoff.conftest import LAYOUTS, source

SEED = 24
GRAY, LEVELS = LAYOUTS["odd-1024-levels"]  # 29 x 41 px
BAND_ROWS = 3  # 10 bands


@pytest.fixture()
def threads(monkeypatch):
    """Small bands, and the threads that painted them."""
    monkeypatch.setattr(band_check, "BAND_PIXELS", GRAY.shape[1] * BAND_ROWS)
    seen: set[int] = set()
    paint = band_check._paint_band

    def spy(*args):
        seen.add(threading.get_ident())
        return paint(*args)

    monkeypatch.setattr(band_check, "_paint_band", spy)
    return seen


def _write(tmp_path: Path, fmt: str, compress: bool = True) -> Path:
    path = tmp_path / f"l.{'oas' if fmt == 'oasis' else fmt}"
    opt = ExportOptions(tile_mm=0.008, oasis_compress=compress)
    _write_vector({fmt: path}, source(GRAY, LEVELS), opt, "l", np.arange(LEVELS), np.zeros(LEVELS, np.int64))
    return path


def _read(path: Path, fmt: str, jobs: int) -> tuple[list[str], dict, list[int], str]:
    """Problems, counts, first rows of the bands, and a digest of the bands, with ``jobs`` threads."""
    problems: list[str] = []
    reply: dict = {}
    table = {(g, 0): g for g in range(LEVELS)}
    manifest = {"size_px": list(GRAY.shape), "pitch_m": [1e-6, 1e-6], "bbox_m": None,
                "written_levels": "gray 0"}
    rows, digest = [], hashlib.sha256()
    for row0, band in vector_bands(path, fmt, manifest, table, problems, reply, jobs):
        rows.append(row0)
        digest.update(np.ascontiguousarray(band).data)
    return problems, reply, rows, digest.hexdigest()


@pytest.mark.parametrize("fmt", ["gds", "oasis"])
def test_bands_are_painted_in_several_threads_and_read_the_same(tmp_path, threads, fmt):
    path = _write(tmp_path, fmt)
    one = _read(path, fmt, 1)
    assert threads == {threading.get_ident()}
    threads.clear()
    assert not one[0] and one[2] == list(range(0, GRAY.shape[0], BAND_ROWS))
    assert one[3] == hashlib.sha256(np.ascontiguousarray(GRAY[:BAND_ROWS * 10])).hexdigest()
    for jobs in (2, 3):
        assert _read(path, fmt, jobs) == one
    assert len(threads) > 1 and threading.get_ident() not in threads


def _gdstk_file(tmp_path: Path, fmt: str, extra: list[tuple[int, int, int, int, int]]) -> Path:
    """The layout's pixels but those of row 0 (room for more rectangles than pixels) as gdstk
    rectangles (layer = gray), and ``extra`` ones (x0, y0, x1, y1 nm, layer), written by gdstk as ``fmt``."""
    import gdstk

    lib = gdstk.Library(unit=1e-6, precision=1e-9)
    cell = lib.new_cell("TOP")
    h = GRAY.shape[0]
    for r, c in np.argwhere(GRAY[1:]) + [1, 0]:
        cell.add(gdstk.rectangle((c, h - r - 1), (c + 1, h - r), layer=int(GRAY[r, c])))
    for x0, y0, x1, y1, layer in extra:
        cell.add(gdstk.rectangle((x0 / 1000, y0 / 1000), (x1 / 1000, y1 / 1000), layer=layer))
    path = tmp_path / f"g.{fmt}"
    if fmt == "gds":
        lib.write_gds(str(path))
    else:
        lib.write_oas(str(path), validation="crc32")
    return path


H = GRAY.shape[0] * 1000
DAMAGE = {  # extra rectangles: the problem they make, whatever the band or the job that meets it
    "an overlap late": ([(3000, 3000, 4000, 4000, 7)], "covered by more than one polygon, first at (row 25,"),
    "two overlaps": ([(3000, 3000, 4000, 4000, 7), (5000, H - 5000, 6000, H - 4000, 7)],
                     "covered by more than one polygon, first at (row 4,"),
    "an unlisted layer": ([(0, 1000, 1000, 2000, 1500)], "polygon on layer 1500/0"),
    "a vertex off the grid": ([(1000, 500, 2000, 1000, 3)], "is not on the 1000 x 1000 nm pixel grid"),
    "outside the layout": ([(41000, 0, 42000, 1000, 3)], "polygons reach outside the layout's 41 x 29 px"),
}


@pytest.mark.parametrize("fmt", ["gds", "oasis"])
@pytest.mark.parametrize("case", DAMAGE)
def test_damaged_files_get_the_same_verdict_for_any_jobs(tmp_path, threads, fmt, case):
    extra, expect = DAMAGE[case]
    path = _gdstk_file(tmp_path, fmt, extra)
    one = _read(path, fmt, 1)
    assert one[0] and expect in one[0][0], one[0]
    for jobs in (2, 3):
        assert _read(path, fmt, jobs) == one


def test_flipped_bytes_of_an_oasis_get_the_same_verdict_for_any_jobs(tmp_path, threads):
    data = _write(tmp_path, "oasis", compress=False).read_bytes()
    rng = random.Random(SEED)
    bad_path = tmp_path / "x.oas"
    refused = 0
    for _ in range(30):
        bad = bytearray(data)
        bad[rng.randrange(len(data) - 4)] ^= rng.randrange(1, 256)
        bad_path.write_bytes(bad[:-4] + zlib.crc32(bad[:-4]).to_bytes(4, "little"))
        one = _read(bad_path, "oasis", 1)
        assert _read(bad_path, "oasis", 3) == one
        refused += bool(one[0])
    assert refused > 15


def test_export_and_verify_read_back_with_the_jobs_asked(tmp_path, threads):
    src = source(GRAY, LEVELS)
    manifest = export_package(src, tmp_path / "pkg", ExportOptions(formats=("oasis", "gds"), tile_mm=0.008,
                                                                   jobs=3))
    assert manifest["verification"]["ok"] and len(threads) > 1
    verdicts = set()
    for jobs in (1, 4):
        threads.clear()
        report = verify_package(tmp_path / "pkg", src, jobs=jobs)
        assert report.ok and (len(threads) > 1) == (jobs > 1)
        verdicts.add(report.verdict)
    assert len(verdicts) == 1


def test_the_cli_takes_jobs_and_refuses_a_negative_number(tmp_path):
    export_package(source(GRAY, LEVELS), tmp_path / "pkg", ExportOptions(formats=("oasis",)))
    res = CliRunner().invoke(app, ["handoff", "verify", str(tmp_path / "pkg"), "--jobs", "2", "--store",
                                   str(tmp_path / "nowhere")])
    assert res.exit_code == 0 and "OK" in res.output, res.output
    res = CliRunner().invoke(app, ["handoff", "verify", str(tmp_path / "pkg"), "--jobs", "-1"])
    assert res.exit_code == 2 and "--jobs" in res.output
