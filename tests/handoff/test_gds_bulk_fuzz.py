"""Seeded fuzz of the GDS bulk reader (labflow.io.gds_bulk through labflow.handoff.band_check): a tiled
export truncated at many offsets and with single bytes flipped is refused in one line, or handed to the
general reader, or read exactly as a plain record-by-record reader of the test's own reads it."""

from __future__ import annotations

import random
import struct

import numpy as np
import pytest

from labflow.handoff import band_check
from labflow.handoff.band_check import vector_bands
from labflow.handoff.package import ExportOptions, _write_vector
from labflow.io.gds_bulk import NotBulk
from tests.handoff.conftest import LAYOUTS, source

SEED = 2425
GRAY, LEVELS = LAYOUTS["odd-1024-levels"]  # 29 x 41 px, nearly a rectangle per pixel
H, W = GRAY.shape
TABLE = {(g, 0): g for g in range(1, LEVELS)}
MANIFEST = {"size_px": [H, W], "pitch_m": [1e-6, 1e-6], "bbox_m": None, "written_levels": "gray 0"}


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("fuzz") / "l.gds"
    # 8 px tiles: 24 cells of runs of rectangles, and their references
    _write_vector({"gds": path}, source(GRAY, LEVELS), ExportOptions(tile_mm=0.008), "l", np.arange(LEVELS),
                  np.zeros(LEVELS, np.int64))
    return path.read_bytes()


def _records(data: bytes) -> list[tuple[int, int, int, bytes]] | None:
    """(type, data type, length, payload) of each record up to ENDLIB; ``None`` where one is cut short."""
    out, i = [], 0
    while i + 4 <= len(data):
        n, rtype, dtype = struct.unpack_from(">HBB", data, i)
        if n < 4 or i + n > len(data):
            return None
        out.append((rtype, dtype, n, data[i + 4:i + n]))
        i += n
        if rtype == 0x04:
            return out if not data[i:].strip(b"\0") else None
    return None


def _real8(raw: bytes) -> float:
    """GDSII's 8-byte real: sign, excess-64 exponent of 16, 56-bit fraction."""
    value = int.from_bytes(raw[1:], "big") * 16.0 ** ((raw[0] & 0x7F) - 64 - 14)
    return -value if raw[0] & 0x80 else value


