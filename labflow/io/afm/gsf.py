"""Gwyddion Simple Field (``.gsf``): a ``Key = Value`` text header, NUL padding, float32 LE data.

The header starts with the line ``Gwyddion Simple Field 1.0``; ``XRes``/``YRes`` give the grid,
``XReal``/``YReal`` its extent (``XYUnits``, default metres) over N pixels, ``ZUnits`` the value
unit. The header is padded with 1–4 NUL bytes to a multiple of 4, then ``XRes*YRes`` float32.
"""

from __future__ import annotations

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.model import AfmChannel, check_grid, si_unit

MAGIC = b"Gwyddion Simple Field 1.0\n"


def _number(header: dict[str, str], key: str, name: str, default: float | None = None) -> float:
    if key not in header:
        if default is not None:
            return default
        raise InputError(f"{name}: GSF header has no '{key}' field; the file is damaged")
    try:
        return float(header[key])
    except ValueError:
        raise InputError(f"{name}: GSF header field '{key}' = {header[key]!r} is not a number; "
                         f"the file is damaged") from None


def read(raw: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    """Read a Gwyddion Simple Field file.

    Parameters
    ----------
    raw
        The file's bytes.
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        One channel (pitch = XReal/XRes, convention ``"size/N"``, values in SI) and the header.
    """
    end = raw.find(b"\x00")
    if not raw.startswith(MAGIC) or end < 0:
        raise InputError(f"{name}: not a Gwyddion Simple Field file (no 'Gwyddion Simple Field "
                         f"1.0' line ended by NUL padding)")
    header = {}
    for line in raw[len(MAGIC):end].decode("utf-8", "replace").splitlines():
        key, sep, value = line.partition("=")
        if sep:
            header[key.strip()] = value.strip()
    nx, ny = int(_number(header, "XRes", name)), int(_number(header, "YRes", name))
    start = end + 4 - end % 4
    if nx < 1 or ny < 1 or len(raw) - start != 4 * nx * ny:
        raise InputError(f"{name}: GSF header says {ny}×{nx} float32 values ({4 * nx * ny} bytes) "
                         f"but {len(raw) - start} bytes follow offset {start}; the file is "
                         f"truncated or damaged")
    xy_scale, xy_unit = si_unit(header.get("XYUnits", "m"))
    z_scale, z_unit = si_unit(header.get("ZUnits", ""))
    data = np.frombuffer(raw, "<f4", nx * ny, start).reshape(ny, nx).astype(np.float64) * z_scale
    pitch = None
    if xy_unit == "m":
        pitch = (_number(header, "YReal", name, 1.0) * xy_scale / ny,
                 _number(header, "XReal", name, 1.0) * xy_scale / nx)
    origin = (_number(header, "YOffset", name, 0.0) * xy_scale,
              _number(header, "XOffset", name, 0.0) * xy_scale)
    check_grid(data, pitch, f"{name} (XReal/YReal)")
    channel = AfmChannel(header.get("Title", "Data"), data, z_unit, pitch, "unknown", "size/N",
                         origin)
    return [channel], {"header": header}
