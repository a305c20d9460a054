"""WSxM images (``.top``, ``.stp`` and the other channel suffixes of Nanotec's WSxM).

The file opens with ``WSxM file copyright …``, ``SxM Image file`` and ``Image header size: N``;
the first N bytes are a Latin-1 text header of ``[Section]`` lines and ``Key: value`` lines
ending with ``[Header end]``. After it come ``Number of rows`` × ``Number of columns`` values of
``Image Data Type`` (``short`` little-endian int16 by default, or ``double`` little-endian
float64), exactly filling the rest of the file.

Scaling (the convention of Gwyddion's ``wsxmfile`` and of WSxM itself): the data span equals
``[General Info] Z Amplitude`` (``18.8851 nm``), so

    z = raw × Z Amplitude / (max(raw) − min(raw)).

The header's ``[Miscellaneous] Maximum``/``Minimum`` state max(raw)/min(raw); they are checked
against the data (to 1e-4 of the span, as printed), so a damaged header or body is refused rather
than rescaled. Units are written in Latin-1 (``µm`` is byte 0xB5). ``X Amplitude`` × ``Y
Amplitude`` is the scan size over N pixels (``size/N``). Rows are stored top first as WSxM and
Gwyddion show them; ``X scanning direction: Forward`` is the trace, ``Backward`` the retrace.
The ``Acquisition channel`` (``Topography``) names the channel and its quantity.
"""

from __future__ import annotations

import re

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.model import AfmChannel, Direction, check_grid, si_unit
from labflow.io.afm.quantity import quantity_of

MAGIC = b"WSxM file copyright"
_SIZE = re.compile(rb"Image header size: (\d+)")
_DTYPES = {"short": "<i2", "double": "<f8"}  # the two types Gwyddion documents


def _header(text: str, name: str) -> dict[str, dict[str, str]]:
    sections: dict[str, dict[str, str]] = {}
    current: dict[str, str] | None = None
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
        elif current is not None and ":" in line:
            key, _, value = line.partition(":")
            current[key.strip()] = value.strip()
    if "Header end" not in sections:
        raise InputError(f"{name}: WSxM header has no '[Header end]' line within its declared "
                         f"'Image header size'; the file is damaged")
    return sections


def _quantity(value: str | None, field: str, where: str) -> tuple[float, str, str]:
    """``(number, unit as written, SI unit)`` of a ``'600 nm'`` field; the factor is applied."""
    match = re.fullmatch(r"([-+]?\d*\.?\d+(?:[eE][-+]?\d+)?)\s*(\S*)", value or "")
    if not match:
        raise InputError(f"{where}: field '{field}' = {value!r} is not '<number> <unit>'; the "
                         f"header is damaged")
    factor, unit = si_unit(match[2])
    return float(match[1]) * factor, match[2], unit


def read(raw: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    """Read a WSxM image.

    Parameters
    ----------
    raw
        The file's bytes.
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        One channel (z in SI, pitch = amplitude / N) and the header sections as metadata.
    """
    match = _SIZE.search(raw[:200])
    if not raw.startswith(MAGIC) or not match:
        raise InputError(f"{name}: not a WSxM file (expected 'WSxM file copyright' and 'Image "
                         f"header size: N' in its first lines)")
    size = int(match[1])
    if not match.end() < size <= len(raw):
        raise InputError(f"{name}: 'Image header size' = {size} lies outside the file "
                         f"({len(raw)} bytes); the file is truncated or damaged")
    sections = _header(raw[:size].decode("latin-1"), name)
    info, control = sections.get("General Info", {}), sections.get("Control", {})
    misc = sections.get("Miscellaneous", {})
    try:
        nx, ny = int(info["Number of columns"]), int(info["Number of rows"])
    except (KeyError, ValueError):
        raise InputError(f"{name}: '[General Info] Number of columns/rows' missing or not a "
                         f"whole number; the header is damaged") from None
    kind = info.get("Image Data Type", "short")
    dtype = _DTYPES.get(kind)
    if dtype is None or nx < 1 or ny < 1:
        raise InputError(f"{name}: '[General Info] Image Data Type' = {kind!r} with {ny}×{nx} "
                         f"pixels is not readable; known types: {', '.join(_DTYPES)}")
    need = nx * ny * np.dtype(dtype).itemsize
    if len(raw) - size != need:
        raise InputError(f"{name}: {ny}×{nx} {kind} values need {need} bytes after the "
                         f"{size}-byte header, the file has {len(raw) - size}; the header or "
                         f"the file length is damaged")
    counts = np.frombuffer(raw, dtype, nx * ny, size).reshape(ny, nx).astype(np.float64)
    low, high = float(counts.min()), float(counts.max())
    if not (np.isfinite(low) and np.isfinite(high)) or high <= low:
        raise InputError(f"{name}: the image is constant or not finite; no height scale can be "
                         f"derived from 'Z Amplitude'")
    for field, value in (("Maximum", high), ("Minimum", low)):
        stated = misc.get(field)
        try:
            ok = stated is None or abs(float(stated) - value) <= 1e-4 * (high - low)
        except ValueError:
            ok = False
        if not ok:
            raise InputError(f"{name}: header '[Miscellaneous] {field}' = {stated!r} but the "
                             f"data's {field.lower()} is {value:g}; the header or data is "
                             f"damaged")
    span, z_written, z_unit = _quantity(info.get("Z Amplitude"), "[General Info] Z Amplitude",
                                        name)
    width, _, x_unit = _quantity(control.get("X Amplitude"), "[Control] X Amplitude", name)
    height, _, y_unit = _quantity(control.get("Y Amplitude"), "[Control] Y Amplitude", name)
    if x_unit != "m" or y_unit != "m" or span <= 0:
        raise InputError(f"{name}: '[Control] X/Y Amplitude' must be lengths and 'Z Amplitude' "
                         f"positive ({control.get('X Amplitude')!r}, "
                         f"{info.get('Z Amplitude')!r}); the header is damaged")
    data = counts * (span / (high - low))
    pitch = (height / ny, width / nx)
    check_grid(data, pitch, f"{name} '[Control] X/Y Amplitude'")
    channel_name = info.get("Acquisition channel", "Topography")
    x_dir = info.get("X scanning direction", "").lower()
    direction: Direction = "trace" if x_dir == "forward" else "retrace" if x_dir == "backward" else "unknown"
    channel = AfmChannel(channel_name, data, z_unit, pitch, direction, "size/N",
                         quantity=quantity_of(channel_name, z_unit))
    meta = {"header": sections, "z_amplitude": info.get("Z Amplitude"),
            "date": info.get("Acquisition time"), "setpoint": control.get("Set Point"),
            "scan_direction": info.get("Y scanning direction"),
            "instrument": sections.get("Head Settings", {}).get("Head Name", "WSxM"),
            "z_unit_as_written": z_written}
    return [channel], meta
