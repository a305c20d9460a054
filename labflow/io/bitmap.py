"""Gray-level bitmaps for writers that take images: 16-bit TIFF and PNG, 8-bit BMP, row band by band.

Every writer takes the image size and an iterable of row bands (top band first, each a 2-D array
of the full width), so memory stays one band whatever the layout's size. Pixel (0, 0) of each
file is the layout's top-left pixel. The PNG (zlib streamed, filter 0) and BMP (seek-written,
bottom-up as the format stores it) encoders are written out here; TIFF goes through tifffile.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from labflow.errors import InputError


def _bands(bands: Iterable[np.ndarray], shape: tuple[int, int], dtype) -> Iterable[np.ndarray]:
    rows = 0
    for band in bands:
        if band.ndim != 2 or band.shape[1] != shape[1]:
            raise InputError(f"bitmap band of shape {band.shape} does not match the image width {shape[1]}")
        rows += band.shape[0]
        yield np.ascontiguousarray(band, dtype=dtype)
    if rows != shape[0]:
        raise InputError(f"bitmap bands hold {rows} rows; the image has {shape[0]}")


def write_tiff(path: Path, shape: tuple[int, int], bands: Iterable[np.ndarray], band_rows: int) -> None:
    """16-bit grayscale TIFF (uncompressed strips of ``band_rows`` rows, min-is-black)."""
    import tifffile

    with tifffile.TiffWriter(path) as tw:
        tw.write(_bands(bands, shape, np.uint16), shape=shape, dtype=np.uint16, rowsperstrip=band_rows,
                 photometric="minisblack", metadata=None)


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def write_png(path: Path, shape: tuple[int, int], bands: Iterable[np.ndarray], level: int = 6,
              bits: int = 16) -> None:
    """Grayscale PNG of ``bits`` 16 or 8, rows deflated as they come (filter type 0 on every row)."""
    h, w = shape
    nbytes = bits // 8
    z = zlib.compressobj(level)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, bits, 0, 0, 0, 0)))
        for band in _bands(bands, shape, ">u2" if bits == 16 else np.uint8):
            rows = np.zeros((band.shape[0], 1 + nbytes * w), np.uint8)
            rows[:, 1:] = band.view(np.uint8).reshape(band.shape[0], nbytes * w)
            data = z.compress(rows.tobytes())
            if data:
                f.write(_chunk(b"IDAT", data))
        f.write(_chunk(b"IDAT", z.flush()) + _chunk(b"IEND", b""))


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
        for band in _bands(bands, shape, np.int64):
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
