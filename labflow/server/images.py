"""Arrays as PNG images for the browser: a strided view read from the chunks it touches, a colour map,
a scale bar in physical units and a colour bar.

A 2-D array is shown at most :data:`MAX_SIDE` pixels a side: the server reads every ``step``-th
sample of the requested window (:meth:`labflow.store.Record.region`), so a window of a large
layout reads only the chunks that hold its samples, and memory stays at one image whatever the
array's size.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from labflow.store.record import Record

MAX_SIDE = 1024
_PREFIXES = [(1.0, "m"), (1e-3, "mm"), (1e-6, "µm"), (1e-9, "nm"), (1e-12, "pm")]


@dataclass(frozen=True)
class View:
    """A window of a 2-D array as shown: rows ``y0:y1``, columns ``x0:x1`` of the array, every ``step``-th."""

    y0: int
    y1: int
    x0: int
    x1: int
    step: int

    @property
    def index(self) -> tuple[slice, slice]:
        return slice(self.y0, self.y1, self.step), slice(self.x0, self.x1, self.step)

    @property
    def size(self) -> tuple[int, int]:
        """(height, width) of the image in pixels."""
        return (-(-(self.y1 - self.y0) // self.step), -(-(self.x1 - self.x0) // self.step))


def view_of(shape: tuple[int, int], window: tuple[int, int, int, int] | None = None,
            max_side: int = MAX_SIDE) -> View:
    """The view of ``window`` = (y0, y1, x0, x1) of an array of ``shape`` (whole array if ``None``).

    The window is clipped to the array; ``step`` is the smallest stride that keeps both sides
    within ``max_side`` pixels.
    """
    h, w = shape
    y0, y1, x0, x1 = window or (0, h, 0, w)
    y0, x0 = min(max(y0, 0), max(h - 1, 0)), min(max(x0, 0), max(w - 1, 0))
    y1, x1 = min(max(y1, y0 + 1), h), min(max(x1, x0 + 1), w)
    step = max(1, math.ceil(max(y1 - y0, x1 - x0) / max_side))
    return View(y0, y1, x0, x1, step)


def read_view(rec: Record, name: str, view: View) -> np.ndarray:
    """The samples of ``view`` from the 2-D array ``name``, as float64 (units: the array's)."""
    return np.asarray(rec.region(name, view.index), dtype=np.float64)


def value_range(block: np.ndarray) -> tuple[float, float]:
    """(low, high) of the finite samples; (0, 0) when there are none."""
    finite = block[np.isfinite(block)]
    if not finite.size:
        return 0.0, 0.0
    return float(finite.min()), float(finite.max())


@lru_cache(maxsize=1)
def _lut() -> np.ndarray:
    from matplotlib import colormaps

    return (colormaps["viridis"](np.linspace(0.0, 1.0, 256))[:, :3] * 255).round().astype(np.uint8)


def colour(block: np.ndarray, low: float, high: float) -> np.ndarray:
    """RGB (uint8, h × w × 3) of ``block`` through viridis from ``low`` to ``high``; non-finite grey."""
    span = high - low
    scaled = np.zeros(block.shape) if span <= 0 else (block - low) / span
    finite = np.isfinite(scaled)
    index = (np.clip(np.where(finite, scaled, 0.0), 0.0, 1.0) * 255).round().astype(np.intp)
    rgb = _lut()[index]
    rgb[~finite] = 128
    return rgb


def png(rgb: np.ndarray) -> bytes:
    """A PNG file (8-bit RGB, no interlace) of the image ``rgb`` (h × w × 3, uint8)."""
    h, w, _ = rgb.shape
    rows = np.concatenate([np.zeros((h, 1), np.uint8), rgb.reshape(h, 3 * w)], axis=1)

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
            + chunk(b"IDAT", zlib.compress(rows.tobytes(), 6)) + chunk(b"IEND", b""))


def colour_bar(height: int = 256, width: int = 16) -> bytes:
    """A vertical viridis bar (high at the top) as PNG."""
    ramp = np.linspace(1.0, 0.0, height)[:, None].repeat(width, axis=1)
    return png(colour(ramp, 0.0, 1.0))


def si_length(metres: float) -> str:
    """A length with the SI prefix that puts it between 1 and 1000, e.g. ``"20 µm"``; zero is ``"0 m"``."""
    if metres == 0:
        return "0 m"
    for scale, unit in _PREFIXES:
        if abs(metres) >= scale * 0.9995 or scale == _PREFIXES[-1][0]:
            return f"{metres / scale:.4g} {unit}"
    raise AssertionError("unreachable")


def scale_bar(pixel_m: float, width_px: int) -> tuple[float, int]:
    """A scale bar for an image of ``width_px`` pixels of ``pixel_m`` metres: (length in m, length in px).

    The length is 1, 2 or 5 times a power of ten, the longest such at most a fifth of the image's
    width (at least one pixel).
    """
    target = max(pixel_m * width_px / 5, pixel_m)
    power = 10.0 ** math.floor(math.log10(target))
    length = max(m * power for m in (1, 2, 5) if m * power <= target * (1 + 1e-9))
    return length, max(1, round(length / pixel_m))
