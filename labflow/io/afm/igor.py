"""Igor binary waves (``.ibw``) as Asylum Research (MFP-3D, Cypher) writes them.

The wave is ``(nx, ny[, channels])`` in Igor's column-major order, with a pixel spacing
``sfA`` and first-pixel position ``sfB`` per dimension in ``dimUnits``. Asylum's wave note
(``Key: value`` lines separated by CR) holds ``ScanSize``, ``FastScanSize`` and ``SlowScanSize``;
comparing them with ``sfA`` tells the pitch convention (Asylum writes ``sfA = ScanSize / (N-1)``).
Layer names are the dimension labels of the third dimension, else the wave name (32-byte
NUL-terminated fields; igor2's own label decoding keeps bytes past the NUL, so they are read
from the file here).
All layers share one data unit (``m``), but Asylum stores phase in degrees and user inputs in
volts; those channel names get their real unit.
"""

from __future__ import annotations

import io
import math
import re
import struct

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.library import decoding
from labflow.io.afm.model import AfmChannel, Direction, PitchConvention, check_grid, si_unit
from labflow.io.afm.quantity import quantity_of

_LABEL_BYTES = 32
_WAVE_HEADER = 320
_ITEM_BYTES = {2: 4, 4: 8, 8: 1, 0x10: 2, 0x20: 4}  # Igor type code (no complex/unsigned bit)
_UNIT_BY_NAME = [(re.compile(r"^(Phase|Theta)", re.I), "deg"),
                 (re.compile(r"^(UserIn|BackPackIn|Bias|Potential|Lateral|Voltage)", re.I), "V"),
                 (re.compile(r"^Current", re.I), "A")]


def _check_sizes(raw: bytes, name: str) -> None:
    """Refuse a wave whose header sizes do not fit the file, before igor2 allocates them.

    Only version 5 holds multi-dimensional waves (versions 1–3 are 1-D), so an image is v5:
    a 64-byte binary header (sizes of the wave, formula, note, units, labels …) and a 320-byte
    wave header with ``npnts`` at byte 12, ``type`` at 16 and ``nDim[4]`` at 68. The 16-bit
    words of both headers sum to 0 (mod 2**16): Igor writes that checksum at byte 2.
    """
    order = "<" if raw[:2] == b"\x05\x00" else ">" if raw[:2] == b"\x00\x05" else None
    if order is None or len(raw) < 64 + _WAVE_HEADER:
        raise InputError(f"{name}: not an Igor binary wave of version 5 (first bytes "
                         f"{raw[:2]!r}); images are only stored in version 5 .ibw files")
    words = struct.unpack_from(f"{order}{(64 + _WAVE_HEADER) // 2}h", raw, 0)
    if sum(words) & 0xFFFF:
        raise InputError(f"{name}: Igor header checksum fails (the 16-bit words of the binary and "
                         f"wave headers sum to {sum(words) & 0xFFFF:#06x}, not 0); the header is "
                         f"damaged")
    sizes = struct.unpack_from(order + "15l", raw, 4)[:13]  # wave … sIndices; not options
    npnts, kind = struct.unpack_from(order + "lh", raw, 64 + 12)
    dims = struct.unpack_from(order + "4l", raw, 64 + 68)
    item = _ITEM_BYTES.get(kind & ~0x41, 0) * (2 if kind & 1 else 1)
    counted = math.prod(d for d in dims if d > 0) if any(d > 0 for d in dims) else 0
    if (min(sizes) < 0 or 64 + sum(sizes) > len(raw) or npnts < 0 or item == 0
            or 64 + _WAVE_HEADER + npnts * item > len(raw) or counted != npnts):
        raise InputError(f"{name}: Igor header sizes (wave {sizes[0]} bytes, {npnts} points of "
                         f"type {kind}, dimensions {dims}) do not fit the file's {len(raw)} "
                         f"bytes; the file is damaged")


def _load(raw: bytes, name: str) -> dict:
    from igor2 import binarywave

    _check_sizes(raw, name)

    with decoding(name, "Igor binary wave", "igor2"):
        return binarywave.load(io.BytesIO(raw))["wave"]


