"""An OASIS file whose database unit is not 1 nm is refused by both readers, however close it is.

A 10 nm or 1/16 nm grid differs from 1 nm by less than ``numpy.isclose``'s default absolute
tolerance (1e-8), so an absolute comparison let them pass as 1 nm: the check is relative (1e-9).
"""

from __future__ import annotations

import gdstk
import pytest

from labflow.handoff.band_check import vector_bands
from labflow.handoff.vector_check import check_vector

MANIFEST = {"size_px": [2, 2], "pitch_m": [1e-6, 1e-6], "bbox_m": None, "written_levels": "gray 0"}


def _oasis(path, precision_m: float, shape: list) -> str:
    lib = gdstk.Library(unit=1e-6, precision=precision_m)
    lib.new_cell("TOP").add(gdstk.Polygon(shape, layer=1))
    lib.write_oas(str(path), validation="crc32")
    return str(path)


@pytest.mark.parametrize("precision_m", [1e-8, 1e-9 / 16])
def test_the_bulk_reader_refuses_another_database_unit(tmp_path, precision_m):
    path = _oasis(tmp_path / "r.oas", precision_m, [(0, 0), (2, 0), (2, 2), (0, 2)])
    problems: list[str] = []
    for _ in vector_bands(path, "oasis", MANIFEST, {(1, 0): 1}, problems, {}, 1):
        pass
    assert any(f"database unit is {precision_m:g} m, not 1 nm" in p for p in problems), problems


@pytest.mark.parametrize("precision_m", [1e-8, 1e-9 / 16])
def test_the_general_reader_refuses_another_database_unit(tmp_path, precision_m):
    path = _oasis(tmp_path / "l.oas", precision_m, [(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)])
    reply = check_vector({"path": path, "format": "oasis", "size_px": [2, 2], "pitch_m": [1e-6, 1e-6],
                          "table": [[1, 0, 1]], "bbox_m": None, "written_levels": "gray 0",
                          "out": str(tmp_path / "g.npy")})
    assert any(f"database unit is {precision_m:g} m, not 1 nm" in p for p in reply["problems"]), reply
