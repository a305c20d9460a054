"""Gwyddion Simple Field (``.gsf``): a ``Key = Value`` text header, NUL padding, float32 LE data.

The header starts with the line ``Gwyddion Simple Field 1.0``; ``XRes``/``YRes`` give the grid,
``XReal``/``YReal`` its extent in ``XYUnits`` over N pixels, ``ZUnits`` the value unit. The
header is padded with 1–4 NUL bytes to a multiple of 4, then ``XRes*YRes`` float32.

The format lets a writer leave out ``XReal``/``YReal``/``XYUnits`` (Gwyddion then assumes 1 m);
labflow refuses such a file rather than invent a scale, as it refuses a key given twice, a header
line that is not ``Key = Value`` and padding that is not NUL.
"""

from __future__ import annotations

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.model import AfmChannel, check_grid, si_unit
from labflow.io.afm.quantity import quantity_of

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


def _size(header: dict[str, str], key: str, name: str) -> int:
    value = _number(header, key, name)
    if not (value.is_integer() and value >= 1):
        raise InputError(f"{name}: GSF header field '{key}' = {header[key]!r} is not a pixel "
                         f"count; the file is damaged")
    return int(value)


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
    header: dict[str, str] = {}
    for line in raw[len(MAGIC):end].decode("utf-8", "replace").splitlines():
        key, sep, value = line.partition("=")
        if not sep and line.strip():
            raise InputError(f"{name}: GSF header line {line[:40]!r} is not 'Key = Value'; the "
                             f"header is damaged")
        if key.strip() in header:
            raise InputError(f"{name}: GSF header gives '{key.strip()}' twice; the header is "
                             f"damaged")
        if sep:
            header[key.strip()] = value.strip()
    nx, ny = _size(header, "XRes", name), _size(header, "YRes", name)
    start = end + 4 - end % 4
    if raw[end:start].strip(b"\x00"):
        raise InputError(f"{name}: GSF header padding (bytes {end}..{start}) is not NUL; the "
                         f"header is damaged")
    if len(raw) - start != 4 * nx * ny:
        raise InputError(f"{name}: GSF header says {ny}×{nx} float32 values ({4 * nx * ny} bytes) "
                         f"but {len(raw) - start} bytes follow offset {start}; the file is "
                         f"truncated or damaged")
    if "XYUnits" not in header:
        raise InputError(f"{name}: GSF header has no 'XYUnits' field, so the lateral scale is "
                         f"unknown; the file is damaged or was written without calibration")
    xy_scale, xy_unit = si_unit(header["XYUnits"])
    z_scale, z_unit = si_unit(header.get("ZUnits", ""))
    data = np.frombuffer(raw, "<f4", nx * ny, start).reshape(ny, nx).astype(np.float64) * z_scale
    yreal, xreal = _number(header, "YReal", name), _number(header, "XReal", name)
    pitch = (yreal * xy_scale / ny, xreal * xy_scale / nx) if xy_unit == "m" else None
    # XOffset/YOffset place the field's corner; the first pixel's centre is half a pitch in
    origin = (_number(header, "YOffset", name, 0.0) * xy_scale + pitch[0] / 2,
              _number(header, "XOffset", name, 0.0) * xy_scale + pitch[1] / 2) if pitch else None
    check_grid(data, pitch, f"{name} (XReal/YReal)")
    channel = AfmChannel(header.get("Title", "Data"), data, z_unit, pitch, "unknown", "size/N",
                         origin, quantity=quantity_of(header.get("Title", "")))
    return [channel], {"header": header}
