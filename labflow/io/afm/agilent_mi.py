"""Agilent / Keysight / Molecular Imaging PicoView images (``.mi``).

The header is ASCII lines of a 14-character key field and a value (``xPixels       256``),
starting with ``fileType      Image``; each buffer (channel) opens with ``bufferLabel`` and carries
``bufferUnit``, ``bufferRange`` and ``trace`` (``Trace``/``Retrace``). The line
``data          BINARY`` (int16) or ``BINARY_32`` (int32), little-endian, ends the header; the
buffers follow one after another, ``yPixels`` × ``xPixels`` each, and fill the rest of the file
exactly. ``ASCII`` data is not read.

Scaling (PicoView, as Gwyddion's ``mifile`` applies it): full scale of the integer type is
``bufferRange`` in ``bufferUnit``,

    z = raw / 2**15 × bufferRange      (16-bit),   z = raw / 2**31 × bufferRange   (32-bit).

``xLength`` × ``yLength`` (metres) is the scan size over N pixels (``size/N``). The first stored
line is the bottom of the image (Gwyddion flips every ``.mi`` image, whatever ``scanUp``
says); rows are flipped to put the top first. Channels are named ``"Topography (Trace)"``:
``bufferLabel`` and the buffer's ``trace``, which PicoView uses to tell two ``Friction``
buffers apart.
"""

from __future__ import annotations

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.model import AfmChannel, Direction, check_grid, si_unit
from labflow.io.afm.quantity import quantity_of

MAGIC = b"fileType      Image"
_KEY = 14
_DATA = {"BINARY": ("<i2", 2.0 ** 15), "BINARY_32": ("<i4", 2.0 ** 31)}


def _float(fields: dict[str, str], key: str, where: str) -> float:
    try:
        return float(fields[key])
    except (KeyError, ValueError):
        raise InputError(f"{where}: field '{key}' is missing or not a number "
                         f"({fields.get(key)!r}); the header is damaged") from None


def read(raw: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    """Read every buffer of a PicoView ``.mi`` image.

    Parameters
    ----------
    raw
        The file's bytes.
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        One channel per buffer (z in SI) and the header fields as metadata.
    """
    start = raw.find(b"\ndata ")
    end = raw.find(b"\n", start + 1)
    if not raw.startswith(MAGIC) or start < 0 or end < 0:
        raise InputError(f"{name}: not a PicoView .mi image (expected 'fileType      Image' … "
                         f"'data          BINARY')")
    lines = raw[:end].decode("latin-1").split("\n")
    fields: dict[str, str] = {}
    buffers: list[dict[str, str]] = []
    for line in lines:
        key, value = line[:_KEY].strip(), line[_KEY:].strip()
        if key == "bufferLabel":
            buffers.append({})
        (buffers[-1] if buffers else fields)[key] = value
    kind = (buffers[-1] if buffers else fields).get("data", "")
    if kind not in _DATA or not buffers:
        raise InputError(f"{name}: '.mi' data type {kind!r} with {len(buffers)} buffers; only "
                         f"BINARY and BINARY_32 images with bufferLabel sections are read")
    dtype, full_scale = _DATA[kind]
    nx, ny = int(_float(fields, "xPixels", name)), int(_float(fields, "yPixels", name))
    size = nx * ny * np.dtype(dtype).itemsize
    if nx < 1 or ny < 1 or len(raw) - (end + 1) != len(buffers) * size:
        raise InputError(f"{name}: {len(buffers)} buffers of {ny}×{nx} {kind} need "
                         f"{len(buffers) * size} bytes after the header, the file has "
                         f"{len(raw) - end - 1}; 'xPixels'/'yPixels', the buffer list or the file "
                         f"length is damaged")
    pitch = (_float(fields, "yLength", name) / ny, _float(fields, "xLength", name) / nx)
    channels = []
    for number, buffer in enumerate(buffers):
        label, trace = buffer.get("bufferLabel", ""), buffer.get("trace", "")
        where = f"{name} buffer {number} ({label!r})"
        if trace not in ("Trace", "Retrace"):
            raise InputError(f"{where}: field 'trace' = {trace!r}, expected Trace or Retrace; "
                             f"the header is damaged")
        factor, unit = si_unit(buffer.get("bufferUnit", ""))
        scale = _float(buffer, "bufferRange", where) * factor / full_scale
        counts = np.frombuffer(raw, dtype, nx * ny, end + 1 + number * size)
        data = counts.reshape(ny, nx)[::-1].astype(np.float64) * scale
        check_grid(data, pitch, f"{name} 'xLength'/'yLength'")
        direction: Direction = "trace" if trace == "Trace" else "retrace"
        channels.append(AfmChannel(f"{label} ({trace})", data, unit, pitch, direction, "size/N",
                                   quantity=quantity_of(label, unit)))
    meta = {"header": fields, "buffers": buffers, "date": fields.get("dateAcquired"),
            "setpoint": fields.get("servoSetpoint"), "scan_up": fields.get("scanUp"),
            "instrument": fields.get("version"), "mode": fields.get("mode")}
    return channels, meta
