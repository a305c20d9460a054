"""The OASIS scan tallies each piece's rectangles, so that verify's per-piece check needs no second read
of a clean piece: the tally must give exactly what reading the piece again gives, on good files, on
damaged ones and on files with flipped bytes, and must decline wherever a check could fail."""

from __future__ import annotations

import random
import zlib
from pathlib import Path

import numpy as np
import pytest

from labflow.handoff import band_check
from labflow.handoff.band_check import _Layout, _Tally
from labflow.io import oasis_bulk
from tests.handoff.test_verify_jobs import DAMAGE, GRAY, SEED, _gdstk_file, _read, _write


@pytest.fixture()
def reads(monkeypatch):
    """How many times a piece of the file is read again after the scan."""
    seen = {"n": 0}
    read = oasis_bulk.Scanned.read

    def spy(self, piece, name):
        seen["n"] += 1
        return read(self, piece, name)

    monkeypatch.setattr(oasis_bulk.Scanned, "read", spy)
    return seen


def _untallied(monkeypatch) -> None:
    monkeypatch.setattr(_Tally, "placed", lambda self, lay, dx, dy: None)


def test_a_clean_file_is_checked_from_the_tallies_and_painted_with_one_read_per_band(tmp_path, reads,
                                                                                      monkeypatch):
    path = _write(tmp_path, "oasis")
    fast = _read(path, "oasis", 1)
    fast_reads = reads["n"]
    reads["n"] = 0
    _untallied(monkeypatch)
    slow = _read(path, "oasis", 1)
    assert fast == slow and not fast[0]
    assert fast_reads > 0 and reads["n"] == 2 * fast_reads  # the check pass read each piece once more


@pytest.mark.parametrize("case", DAMAGE)
def test_damaged_files_get_the_verdict_of_reading_every_piece_again(tmp_path, monkeypatch, case):
    path = _gdstk_file(tmp_path, "oasis", DAMAGE[case][0])
    fast = _read(path, "oasis", 2)
    _untallied(monkeypatch)
    assert _read(path, "oasis", 2) == fast


def test_flipped_bytes_get_the_verdict_of_reading_every_piece_again(tmp_path, monkeypatch):
    data = _write(tmp_path, "oasis", compress=False).read_bytes()
    rng = random.Random(SEED + 1)
    bad_path = tmp_path / "x.oas"
    for _ in range(30):
        bad = bytearray(data)
        bad[rng.randrange(len(data) - 4)] ^= rng.randrange(1, 256)
        bad_path.write_bytes(bad[:-4] + zlib.crc32(bad[:-4]).to_bytes(4, "little"))
        fast = _read(bad_path, "oasis", 1)
        with monkeypatch.context() as m:
            _untallied(m)
            assert _read(bad_path, "oasis", 1) == fast


LAY = _Layout(h=4, w=5, py=1000, px=1000, lut=np.array([1 * 65536, 2 * 65536], np.int64),
              grays=np.array([1, 2], np.int64), levels=3)


def _rects(*rows: tuple[int, int, int, int, int]) -> tuple[np.ndarray, ...]:
    a = np.array(rows, np.int64)
    return a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], np.zeros(len(rows), np.int64)


def test_a_tally_passes_only_a_piece_every_check_passes():
    t = _Tally()
    t.add(_rects((500, 0, 1500, 1000, 1), (1500, 1000, 3500, 2000, 2)), LAY)
    t.add(_rects((2500, 2000, 3500, 3000, 2)), LAY)
    got = t.placed(LAY, -500, 0)  # the corners sit 500 nm off the grid until placed
    assert got is not None and got.problem is None
    assert got.counts[0].tolist() == [0, 1, 2]
    assert got.lo.tolist() == [0, 0] and got.hi.tolist() == [3000, 3000]
    assert t.placed(LAY, 0, 0) is None  # off the grid as placed
    assert t.placed(LAY, 1500, 0) is not None  # at the layout's right edge
    assert t.placed(LAY, 2500, 0) is None  # past it
    assert t.placed(LAY, -1500, 0) is None  # past its left edge
    for bad in [(0, 0, 1000, 1000, 3),  # a layer the level table does not list
                (0, 0, 0, 1000, 1),  # no area
                (0, 0, 1500, 1000, 1)]:  # corners at two offsets from the grid
        t2 = _Tally()
        t2.add(_rects((0, 0, 1000, 1000, 1)), LAY)
        t2.add(_rects(bad), LAY)
        assert not t2.clean and t2.placed(LAY, 0, 0) is None


def test_the_scan_tallies_what_a_read_yields(tmp_path):
    path = _write(tmp_path, "oasis")
    seen: dict[tuple[int, object], list[np.ndarray]] = {}
    sc = oasis_bulk.scan(path, GRAY.size, lambda piece, key, rects: seen.setdefault((piece, key), []).append(
        np.stack(rects)))
    read = {(p[0], sc.keys[name]): [np.stack(r) for r in sc.read(p, name)]
            for name, cell in sc.cells.items() for p in cell.pieces}
    assert seen.keys() == read.keys() and seen
    for k in seen:
        assert np.array_equal(np.concatenate(seen[k], 1), np.concatenate(read[k], 1))


def test_the_band_check_module_keeps_no_tally_for_a_gds(tmp_path):
    path = Path(_write(tmp_path, "gds"))
    rd = band_check._gds_reader(path, GRAY.size)
    assert all(rd.tallied(p, rd.top) is None for p in rd.pieces(rd.top))


def _scanned(path: Path, jobs: int) -> object:
    """What the scan makes of ``path`` with ``jobs``: its refusal, or its cells, pieces and tallies."""
    seen: list[tuple[int, object, bytes]] = []
    try:
        sc = oasis_bulk.scan(path, GRAY.size, lambda p, k, r: seen.append((p, k, np.stack(r).tobytes())),
                             jobs)
    except oasis_bulk.InputError as e:
        return str(e)
    return ({n: (c.pieces, c.rectangles, c.refs) for n, c in sc.cells.items()},
            [(p.offset, p.size, p.inflated) for p in sc.pieces], seen)


def test_reading_the_next_cblock_ahead_changes_nothing_the_scan_finds(tmp_path, monkeypatch):
    monkeypatch.setattr(oasis_bulk, "SEGMENT", 1 << 12)  # CBLOCKs read ahead are at most a segment
    path = _write(tmp_path, "oasis", compress=True)
    data = path.read_bytes()
    assert data.count(bytes([oasis_bulk.CBLOCK])) > 1
    good = _scanned(path, 1)
    assert not isinstance(good, str) and _scanned(path, 2) == good
    rng = random.Random(SEED + 2)
    bad_path = tmp_path / "x.oas"
    refused = 0
    for _ in range(40):
        bad = bytearray(data)
        bad[rng.randrange(len(data) - 4)] ^= rng.randrange(1, 256)
        bad_path.write_bytes(bad[:-4] + zlib.crc32(bad[:-4]).to_bytes(4, "little"))
        one = _scanned(bad_path, 1)
        assert _scanned(bad_path, 2) == one
        refused += isinstance(one, str)
    assert refused > 10
