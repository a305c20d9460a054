"""Write a height map as a Gwyddion Simple Field (``.gsf``) file, the form :mod:`.gsf` reads.

The header states the pixel counts, the physical size (``XReal``, ``YReal`` in ``XYUnits``) and the
value unit (``ZUnits``), so a reader needs no outside knowledge of pitch or units.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from labflow.errors import InputError
from labflow.validate import check_pitch


def write_gsf(path: Path | str, height_m: np.ndarray, pitch_m: float, title: str = "Height") -> Path:
    """Write ``height_m`` (metres, 2-D) on a square ``pitch_m`` (metres) to ``path``; return the path.

    Values are stored as little-endian float32 (7 significant digits: 1e-13 m at 1 um).
    """
    z = np.asarray(height_m)
    if z.ndim != 2:
        raise InputError(f"write_gsf needs a 2-D height map; got shape {z.shape}")
    check_pitch(pitch_m, "write_gsf pitch")
    ny, nx = z.shape
    header = (f"Gwyddion Simple Field 1.0\nXRes = {nx}\nYRes = {ny}\nXReal = {nx * pitch_m!r}\n"
              f"YReal = {ny * pitch_m!r}\nXYUnits = m\nZUnits = m\nTitle = {title}\n").encode()
    pad = 4 - len(header) % 4  # 1..4 NUL bytes, to a multiple of 4
    Path(path).write_bytes(header + b"\0" * pad + z.astype("<f4").tobytes())
    return Path(path)
