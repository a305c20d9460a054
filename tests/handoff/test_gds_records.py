"""The GDSII record grammar check: what gdstk would skip without a word is refused, naming the byte."""

from __future__ import annotations

import struct

import gdstk
import numpy as np
import pytest

from labflow.errors import InputError
from labflow.handoff.import_vector import rasterise_vector_file
from labflow.io.gds_records import check_records


def _gds(tmp_path, n: int = 3) -> bytes:
    """A GDS of ``n`` squares, an L-shape, a path, a label and an array of a cell, as gdstk writes it."""
    lib = gdstk.Library(unit=1e-6, precision=1e-9)
    unit = lib.new_cell("UNIT")
    unit.add(gdstk.rectangle((0, 0), (1, 1), layer=2))
    top = lib.new_cell("TOP")
    top.add(*[gdstk.rectangle((2 * i, 0), (2 * i + 1, 1), layer=1) for i in range(n)])
    top.add(gdstk.Polygon([(0, 3), (2, 3), (2, 4), (1, 4), (1, 5), (0, 5)], layer=3))
    top.add(gdstk.FlexPath([(0, 8), (4, 8)], 1, layer=4), gdstk.Label("x", (0, 9)))
    top.add(gdstk.Reference(unit, (0, 10), columns=2, rows=2, spacing=(2, 2)))
    lib.write_gds(str(tmp_path / "ok.gds"))
    return (tmp_path / "ok.gds").read_bytes()


def _spans(data: bytes) -> list[tuple[int, int]]:
    """(offset, record type) of each record."""
    out, i = [], 0
    while i + 4 <= len(data):
        n, t = struct.unpack(">HB", data[i:i + 3])
        if n < 4:
            break
        out.append((i, t))
        i += n
    return out


def _write(tmp_path, data: bytes | bytearray, name: str = "bad.gds"):
    (tmp_path / name).write_bytes(bytes(data))
    return tmp_path / name


def test_files_gdstk_writes_pass(tmp_path):
    check_records(_write(tmp_path, _gds(tmp_path), "a.gds"))
    check_records(_write(tmp_path, _gds(tmp_path, 5000), "b.gds"))  # a run of squares, checked in blocks
    check_records(_write(tmp_path, _gds(tmp_path) + bytes(100), "padded.gds"))


def test_a_boundary_read_as_an_endel_is_refused_instead_of_dropping_the_polygon(tmp_path):
    data = bytearray(_gds(tmp_path))
    second = [i for i, t in _spans(data) if t == 0x08][1]
    data[second + 2] = 0x11  # BOUNDARY -> ENDEL: gdstk reads on and the square is gone
    path = _write(tmp_path, data)
    assert len(gdstk.read_gds(str(path))["TOP"].polygons) == 4  # of 5: what the check is for
    with pytest.raises(InputError, match=rf"bad.gds: byte {second}: record ENDEL is out of place; the format "
                                         r"allows BOUNDARY, PATH, SREF, AREF, TEXT, NODE, BOX"):
        rasterise_vector_file(path, 1e-6, 1024, (), False)


@pytest.mark.parametrize("n", [3, 5000])
def test_damage_in_a_run_of_squares_is_found_at_its_byte(tmp_path, n):
    data = bytearray(_gds(tmp_path, n))
    boundaries = [i for i, t in _spans(data) if t == 0x08]
    k = boundaries[len(boundaries) // 2]
    for change, message in [((k + 6, 0x0E), r"record DATATYPE does not belong twice in a BOUNDARY element"),
                            ((k + 7, 0x03), r"record LAYER has data type 3 and 2 bytes; the format requires "
                                            r"type 2 and 2 bytes"),
                            ((k + 62, 0x0A), r"record SREF does not belong in a BOUNDARY element"),
                            ((k + 6, 0x99), r"record type 0x99 is not a GDSII record")]:
        bad = data.copy()
        bad[change[0]] = change[1]
        with pytest.raises(InputError, match=r"bad.gds: byte \d+: " + message):
            check_records(_write(tmp_path, bad))


def test_elements_without_their_records_or_points_are_refused(tmp_path):
    data = _gds(tmp_path)
    k = next(i for i, t in _spans(data) if t == 0x08)
    no_layer = data[:k + 4] + data[k + 10:]  # BOUNDARY, DATATYPE, XY, ENDEL
    with pytest.raises(InputError, match=r"a BOUNDARY element ends without LAYER"):
        check_records(_write(tmp_path, no_layer))
    xy = k + 16
    three = bytearray(data[:xy] + struct.pack(">HBB", 28, 0x10, 0x03) + data[xy + 4:xy + 28] + data[xy + 44:])
    with pytest.raises(InputError, match=r"record XY holds 3 points; a BOUNDARY has 4 to 8191"):
        check_records(_write(tmp_path, three))


def test_truncated_files_and_data_after_endlib_are_refused(tmp_path):
    data = _gds(tmp_path)
    with pytest.raises(InputError, match=r"runs past the end of the file; the file is truncated"):
        check_records(_write(tmp_path, data[:len(data) // 2 + 1]))
    end = next(i for i, t in _spans(data) if t == 0x04)
    with pytest.raises(InputError, match=r"without ENDLIB; the file is truncated"):
        check_records(_write(tmp_path, data[:end]))
    with pytest.raises(InputError, match=rf"byte {end + 4 + 10}: data after ENDLIB"):
        check_records(_write(tmp_path, data[:end + 4] + bytes(10) + b"\x01"))
    with pytest.raises(InputError, match=r"byte 0: record BGNLIB is out of place; the format allows HEADER"):
        check_records(_write(tmp_path, data[6:]))


def test_a_sound_file_imports_as_before(tmp_path):
    lib = gdstk.Library(unit=1e-6, precision=1e-9)
    top = lib.new_cell("TOP")
    top.add(*[gdstk.rectangle((2 * i, 0), (2 * i + 1, 1), layer=1) for i in range(3)])
    lib.write_gds(str(tmp_path / "ok.gds"))
    gray = rasterise_vector_file(tmp_path / "ok.gds", 1e-6, 1024, (), False)[0]
    assert np.array_equal(gray, [[1, 0, 1, 0, 1]])
