"""The bulk OASIS reader's fast path (labflow.io.oasis_bulk._Segment) against its record-by-record reader,
the definition it must agree with: long runs of RECTANGLE records with fields given on a few records
only, repetitions of the lattice types, bytes inside fields that look like a record's start, in plain
records and in a CBLOCK; then the same bytes cut short or flipped: both readers refuse, or both read
the very same rectangles."""

from __future__ import annotations

import random
import zlib

import pytest

from labflow.errors import InputError
from labflow.io import oasis_bulk
from labflow.io.oasis import RECTANGLE, sint, uint
from tests.handoff.test_oasis_bulk import _file, _rectangles, _signed

SEED = 2401
XYRELATIVE, CBLOCK = 16, 34


def _gdelta(rng: random.Random) -> bytes:
    """A g-delta in either form."""
    if rng.random() < 0.5:
        return uint(rng.randrange(1, 9) << 4 | rng.randrange(8) << 1)
    x, y = rng.randrange(-9, 10), rng.randrange(-9, 10)
    return uint(abs(x) << 2 | (x < 0) << 1 | 1) + sint(y)


def _repetition(rng: random.Random, given: bool) -> bytes:
    kind = rng.choice([1, 2, 3, 8, 9] + [0] * given)
    n = [uint(rng.randrange(3)) for _ in range(2)]
    steps = [uint(rng.choice([20, rng.randrange(1, 60)])) for _ in range(2)]
    return uint(kind) + {0: b"", 1: n[0] + n[1] + steps[0] + steps[1], 2: n[0] + steps[0], 3: n[0] + steps[0],
                         8: n[0] + n[1] + _gdelta(rng) + _gdelta(rng), 9: n[0] + _gdelta(rng)}[kind]


def _records(rng: random.Random, n: int) -> bytes:
    """``n`` RECTANGLE records: every field given on the first, then the layer, datatype and size on a
    few, the position on most; widths, heights and steps of 20 and x steps of 10 put 0x14 (the
    RECTANGLE byte) inside fields."""
    out = []
    repeated = False
    for i in range(n):
        info = 0x40 | 0x20 | 0x02 | 0x01 if i == 0 else 0
        if i:
            info |= (0x01 if rng.random() < 0.05 else 0) | (0x02 if rng.random() < 0.03 else 0)
            info |= 0x80 if rng.random() < 0.04 else (0x20 if rng.random() < 0.08 else 0)
            info |= 0x40 if rng.random() < 0.08 else 0
        info |= (0x10 if i == 0 or rng.random() < 0.9 else 0) | (0x08 if i == 0 or rng.random() < 0.7 else 0)
        info |= 0x04 if rng.random() < 0.1 else 0
        fields = [uint(rng.randrange(4))] * bool(info & 0x01) + [uint(rng.randrange(2))] * bool(info & 0x02)
        fields += [uint(rng.choice([20, rng.randrange(1, 40)]))] * bool(info & 0x40)
        fields += [uint(rng.choice([20, rng.randrange(1, 40)]))] * bool(info & 0x20)
        fields += [sint(rng.choice([10, rng.randrange(-60, 61)]))] * bool(info & 0x10)
        fields += [sint(rng.randrange(-60, 61))] * bool(info & 0x08)
        if info & 0x04:
            fields.append(_repetition(rng, repeated))
            repeated = True
        out.append(bytes([RECTANGLE, info]) + b"".join(fields))
    return b"".join(out)


def _cblock(raw: bytes) -> bytes:
    z = zlib.compressobj(6, zlib.DEFLATED, -15)
    packed = z.compress(raw) + z.flush()
    return bytes([CBLOCK]) + uint(0) + uint(len(raw)) + uint(len(packed)) + packed


def _both(tmp_path, data: bytes, monkeypatch) -> tuple:
    """What the fast path and the record-by-record reader read from ``data``: rectangles, or the one-line
    refusal."""
    path = tmp_path / "f.oas"
    path.write_bytes(data)
    got = []
    for slow in (False, True):
        with monkeypatch.context() as m:
            if slow:
                m.setattr(oasis_bulk._Segment, "run", lambda self, p, modal, cap: (p, None))
            try:
                got.append(_rectangles(path))
            except InputError as e:
                assert "\n" not in str(e)
                got.append(None)
    return tuple(got)


def _files(rng: random.Random) -> list[bytes]:
    files = []
    for relative in (False, True):
        raw = bytes([XYRELATIVE]) * relative + _records(rng, 400)
        files += [_file(raw), _file(bytes([XYRELATIVE]) * relative + _cblock(raw[relative:]))]
    return files


def test_the_fast_path_reads_sparse_fields_repetitions_and_false_starts_as_the_definition(tmp_path,
                                                                                          monkeypatch):
    rng = random.Random(SEED)
    run = oasis_bulk._Segment.run
    for data in _files(rng):
        decoded = []

        def counted(self, p, modal, cap, decoded=decoded):
            q, batch = run(self, p, modal, cap)
            decoded.append(0 if batch is None else batch.x.size)
            return q, batch

        with monkeypatch.context() as m:
            m.setattr(oasis_bulk._Segment, "run", counted)
            (tmp_path / "c.oas").write_bytes(data)
            _rectangles(tmp_path / "c.oas")
        assert sum(decoded) >= 2 * 380  # the scan and the read: nearly every record by the fast path
        fast, slow = _both(tmp_path, data, monkeypatch)
        assert slow is not None and fast == slow and len(fast) > 400


@pytest.mark.parametrize("segment", [97, 1 << 22])  # records split across plain segments, and not
def test_cut_or_flipped_records_are_refused_by_both_or_read_alike(tmp_path, monkeypatch, segment):
    monkeypatch.setattr(oasis_bulk, "SEGMENT", segment)
    rng = random.Random(SEED + segment)
    refused = read = 0
    for data in _files(rng):
        body = len(data) - oasis_bulk.END_BYTES
        for _ in range(40):
            bad = bytearray(data)
            at = rng.randrange(40, body)
            if rng.random() < 0.3:
                bad = bytearray(data[:at] + data[body:])  # records cut at ``at``, the END kept
            else:
                bad[at] ^= rng.choice([rng.randrange(1, 256), 1 << rng.randrange(7)])  # any, or one value bit
            fast, slow = _both(tmp_path, _signed(bytes(bad)), monkeypatch)
            assert fast == slow, at
            refused += fast is None
            read += fast is not None
    assert refused > 10 and read > 5


def _long(value: int, extra: int) -> bytes:
    """``value`` as an unsigned integer stretched by ``extra`` continuation bytes of zero bits (legal,
    if not the shortest)."""
    raw = bytearray(uint(value))
    raw[-1] |= 0x80
    return bytes(raw) + b"\x80" * (extra - 1) + b"\x00" if extra else uint(value)


@pytest.mark.parametrize("extra", [1, 4, 7, 8, 12])  # up to 8 bytes read, from 9 refused by both
def test_stretched_and_over_long_integers_are_read_or_refused_as_the_definition(tmp_path, monkeypatch, extra):
    rng = random.Random(SEED + extra)
    head = _records(rng, 60)
    odd = bytes([RECTANGLE, 0x40 | 0x10]) + _long(7, extra) + sint(5)  # a width, x stretched
    data = _file(head + odd + _records(rng, 60))
    fast, slow = _both(tmp_path, data, monkeypatch)
    assert fast == slow
    assert (fast is None) == (len(_long(7, extra)) > oasis_bulk.MAX_INT_BYTES)
