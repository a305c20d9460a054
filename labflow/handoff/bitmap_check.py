"""A package's TIFF, PNG and BMP files read back as hostile input: header first, then the pixels.

Each header's declared size and sample format is compared with what the manifest says before any
pixel is decoded, so a damaged or forged file can never make a reader allocate more than the
layout's own size. A TIFF must hold exactly one page. The pixels are decoded by readers other than
the writer's (tifffile for TIFF, OpenCV for PNG and BMP); what a reader reports on the way (tifffile's
log, libpng's messages on the process's stderr, e.g. a chunk's CRC error) is a problem of the file,
worded into the one refusal line instead of being printed.
"""

from __future__ import annotations

import logging
import struct
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from labflow.io.bitmap import BMP_HEADER, bmp_palette_is_identity
from labflow.io.c_stderr import c_stderr

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_header(head: bytes, shape: tuple[int, int], bits: int) -> str | None:
    if len(head) < 33 or head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        return "is not a PNG (no signature and IHDR)"
    w, h, depth, color, _, _, interlace = struct.unpack_from(">IIBBBBB", head, 16)
    if (h, w) != shape:
        return f"declares {h} x {w} px; the layout is {shape[0]} x {shape[1]}"
    if depth != bits or color != 0 or interlace != 0:
        return f"declares bit depth {depth}, colour type {color}, interlace {interlace}; labflow writes " \
               f"{bits}-bit gray (type 0), not interlaced"
    return None


def _bmp_header(head: bytes, shape: tuple[int, int], size: int) -> str | None:
    if len(head) < 54 or head[:2] != b"BM":
        return "is not a BMP (no BM header)"
    declared, offset = struct.unpack_from("<I", head, 2)[0], struct.unpack_from("<I", head, 10)[0]
    hsize, w, h, planes, bits, compression = struct.unpack_from("<IiiHHI", head, 14)
    if (abs(h), w) != shape:
        return f"declares {abs(h)} x {w} px; the layout is {shape[0]} x {shape[1]}"
    stride = (w + 3) // 4 * 4
    if (hsize, planes, bits, compression, offset) != (40, 1, 8, 0, BMP_HEADER) or \
            declared != size or size != BMP_HEADER + stride * abs(h):
        return "has a header (size, offset, bit depth or compression) other than the 8-bit BMP labflow writes"
    return None


@contextmanager
def _reader_messages() -> Iterator[list[str]]:
    """Collect what the readers say while the block runs: tifffile's log records, Python warnings and
    whatever C code (libpng) writes to file descriptor 2; the list is filled when the block ends."""
    said: list[str] = []
    log = logging.getLogger("tifffile")

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            said.append(record.getMessage())

    handler, propagate = Keep(), log.propagate
    log.addHandler(handler)
    log.propagate = False
    with c_stderr() as err, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield said
        finally:
            log.removeHandler(handler)
            log.propagate = propagate
    said += [str(w.message) for w in caught] + err


def read_bitmap(path: Path, fmt: str, shape: tuple[int, int],
                bits: int | None = None) -> tuple[np.ndarray | None, str | None]:
    """``(image, None)``, or ``(None, problem)`` for a file that is not the layout's bitmap.

    Parameters
    ----------
    fmt
        ``"tiff"``, ``"png"`` or ``"bmp"``.
    shape
        (rows, columns) the manifest says, checked against the header before decoding.
    bits
        PNG bit depth (16 for the layout, 8 for the preview); TIFF is always 16-bit, BMP 8-bit.
    """
    import cv2  # noqa: F401  (imported before the readers' messages are collected: not theirs)
    import tifffile  # noqa: F401

    want = np.uint8 if fmt == "bmp" or bits == 8 else np.uint16
    with _reader_messages() as said:
        image, problem = _decode(path, fmt, shape, bits, want)
    if said:
        heard = f"the {fmt.upper()} reader reports: {' '.join(' '.join(said).split())[:160]}"
        problem = f"{problem}; {heard}" if problem else heard
    return (None, problem) if problem else (image, None)


def _decode(path: Path, fmt: str, shape: tuple[int, int], bits: int | None,
            want: type) -> tuple[np.ndarray | None, str | None]:
    try:
        if fmt == "tiff":
            import tifffile

            with tifffile.TiffFile(path) as tif:
                pages = len(tif.pages)
                if pages != 1:
                    return None, f"holds {pages} TIFF pages; a layout is exactly one"
                page = tif.pages[0]
                if tuple(page.shape) != shape or page.dtype != want:
                    return None, f"declares {page.dtype} of shape {tuple(page.shape)}; the layout is " \
                                 f"{np.dtype(want).name} of shape {shape}"
                image = page.asarray()
        else:
            with open(path, "rb") as f:
                head = f.read(BMP_HEADER)
            problem = (_png_header(head, shape, bits or 16) if fmt == "png"
                       else _bmp_header(head, shape, path.stat().st_size))
            if problem:
                return None, problem
            if fmt == "bmp" and not bmp_palette_is_identity(path):
                return None, "BMP palette is not the identity gray ramp (index i -> gray i)"
            import cv2

            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except Exception as e:  # noqa: BLE001  (readers raise many kinds for damaged files)
        detail = " ".join(f"{type(e).__name__}: {e}".split())[:160]
        return None, f"cannot be read as {fmt.upper()} ({detail})"
    if image is None:
        return None, f"cannot be read as {fmt.upper()}"
    if image.ndim != 2 or image.dtype != want or image.shape != shape:
        return None, f"holds {image.dtype} of shape {image.shape}; expected single-channel " \
                     f"{np.dtype(want).name} of shape {shape}"
    return image, None
