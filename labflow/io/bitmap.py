"""Gray-level bitmaps for writers that take images: 16-bit TIFF and PNG, 8-bit BMP, row band by band.

Every writer takes the image size and an iterable of row bands (top band first, each a 2-D array
of the full width), so memory stays one band whatever the layout's size. Pixel (0, 0) of each
file is the layout's top-left pixel. The PNG (zlib, filter 0) and BMP (seek-written, bottom-up as
the format stores it) encoders are written out here; TIFF goes through tifffile.

The TIFF and PNG writers encode each band on its own, a pure function of its pixels, through
``in_order(encode, calls)``: by default one band after another; given a pool that returns the
results in the order of the calls (:func:`labflow.handoff.ordered.in_order`), bands are encoded
on several cores while this thread writes them, and the file is the same bytes for any pool.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from labflow.errors import InputError

InOrder = Callable[[Callable[..., Any], Iterable[tuple[Any, ...]]], Iterable[Any]]
"""``in_order(fn, calls)``: ``fn(*args)`` for each ``args`` of ``calls``, yielded in that order."""

ADLER_BASE = 65521  # RFC 1950: the largest prime below 2**16
CLASSIC_TIFF_BYTES = 2**32 - 2**25  # pixel bytes above which a TIFF is BigTIFF (64-bit offsets), as
# tifffile decides for a whole array: a classic TIFF's 32-bit offsets end at 4 GiB, less room for tags


def one_by_one(fn: Callable[..., Any], calls: Iterable[tuple[Any, ...]]) -> Iterator[Any]:
    """The calls computed here, one after another (the default :data:`InOrder`)."""
    return (fn(*args) for args in calls)


def _bands(bands: Iterable[np.ndarray], shape: tuple[int, int]) -> Iterator[np.ndarray]:
    """The bands, each checked against the image width as it comes, their rows against its height."""
    rows = 0
    for band in bands:
        if band.ndim != 2 or band.shape[1] != shape[1]:
            raise InputError(f"bitmap band of shape {band.shape} does not match the image width {shape[1]}")
        rows += band.shape[0]
        yield band
    if rows != shape[0]:
        raise InputError(f"bitmap bands hold {rows} rows; the image has {shape[0]}")


def tiff_strip(band: np.ndarray) -> np.ndarray:
    """A band as the TIFF strip's samples: contiguous 16-bit unsigned, the file's (native) byte order."""
    return np.ascontiguousarray(band, dtype=np.uint16)


def write_tiff(path: Path, shape: tuple[int, int], bands: Iterable[np.ndarray], band_rows: int,
               in_order: InOrder = one_by_one) -> None:
    """16-bit grayscale TIFF (uncompressed strips of ``band_rows`` rows, min-is-black).

    Each band is encoded by :func:`tiff_strip` through ``in_order``; tifffile writes them in order,
    back to back, and the strips' offset and byte-count tables. A classic TIFF while its pixels
    take at most :data:`CLASSIC_TIFF_BYTES`, a BigTIFF above.
    """
    import tifffile

    strips = in_order(tiff_strip, ((b,) for b in _bands(bands, shape)))
    with tifffile.TiffWriter(path, bigtiff=2 * shape[0] * shape[1] > CLASSIC_TIFF_BYTES) as tw:
        tw.write(iter(strips), shape=shape, dtype=np.uint16, rowsperstrip=band_rows,
                 photometric="minisblack", metadata=None)


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


@dataclass(frozen=True)
class PngBand:
    """One band of PNG scanlines deflated on its own.

    Attributes
    ----------
    data
        Raw deflate blocks, none final, ending on a byte boundary (a sync flush), with no reference
        to earlier bands: bands' ``data`` joined in order are one deflate stream.
    adler
        Adler-32 of the band's filtered scanlines.
    size
        Bytes of the band's filtered scanlines.
    """

    data: bytes
    adler: int
    size: int


def png_band(band: np.ndarray, bits: int = 16, level: int = 6) -> PngBand:
    """The scanlines of ``band`` (filter type 0, ``bits`` 16 big-endian or 8) deflated at ``level``."""
    band = np.ascontiguousarray(band, ">u2" if bits == 16 else np.uint8)
    rows = np.zeros((band.shape[0], 1 + band.itemsize * band.shape[1]), np.uint8)
    rows[:, 1:] = band.view(np.uint8).reshape(band.shape[0], -1)
    z = zlib.compressobj(level, zlib.DEFLATED, -zlib.MAX_WBITS)
    return PngBand(z.compress(rows.data) + z.flush(zlib.Z_SYNC_FLUSH), zlib.adler32(rows.data), rows.size)


def adler32_join(first: int, second: int, second_size: int) -> int:
    """Adler-32 of ``x + y`` from ``first`` = adler32(x), ``second`` = adler32(y) and len(y) (bytes).

    Both sums start at (1, 0); appending ``y`` to ``x`` adds ``sum(y)`` to the first and, to the
    second, ``y``'s own second sum plus ``len(y)`` times the first sum of ``x`` less its initial 1.
    """
    a1, b1, a2, b2 = first & 0xFFFF, first >> 16, second & 0xFFFF, second >> 16
    a = (a1 + a2 - 1) % ADLER_BASE
    b = (b1 + b2 + second_size * (a1 - 1)) % ADLER_BASE
    return b << 16 | a


def write_png(path: Path, shape: tuple[int, int], bands: Iterable[np.ndarray], level: int = 6,
              bits: int = 16, in_order: InOrder = one_by_one) -> None:
    """Grayscale PNG of ``bits`` 16 or 8 (filter type 0 on every row), one IDAT chunk per band.

    Each band is deflated on its own by :func:`png_band` through ``in_order``; the zlib stream is
    the stream header, the bands' deflate blocks in order, an empty final block and the Adler-32
    of all scanlines, joined from the bands' (:func:`adler32_join`). The bytes depend on the bands'
    rows, never on how or where they were encoded.
    """
    h, w = shape
    adler = 1  # Adler-32 of no bytes
    head = zlib.compress(b"", level)[:2]  # the zlib stream's header (method, window, level)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, bits, 0, 0, 0, 0)))
        for done in in_order(png_band, ((b, bits, level) for b in _bands(bands, shape))):
            f.write(_chunk(b"IDAT", head + done.data))
            head = b""
            adler = adler32_join(adler, done.adler, done.size)
        end = zlib.compressobj(level, zlib.DEFLATED, -zlib.MAX_WBITS).flush()  # an empty final block
        f.write(_chunk(b"IDAT", head + end + struct.pack(">I", adler)) + _chunk(b"IEND", b""))


BMP_HEADER = 14 + 40 + 4 * 256


def write_bmp(path: Path, shape: tuple[int, int], bands: Iterable[np.ndarray]) -> None:
    """8-bit BMP with the identity gray palette (index i shows gray (i, i, i)); values 0..255.

    BMP stores the bottom row first, so each band is written at its place from the end of the file.
    """
    h, w = shape
    stride = (w + 3) // 4 * 4
    palette = np.repeat(np.arange(256, dtype=np.uint8), 4).reshape(256, 4)
    palette[:, 3] = 0
    size = BMP_HEADER + stride * h
    with open(path, "wb") as f:
        f.write(b"BM" + struct.pack("<IHHI", size, 0, 0, BMP_HEADER)
                + struct.pack("<IiiHHIIiiII", 40, w, h, 1, 8, 0, stride * h, 3780, 3780, 256, 256)
                + palette.tobytes())
        f.truncate(size)
        top = 0
        for band in _bands(bands, shape):
            band = np.asarray(band, np.int64)
            if band.size and (band.min() < 0 or band.max() > 255):
                raise InputError(f"BMP holds 8-bit gray 0..255; rows {top}.. hold {int(band.max())}; "
                                 f"use tiff or png for more than 256 levels")
            rows = np.zeros((band.shape[0], stride), np.uint8)
            rows[:, :w] = band
            f.seek(BMP_HEADER + (h - top - band.shape[0]) * stride)
            f.write(rows[::-1].tobytes())
            top += band.shape[0]


def bmp_palette_is_identity(path: Path) -> bool:
    """Whether an 8-bit BMP carries the 256-entry identity gray palette (checked byte by byte)."""
    with open(path, "rb") as f:
        head = f.read(BMP_HEADER)
    if len(head) < BMP_HEADER or head[:2] != b"BM":
        return False
    offset, = struct.unpack_from("<I", head, 10)
    hsize, _, _, _, bits = struct.unpack_from("<IiiHH", head, 14)
    used, = struct.unpack_from("<I", head, 46)
    if hsize != 40 or bits != 8 or used not in (0, 256) or offset < BMP_HEADER:
        return False
    pal = np.frombuffer(head, np.uint8, 1024, 54).reshape(256, 4)
    return bool(np.array_equal(pal[:, :3], np.repeat(np.arange(256, dtype=np.uint8)[:, None], 3, 1)))


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TIFF_SIGNATURES = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")  # classic and BigTIFF, either byte order


def has_bitmap_header(path: Path) -> bool:
    """Whether the file starts as a PNG (signature, then its 13-byte IHDR chunk, as the format
    requires), a BMP (``BM`` and its 26-byte headers) or a TIFF (either byte order) does."""
    with open(path, "rb") as f:
        head = f.read(33)
    if head.startswith(PNG_SIGNATURE):
        return len(head) == 33 and head[8:16] == b"\x00\x00\x00\x0dIHDR"
    return (head[:2] == b"BM" and len(head) >= 26) or head[:4] in TIFF_SIGNATURES


def read_gray_image(path: Path) -> np.ndarray:
    """The gray levels of a bitmap/TIFF (PNG, BMP, TIFF) as a 2-D unsigned integer array.

    A colour image is accepted only when its channels are equal (a gray image saved as RGB);
    floating-point TIFFs must hold non-negative whole numbers (returned as uint32).

    Raises
    ------
    InputError
        If the file is not a readable image, its colour channels differ, or it holds fractional or
        negative values.
    """
    if not has_bitmap_header(path):  # refused before OpenCV is imported, and before it logs a warning
        raise InputError(f"{path} is not an image OpenCV can read (PNG, BMP or TIFF of gray levels): its "
                         f"first bytes are no such header")
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(f"{path} is not an image OpenCV can read (PNG, BMP or TIFF of gray levels)")
    if image.ndim == 3:
        if not (image == image[..., :1]).all():
            raise InputError(f"{path} is a colour image whose channels differ; a layout needs one "
                             f"gray level per pixel")
        image = image[..., 0]
    if image.dtype.kind not in "ui":
        if not np.array_equal(image, np.rint(image)) or image.min() < 0:
            raise InputError(f"{path} holds non-integer or negative values; gray levels are integers")
        image = image.astype(np.uint32)
    return image


def read_image_array(path: Path) -> np.ndarray:
    """A 2-D array of numbers from a ``.npy`` file (no pickles) or a gray image, as float64.

    Raises
    ------
    InputError
        If a ``.npy`` file is not a plain numeric array, or the image is refused by
        :func:`read_gray_image`.
    """
    if Path(path).suffix.lower() == ".npy":
        try:
            image = np.load(path, allow_pickle=False)
        except ValueError as e:
            raise InputError(f"{path} is not a plain numeric .npy array: {e}") from e
        if image.dtype.kind not in "uif":
            raise InputError(f"{path} holds {image.dtype} values; a target needs numbers")
    else:
        image = read_gray_image(path)
    return np.asarray(image, np.float64)