def _oracle(data: bytes, original: bytes) -> tuple[str, np.ndarray | None]:
    """What the file holds, read record by record: ``("structure", None)`` where its records are not
    those of ``original`` (their types and lengths), ``("problem", None)`` where its rectangles break a
    rule, else ``("pixels", gray)``."""
    recs, base = _records(data), _records(original)
    if recs is None or base is None or [r[:3] for r in recs] != [r[:3] for r in base]:
        return "structure", None
    units = next(r[3] for r in recs if r[0] == 0x03)
    user, db = _real8(units[:8]), _real8(units[8:])
    if not (abs(db / user * 1e6 - 1) < 1e-9 and abs(db * 1e9 - 1) < 1e-9):  # 1 µm user unit, 1 nm database
        return "problem", None
    cells: dict[str, list] = {}
    refs: list = []
    for rtype, _, _, payload in recs:
        if rtype == 0x06:
            cell = cells.setdefault(payload.rstrip(b"\0").decode("latin-1"), [])
        elif rtype == 0x0D:
            layer = struct.unpack(">h", payload)[0]
        elif rtype == 0x0E:
            datatype = struct.unpack(">h", payload)[0]
        elif rtype == 0x12:
            sname = payload.rstrip(b"\0").decode("latin-1")
        elif rtype == 0x10 and len(payload) == 8:
            refs.append((sname, *struct.unpack(">2i", payload)))
        elif rtype == 0x10:
            cell.append((layer, datatype, np.array(struct.unpack(">10i", payload)).reshape(5, 2)))
    if len(cells) != sum(r[0] == 0x06 for r in recs) or any(n not in cells for n, *_ in refs):
        return "problem", None  # a cell renamed: defined twice, or a reference to none
    gray, count = np.zeros((H, W), np.int64), np.zeros((H, W), np.int64)
    for name, dx, dy in refs:
        for layer, datatype, pts in cells[name]:
            (x0, y0), (x1, y1) = pts.min(0) + (dx, dy), pts.max(0) + (dx, dy)
            rect = {(x0, y0), (x1, y0), (x1, y1), (x0, y1)}
            if ((pts[4] != pts[0]).any() or {tuple(p + (dx, dy)) for p in pts[:4]} != rect or len(rect) != 4
                    or (layer, datatype) not in TABLE or any(v % 1000 for v in (x0, y0, x1, y1))
                    or x0 < 0 or y0 < 0 or x1 > W * 1000 or y1 > H * 1000):
                return "problem", None
            rows, cols = slice(H - y1 // 1000, H - y0 // 1000), slice(x0 // 1000, x1 // 1000)
            gray[rows, cols] += TABLE[(layer, datatype)]
            count[rows, cols] += 1
    return ("problem", None) if (count > 1).any() else ("pixels", gray)


def _bulk(path) -> tuple[str, object]:
    """What the bulk reader makes of the file: ``("declined", reason)`` (for the general reader),
    ``("problem", first)`` or ``("pixels", gray)``."""
    problems: list[str] = []
    try:
        bands = [band for _, band in vector_bands(path, "gds", MANIFEST, TABLE, problems, {}, 2)]
    except NotBulk as e:
        return "declined", str(e)
    if problems:
        return "problem", problems[0]
    return "pixels", np.concatenate(bands) if bands else np.zeros((0, W))


def _check(path, data: bytes, original: bytes, case: str) -> str:
    path.write_bytes(data)
    got, detail = _bulk(path)
    want, pixels = _oracle(data, original)
    if got in ("declined", "problem"):
        assert isinstance(detail, str) and detail and "\n" not in detail, case
    if want == "structure":
        assert got in ("declined", "problem"), f"{case}: records changed but read as {got}"
    elif want == "problem":
        assert got in ("declined", "problem"), f"{case}: a broken rule read as {got}"
    else:
        assert got == "pixels", f"{case}: sound rectangles, but {got}: {detail}"
        assert np.array_equal(detail, pixels), f"{case}: read otherwise than the file says"
    return got if want != "pixels" else "exact"


def test_the_export_itself_reads_exactly(tmp_path, written):
    assert _check(tmp_path / "x.gds", written, written, "as written") == "exact"
    assert np.array_equal(_bulk(tmp_path / "x.gds")[1], GRAY)


def test_every_truncation_is_refused_in_one_line(tmp_path, written):
    rng = random.Random(SEED)
    cuts = sorted({*rng.sample(range(1, len(written)), 80), *range(len(written) - 8, len(written))})
    for at in cuts:
        assert _check(tmp_path / "x.gds", written[:at], written, f"cut at {at}") != "exact"


@pytest.mark.parametrize("small_bands", [False, True])
def test_flipped_bytes_are_refused_in_one_line_or_read_exactly(tmp_path, written, monkeypatch, small_bands):
    if small_bands:  # the same verdicts where each band is a few rows, painted by two threads
        monkeypatch.setattr(band_check, "BAND_PIXELS", W * 3)
    rng = random.Random(SEED + small_bands)
    outcomes = []
    for _ in range(150):
        at, xor = rng.randrange(len(written)), rng.randrange(1, 256)
        data = bytearray(written)
        data[at] ^= xor
        outcomes.append(_check(tmp_path / "x.gds", bytes(data), written, f"byte {at} ^ {xor}"))
    assert outcomes.count("exact") >= 1 and outcomes.count("problem") + outcomes.count("declined") >= 120


def test_a_changed_layer_reads_exactly_as_its_new_gray(tmp_path, written):
    """A rectangle's layer byte changed: another gray at its pixels, read as such (or an unlisted layer)."""
    rng = random.Random(SEED + 2)
    layers = [i + 5 for i in range(len(written) - 6) if written[i:i + 4] == bytes.fromhex("00060d02")]
    outcomes = []
    for at in rng.sample(layers, 40):
        data = bytearray(written)
        data[at] ^= rng.randrange(1, 256)
        outcomes.append(_check(tmp_path / "x.gds", bytes(data), written, f"layer byte {at}"))
    assert outcomes.count("exact") >= 30


@pytest.mark.parametrize(("user_m", "db_m"), [(1e-6, 1e-8), (1e-6, 1e-9 / 16), (1e-5, 1e-9)])
def test_other_units_are_refused_however_small_they_are(tmp_path, written, user_m, db_m):
    from labflow.io.gds import real8

    at = written.index(bytes.fromhex("00140305")) + 4  # the UNITS record's payload
    data = written[:at] + real8(db_m / user_m) + real8(db_m) + written[at + 16:]
    assert _check(tmp_path / "x.gds", data, written, f"units {user_m} / {db_m}") == "problem"
    assert "units are" in _bulk(tmp_path / "x.gds")[1]


def test_the_general_reader_refuses_a_10_nm_database_unit_too(tmp_path):
    import gdstk

    from labflow.handoff.vector_check import check_vector

    lib = gdstk.Library(unit=1e-6, precision=1e-8)  # an L: not rectangles, so read by gdstk
    lib.new_cell("TOP").add(gdstk.Polygon([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)], layer=1))
    lib.write_gds(str(tmp_path / "l.gds"))
    reply = check_vector({"path": str(tmp_path / "l.gds"), "format": "gds", "size_px": [2, 2],
                          "pitch_m": [1e-6, 1e-6], "table": [[1, 0, 1]], "bbox_m": None,
                          "written_levels": "gray 0", "out": str(tmp_path / "g.npy")})
    assert any("units are 1e-06 m user / 1e-08 m database" in p for p in reply["problems"]), reply
