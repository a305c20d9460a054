"""Damaged GDS/OASIS layouts: refused in one line, never a crash of labflow, never half-stored.

gdstk aborts its process on some damaged GDS files (a double free, SIGABRT), so layouts are read in
a child process. GDSII has no checksum: a flipped coordinate byte can read as another valid layout,
which the fuzz test accepts (the layout record keeps the file's sha256). An OASIS file written with
a CRC32 validation signature is refused on any flipped byte, or read identically.
"""

from __future__ import annotations

import random
import sys

import klayout.db as kdb
import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.errors import InputError
from labflow.handoff import import_vector
from labflow.handoff.import_vector import rasterise_vector_file
from labflow.store import Store

SHAPES = [(3, 0, [(-4, -2), (0, -2), (0, -1), (-3, -1), (-3, 2), (-4, 2)]),
          (5, 0, [(1, 0), (3, 0), (3, 2), (1, 2)])]


def _klayout_gds(path):
    ly = kdb.Layout()
    ly.dbu = 0.001
    top = ly.create_cell("CHIP")
    sub = ly.create_cell("BOX")
    sub.shapes(ly.layer(7, 0)).insert(kdb.DBox(0, 0, 1, 1))
    for layer, datatype, pts in SHAPES:
        top.shapes(ly.layer(layer, datatype)).insert(kdb.DPolygon([kdb.DPoint(x, y) for x, y in pts]))
    top.insert(kdb.DCellInstArray(sub.cell_index(), kdb.DTrans(kdb.DVector(-2, 0))))
    ly.write(str(path))
    return path


def _flips(path, n, seed):
    """``n`` copies of the file, each with one bit flipped at a random byte."""
    data = path.read_bytes()
    rng = random.Random(seed)
    for i in range(n):
        b = bytearray(data)
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        out = path.with_name(f"flip{i}{path.suffix}")
        out.write_bytes(bytes(b))
        yield out


def _read(path):
    return rasterise_vector_file(path, 1e-6, 1024, (), False)[0]


def test_a_crash_of_the_reader_is_one_error_line(tmp_path, monkeypatch):
    path = _klayout_gds(tmp_path / "chip.gds")
    monkeypatch.setattr(import_vector, "READER", [sys.executable, "-c", "import os; os.abort()"])
    with pytest.raises(InputError, match=r"crashed gdstk \(signal SIGABRT\); the file is damaged"):
        _read(path)


@pytest.mark.slow
def test_flipped_bytes_of_a_gds_are_refused_or_read_never_a_crash(tmp_path):
    original = _read(_klayout_gds(tmp_path / "chip.gds"))
    assert original.shape == (4, 7)  # the shapes and the placed BOX
    refused = 0
    for path in _flips(tmp_path / "chip.gds", 20, seed=1):
        try:
            _read(path)
        except InputError as e:
            assert "\n" not in str(e) and str(path) in str(e)
            refused += 1
    assert refused > 0  # record headers and lengths are checked; a flip there must be caught


@pytest.mark.slow
def test_a_crc32_oasis_with_any_flipped_byte_is_refused_or_read_identically(tmp_path):
    import gdstk

    lib = gdstk.read_gds(str(_klayout_gds(tmp_path / "chip.gds")))
    lib.write_oas(str(tmp_path / "chip.oas"), validation="crc32")
    original = _read(tmp_path / "chip.oas")
    for path in _flips(tmp_path / "chip.oas", 20, seed=2):
        try:
            got = _read(path)
        except InputError as e:
            assert "\n" not in str(e)
            continue
        assert np.array_equal(got, original), f"{path} read as another layout"


def test_a_damaged_layout_from_the_cli_is_exit_2_and_stores_nothing(tmp_path):
    import gdstk

    lib = gdstk.read_gds(str(_klayout_gds(tmp_path / "chip.gds")))
    lib.write_oas(str(tmp_path / "chip.oas"), validation="crc32")
    data = bytearray((tmp_path / "chip.oas").read_bytes())
    data[len(data) // 2] ^= 0x10
    (tmp_path / "bad.oas").write_bytes(bytes(data))
    store = Store.create(tmp_path / "labstore")
    out = CliRunner().invoke(app, ["layout", "import", str(tmp_path / "bad.oas"), "--pitch", "1um",
                                   "--store", str(store.root)])
    assert out.exit_code == 2, out.output
    assert "validation signature" in out.output and len(out.output.strip().splitlines()) == 1
    assert store.catalog.query("1=1", ()) == []
