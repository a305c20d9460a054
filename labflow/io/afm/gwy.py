"""Gwyddion native files (``.gwy``, magic ``GWYP``), with a bounds-checked parser.

The file is ``GWYP`` and one serialised object. An object is its type name (NUL-terminated),
a uint32 byte size and its components; a component is a name (NUL-terminated), a type code and
the value: ``b``/``c`` 1 byte, ``i`` int32, ``q`` int64, ``d`` float64 (little-endian), ``s`` a
NUL-terminated string, ``o`` an object; upper-case codes (``C I Q D S O``) are arrays led by a
uint32 count. The top object is a ``GwyContainer`` whose ``/<n>/data`` entries are
``GwyDataField`` objects: ``xres``/``yres`` pixels spanning ``xreal``/``yreal`` (pitch =
xreal / xres, ``"size/N"``), offsets ``xoff``/``yoff``, units ``si_unit_xy``/``si_unit_z``
(``GwySIUnit`` with ``unitstr``) and ``data``; ``/<n>/data/title`` names the channel and
``/<n>/meta`` holds instrument metadata. Gwyddion 1.x files (``GWYO``) are refused.

Every size is checked against the bytes that remain (the ``gwyfile`` package loops forever on
a truncated file, hence this parser). Every channel the container mentions (``/N/data``,
``/N/data/title``, ``/N/meta``) must have a ``GwyDataField`` at ``/N/data`` that decodes, with
both units: a channel is never dropped silently and a missing unit is never read as unitless.
"""

from __future__ import annotations

import re
import struct
from typing import Any

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.model import AfmChannel, Direction, check_grid, si_unit
from labflow.io.afm.quantity import quantity_of

MAGIC = b"GWYP"
LEGACY_MAGIC = b"GWYO"
_KEY = re.compile(r"^/(\d+)/(data|data/title|meta)$")
_SCALARS = {b"b": "<?", b"c": "<c", b"i": "<i", b"q": "<q", b"d": "<d"}
_ARRAYS = {b"C": "u1", b"I": "<i4", b"Q": "<i8", b"D": "<f8"}
_MAX_DEPTH = 64


class _Damaged(Exception):
    """Raised inside the parser with the byte offset; turned into InputError at the top."""


class GwyObject(dict):
    """A deserialised Gwyddion object: its components as a dict, its type as :attr:`kind`."""

    def __init__(self, kind: str, fields: dict) -> None:
        super().__init__(fields)
        self.kind = kind


def _cstring(raw: bytes, pos: int, stop: int) -> tuple[str, int]:
    end = raw.find(b"\x00", pos, stop)
    if end < 0:
        raise _Damaged(f"unterminated string at byte {pos}")
    return raw[pos:end].decode("utf-8", "replace"), end + 1


def _take(fmt: str, raw: bytes, pos: int, stop: int) -> tuple[Any, int]:
    """The one value ``fmt`` unpacks at ``pos`` (bool, bytes, int or float) and the next position."""
    size = struct.calcsize(fmt)
    if pos + size > stop:
        raise _Damaged(f"value at byte {pos} runs past its object's end ({stop})")
    return struct.unpack_from(fmt, raw, pos)[0], pos + size


def _value(raw: bytes, pos: int, stop: int, code: bytes, depth: int) -> tuple[object, int]:
    if code in _SCALARS:
        return _take(_SCALARS[code], raw, pos, stop)
    if code == b"s":
        return _cstring(raw, pos, stop)
    if code == b"o":
        return _object(raw, pos, stop, depth + 1)
    if code not in _ARRAYS and code not in (b"S", b"O"):
        raise _Damaged(f"unknown component type {code!r} at byte {pos - 1}")
    count, pos = _take("<I", raw, pos, stop)
    if code in _ARRAYS:
        nbytes = count * np.dtype(_ARRAYS[code]).itemsize
        if pos + nbytes > stop:
            raise _Damaged(f"array of {count} items at byte {pos} runs past its object's end")
        return np.frombuffer(raw, _ARRAYS[code], count, pos), pos + nbytes
    items = []
    for _ in range(count):
        item, pos = _value(raw, pos, stop, code.lower(), depth)
        items.append(item)
    return items, pos


