"""The band-by-band PNG and TIFF writers (labflow.io.bitmap): valid files, whatever encodes the bands."""

from __future__ import annotations

import struct
import zlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import tifffile
from PIL import Image

from labflow.errors import InputError
from labflow.io.bitmap import adler32_join, png_band, write_png, write_tiff

RNG = np.random.default_rng(7)
GRAY = RNG.integers(0, 1024, (61, 47)).astype(np.uint16)
GRAY[:30] //= 64  # a smooth part that deflates well and a noisy one


def chunks(path) -> list[tuple[bytes, bytes]]:
    """(type, data) of every chunk, each CRC checked: an independent reading of the PNG's framing."""
    raw = path.read_bytes()
    assert raw[:8] == b"\x89PNG\r\n\x1a\n"
    out, at = [], 8
    while at < len(raw):
        n, = struct.unpack_from(">I", raw, at)
        kind, data = raw[at + 4:at + 8], raw[at + 8:at + 8 + n]
        assert struct.unpack_from(">I", raw, at + 8 + n)[0] == zlib.crc32(kind + data), kind
        out.append((kind, data))
        at += 12 + n
    assert at == len(raw) and out[-1] == (b"IEND", b"")
    return out


def pooled(fn, calls):
    """Three threads, results in the order of the calls, submitted all at once."""
    with ThreadPoolExecutor(3) as pool:
        return [f.result() for f in [pool.submit(fn, *args) for args in calls]]


@pytest.mark.parametrize("split", [[61], [1] * 61, [20, 0, 7, 34]])
def test_adler32_joined_from_parts_is_that_of_the_whole(split):
    data = RNG.integers(0, 256, 200_000, np.uint8).tobytes()  # past 65521 bytes: both sums wrap
    edges = np.cumsum([0, *[s * 3000 for s in split]]).clip(0, len(data))
    parts = [data[a:b] for a, b in zip(edges[:-1], edges[1:])] + [data[edges[-1]:]]
    adler = 1
    for part in parts:
        adler = adler32_join(adler, zlib.adler32(part), len(part))
    assert adler == zlib.adler32(data)
    assert adler32_join(zlib.adler32(b"\xff" * 70000), zlib.adler32(b""), 0) == zlib.adler32(b"\xff" * 70000)


@pytest.mark.parametrize("bits", [16, 8])
def test_png_bands_make_one_zlib_stream_of_the_filtered_rows(tmp_path, bits):
    gray = GRAY if bits == 16 else (GRAY % 256).astype(np.uint8)
    path = tmp_path / "g.png"
    write_png(path, gray.shape, [gray[:25], gray[25:26], gray[26:]], bits=bits)
    parts = chunks(path)
    assert [k for k, _ in parts] == [b"IHDR"] + [b"IDAT"] * 4 + [b"IEND"]  # one per band, one to end
    stream = b"".join(d for k, d in parts if k == b"IDAT")
    raw = np.frombuffer(zlib.decompress(stream), np.uint8)  # checks the Adler-32 too
    rows = raw.reshape(gray.shape[0], 1 + gray.shape[1] * bits // 8)
    assert not rows[:, 0].any()  # filter type 0 on every row
    samples = rows[:, 1:].copy().view(">u2" if bits == 16 else np.uint8)
    np.testing.assert_array_equal(samples, gray)
    np.testing.assert_array_equal(np.asarray(Image.open(path)), gray)


def test_png_and_tiff_are_the_same_bytes_encoded_by_a_pool(tmp_path):
    bands = [GRAY[i:i + 8] for i in range(0, 61, 8)]
    for name, pool in (("one", None), ("pool", pooled)):
        kw = {} if pool is None else {"in_order": pool}
        write_png(tmp_path / f"{name}.png", GRAY.shape, iter(bands), **kw)
        write_tiff(tmp_path / f"{name}.tif", GRAY.shape, iter(bands), 8, **kw)
    assert (tmp_path / "one.png").read_bytes() == (tmp_path / "pool.png").read_bytes()
    assert (tmp_path / "one.tif").read_bytes() == (tmp_path / "pool.tif").read_bytes()


def test_a_png_band_is_independent_of_the_others():
    alone = png_band(GRAY[30:], 16, 6)
    z = zlib.decompressobj(-zlib.MAX_WBITS)
    raw = z.decompress(alone.data)  # decodes without the bands before it
    assert len(raw) == alone.size == 31 * (1 + 2 * 47) and zlib.adler32(raw) == alone.adler
    assert not z.eof  # no final block: more bands may follow


def test_tiff_strips_are_the_bands_back_to_back(tmp_path):
    path = tmp_path / "g.tif"
    write_tiff(path, GRAY.shape, [GRAY[i:i + 16] for i in range(0, 61, 16)], 16, in_order=pooled)
    with tifffile.TiffFile(path) as tif:
        page = tif.pages[0]
        assert len(tif.pages) == 1 and page.compression == 1 and page.rowsperstrip == 16
        assert list(page.databytecounts) == [16 * 47 * 2] * 3 + [13 * 47 * 2]
        assert np.all(np.diff(page.dataoffsets) == page.databytecounts[:-1])
        np.testing.assert_array_equal(page.asarray(), GRAY)


@pytest.mark.parametrize("write", [write_png, lambda path, shape, bands: write_tiff(path, shape, bands, 8)])
def test_bands_that_do_not_fit_the_image_are_refused(tmp_path, write):
    with pytest.raises(InputError, match="band of shape \\(8, 46\\) does not match the image width 47"):
        write(tmp_path / "w", GRAY.shape, [GRAY[:8, :46]])
    with pytest.raises(InputError, match="bands hold 60 rows; the image has 61"):
        write(tmp_path / "h", GRAY.shape, [GRAY[:30], GRAY[30:60]])