def _text(value: object) -> str:
    if isinstance(value, np.ndarray):
        value = b"".join(value.ravel().tolist())
    return value.decode("latin-1").split("\x00")[0] if isinstance(value, bytes) else str(value)


def _note(wave: dict) -> dict[str, str]:
    fields = {}
    for line in _text(wave.get("note", b"")).replace("\n", "\r").split("\r"):
        key, sep, value = line.partition(":")
        if sep and key.strip():
            fields[key.strip()] = value.strip()
    return fields


def _labels(raw: bytes, wave: dict, count: int) -> list[str]:
    """Names of the ``count`` layers from the third dimension's label block, or ``""``."""
    sizes = wave["bin_header"]
    if int(sizes.get("dimLabelsSize", [0, 0, 0, 0])[2]) < (count + 1) * _LABEL_BYTES:
        return [""] * count
    start = (64 + int(sizes["wfmSize"]) + int(sizes["formulaSize"]) + int(sizes["noteSize"])
             + int(sizes["dataEUnitsSize"]) + int(np.sum(sizes["dimEUnitsSize"]))
             + int(np.sum(sizes["dimLabelsSize"][:2])))
    fields = [raw[start + k * _LABEL_BYTES: start + (k + 1) * _LABEL_BYTES] for k in
              range(1, count + 1)]
    return [f.split(b"\x00")[0].decode("latin-1") for f in fields]


def _convention(note: dict[str, str], key: str, step: float, n: int) -> PitchConvention:
    try:
        size = float(note[key])
    except (KeyError, ValueError):
        return "size/(N-1)"
    return "size/N" if abs(step * n - size) < abs(step * (n - 1) - size) else "size/(N-1)"


def read(raw: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    """Read the image layers of an Igor binary wave.

    Parameters
    ----------
    raw
        The file's bytes.
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        One channel per layer (pitch from ``sfA`` when its unit is a length, else ``None``) and
        the wave note as metadata.
    """
    wave = _load(raw, name)
    header, values = wave["wave_header"], np.asarray(wave["wData"])
    if values.ndim not in (2, 3) or np.iscomplexobj(values) or values.dtype.kind not in "fiu":
        raise InputError(f"{name}: Igor wave has shape {values.shape} of {values.dtype}; only "
                         f"real 2-D images (optionally with layers) are AFM data")
    layers = values.reshape(values.shape[0], values.shape[1], -1)
    note = _note(wave)
    step_x, step_y = float(header["sfA"][0]), float(header["sfA"][1])
    factor, xy_unit = si_unit(_text(wave.get("dimension_units", b"")) or _text(header["dimUnits"][0]))
    pitch = (step_y * factor, step_x * factor) if xy_unit == "m" else None
    nx, ny = layers.shape[:2]
    convention = _convention(note, "FastScanSize", step_x * factor, nx) if pitch else "size/N"
    origin = (float(header["sfB"][1]) * factor, float(header["sfB"][0]) * factor) if pitch else None
    z_factor, z_unit = si_unit(_text(wave.get("data_units", b"")) or _text(header["dataUnits"]))
    wave_name, channels = _text(header.get("bname", b"")) or "wave", []
    for k, label in enumerate(_labels(raw, wave, layers.shape[2])):
        label = label or (wave_name if layers.shape[2] == 1 else f"{wave_name} {k}")
        unit = next((u for pattern, u in _UNIT_BY_NAME if pattern.match(label)), z_unit)
        scale = z_factor if unit == z_unit else 1.0
        data = layers[:, :, k].T[::-1].astype(np.float64) * scale
        check_grid(data, pitch, f"{name} wave scaling sfA")
        direction: Direction = ("retrace" if "retrace" in label.lower() else
                                "trace" if "trace" in label.lower() else "unknown")
        channels.append(AfmChannel(label, data, unit, pitch, direction, convention, origin,
                                   quantity=quantity_of(label)))
    return channels, {"note": note}