def _object(raw: bytes, pos: int, stop: int, depth: int = 0) -> tuple[GwyObject, int]:
    if depth > _MAX_DEPTH:
        raise _Damaged(f"objects nested deeper than {_MAX_DEPTH} at byte {pos}")
    kind, pos = _cstring(raw, pos, stop)
    size, pos = _take("<I", raw, pos, stop)
    end = pos + size
    if end > stop:
        raise _Damaged(f"object {kind!r} of {size} bytes at byte {pos} runs past the end ({stop})")
    fields = {}
    while pos < end:
        name, pos = _cstring(raw, pos, end)
        if pos >= end:
            raise _Damaged(f"component {name!r} at byte {pos} has no type")
        code = raw[pos:pos + 1]
        fields[name], pos = _value(raw, pos + 1, end, code, depth)
    return GwyObject(kind, fields), end


def parse(raw: bytes, name: str) -> GwyObject:
    """Deserialise a ``GWYP`` file into nested :class:`GwyObject` (arrays as numpy views)."""
    if raw.startswith(LEGACY_MAGIC):
        raise InputError(f"{name}: a Gwyddion 1.x file (magic 'GWYO'), which labflow does not "
                         f"read; open it in Gwyddion 2 and save it again as .gwy")
    if not raw.startswith(MAGIC):
        raise InputError(f"{name}: not a Gwyddion file (first bytes {raw[:4]!r}, expected "
                         f"{MAGIC!r})")
    try:
        top, _ = _object(raw, len(MAGIC), len(raw))
    except (_Damaged, struct.error) as error:
        raise InputError(f"{name}: Gwyddion serialisation is damaged ({error}); the file is "
                         f"truncated or corrupt") from None
    return top


def _unit(field: GwyObject, key: str, where: str) -> str:
    unit = field.get(key)
    if not isinstance(unit, GwyObject) or not isinstance(unit.get("unitstr"), str):
        raise InputError(f"{where}: the data field has no {key} (GwySIUnit with a unitstr), so "
                         f"the unit of its {'values' if key == 'si_unit_z' else 'lateral size'} "
                         f"is unknown; set it in Gwyddion (Basic Operations > Dimensions and "
                         f"Units) and save again")
    return unit["unitstr"]


def _channel(container: GwyObject, n: int, name: str) -> AfmChannel:
    title = str(container.get(f"/{n}/data/title", f"Channel {n}"))
    field, where = container.get(f"/{n}/data"), f"{name} /{n}/data ({title!r})"
    if not isinstance(field, GwyObject) or field.kind != "GwyDataField":
        what = f"a {field.kind}" if isinstance(field, GwyObject) else "missing or not an object"
        raise InputError(f"{where}: the channel's data is {what}, not a GwyDataField; the file "
                         f"is damaged")
    try:
        nx, ny = int(field["xres"]), int(field["yres"])
        data = np.asarray(field["data"], dtype=np.float64).reshape(ny, nx)
        xreal, yreal = float(field["xreal"]), float(field["yreal"])
        offsets = float(field.get("yoff", 0.0)), float(field.get("xoff", 0.0))
    except (KeyError, TypeError, ValueError, AttributeError):
        raise InputError(f"{where}: data field lacks xres/yres/xreal/yreal or its data does not "
                         f"match them; the file is damaged") from None
    xy_factor, xy_unit = si_unit(_unit(field, "si_unit_xy", where))
    z_factor, z_unit = si_unit(_unit(field, "si_unit_z", where))
    pitch = (yreal * xy_factor / ny, xreal * xy_factor / nx) if xy_unit == "m" else None
    check_grid(data, pitch, f"{where} xreal/yreal")
    low = title.lower()
    direction: Direction = "retrace" if "retrace" in low else "trace" if "trace" in low else "unknown"
    # xoff/yoff place the field's corner (Gwyddion's pixel centres lie at (j + 1/2) dx past it)
    origin = (offsets[0] * xy_factor + pitch[0] / 2, offsets[1] * xy_factor + pitch[1] / 2) if pitch else None
    return AfmChannel(title, data * z_factor, z_unit, pitch, direction, "size/N", origin,
                      quantity=quantity_of(title))


def read(raw: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    """Read every image channel of a Gwyddion ``GWYP`` file.

    Parameters
    ----------
    raw
        The file's bytes.
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        Channels in container order (pitch ``None`` where the lateral unit is not a length) and
        the per-channel ``meta`` containers.
    """
    container = parse(raw, name)
    numbers = sorted({int(m.group(1)) for m in map(_KEY.match, container) if m})
    if not numbers:
        raise InputError(f"{name}: Gwyddion file holds no image channel ('/N/data'); graphs and "
                         f"volume data are not AFM images")
    channels = [_channel(container, n, name) for n in numbers]
    meta = {}
    for n, ch in zip(numbers, channels):
        node = container.get(f"/{n}/meta")
        meta[ch.name] = {k: str(v) for k, v in node.items()} if isinstance(node, dict) else {}
    return channels, {"meta": meta}
