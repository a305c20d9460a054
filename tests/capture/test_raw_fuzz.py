"""Seeded fuzz of RAW ingest over the real Blackmagic DNG: one-byte changes, each refused in one line,
stored identically, or changing only a named free field (or, where it must, a declared data value)."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest

from labflow.capture.raw import RawFrame, frame_metadata, read_raw
from labflow.errors import InputError

FREE_FIELDS = {"camera", "as_shot_wb", "white_balance_source", "color_matrix", "rgb_xyz_matrix", "exposure",
               "black_level", "white_level"}
"""Values the DNG declares once with nothing to check them against (a change is stored as changed)."""
PIXELS_AT = 10240  # the first tile's offset: bytes before it are the header, IFD and tag values


@pytest.fixture(scope="module")
def blackmagic(shared_data) -> Path:
    return shared_data / "raw" / "Blackmagic.dng"


@pytest.fixture(scope="module")
def base(blackmagic) -> RawFrame:
    return read_raw(blackmagic)


def _table(path: Path) -> np.ndarray:
    import tifffile

    with tifffile.TiffFile(path) as t:
        return np.asarray(t.pages[0].tags["LinearizationTable"].value, np.int64)


def _changed_fields(frame: RawFrame, base: RawFrame) -> set[str]:
    a, b = frame_metadata(frame), frame_metadata(base)
    return {k for k in a if k != "source" and a[k] != b[k]}


def _read(path: Path) -> RawFrame | None:
    try:
        return read_raw(path)
    except InputError as e:
        assert "\n" not in str(e) and path.name in str(e)
        return None


@pytest.mark.slow
def test_header_and_ifd_byte_flips(blackmagic, base, tmp_path):
    """80 seeded flips in bytes 0-10240 (header, IFD, tag values): refused, the same mosaic with at most
    free fields changed, or a LinearizationTable still non-decreasing whose changed entries explain
    every changed sample exactly (entry k maps the samples coded k; the DNG has no checksum for it)."""
    data = blackmagic.read_bytes()
    old_table = _table(blackmagic)
    rng = random.Random(22)
    counts = {"refused": 0, "same": 0, "free": 0, "table": 0}
    for i in range(80):
        at, x = rng.randrange(0, PIXELS_AT), rng.randrange(1, 256)
        blob = bytearray(data)
        blob[at] ^= x
        path = tmp_path / f"flip{i}.dng"
        path.write_bytes(bytes(blob))
        frame = _read(path)
        if frame is None:
            counts["refused"] += 1
        elif np.array_equal(frame.mosaic, base.mosaic):
            fields = _changed_fields(frame, base)
            assert fields <= FREE_FIELDS, (at, x, fields)
            counts["free" if fields else "same"] += 1
        else:
            new_table = _table(path)
            assert np.all(np.diff(new_table) >= 0) and not _changed_fields(frame, base), (at, x)
            expected = base.mosaic.copy()
            for k in np.nonzero(new_table != old_table)[0]:
                expected[base.mosaic == old_table[k]] = new_table[k]
            assert np.array_equal(frame.mosaic, expected), (at, x)
            counts["table"] += 1
        path.unlink()
    assert counts["refused"] >= 40, counts


def test_pixel_data_byte_flips_keep_the_structure(blackmagic, base, tmp_path):
    """6 seeded flips in the compressed tiles: refused, or a frame of the same size, pattern and levels.

    The lossless-JPEG data of this DNG carries no checksum (no RawImageDigest tag), so a changed sample
    value there cannot be told from a real one; what the file declares about the mosaic must hold."""
    data = blackmagic.read_bytes()
    rng = random.Random(23)
    for i in range(6):
        blob = bytearray(data)
        blob[rng.randrange(PIXELS_AT, len(data))] ^= rng.randrange(1, 256)
        path = tmp_path / f"pix{i}.dng"
        path.write_bytes(bytes(blob))
        frame = _read(path)
        if frame is not None:
            assert frame.mosaic.shape == base.mosaic.shape and not _changed_fields(frame, base)
        path.unlink()


@pytest.mark.slow
def test_structural_bytes_of_the_real_dng(blackmagic, base, tmp_path):
    """Half of the bytes (seeded) of the entries of the tags that lay out the mosaic (size, bits,
    compression, tiles, CFA, levels, linearisation) and of the tile tables' values, each XORed with a
    seeded random value: refused in one line, or the same mosaic with at most a free field changed."""
    import tifffile

    from labflow.capture.raw_structure import TYPE_SIZES

    layout = (254, 256, 257, 258, 259, 262, 277, 284, 322, 323, 324, 325, 33421, 33422, 50706, 50712,
              50713, 50714, 50717)
    with tifffile.TiffFile(blackmagic) as t:
        tags = {tg.code: tg for tg in t.pages[0].tags}
    spots = {at for code in layout for at in range(tags[code].offset, tags[code].offset + 12)}
    for code in (324, 325):
        tag = tags[code]
        spots |= set(range(tag.valueoffset, tag.valueoffset + TYPE_SIZES[int(tag.dtype)] * tag.count))
    data = blackmagic.read_bytes()
    rng = random.Random(24)
    refused = 0
    spots = set(rng.sample(sorted(spots), len(spots) // 2))
    for at in sorted(spots):
        blob = bytearray(data)
        blob[at] ^= rng.randrange(1, 256)
        path = tmp_path / "structural.dng"
        path.write_bytes(bytes(blob))
        frame = _read(path)
        if frame is None:
            refused += 1
            continue
        assert np.array_equal(frame.mosaic, base.mosaic), at
        assert _changed_fields(frame, base) <= FREE_FIELDS, at
    assert refused > len(spots) // 2
