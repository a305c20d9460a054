"""Nanosurf ``.nid`` files: an INI-like latin-1 header, ``#!``, then the binary images.

``[DataSet]`` lists groups (``Gr0-Name=Scan forward``) and their channels
(``Gr0-Ch1=DataSet-0:1``); each ``[DataSet-g:c]`` section gives ``Points`` × ``Lines``,
``Dim0Range``/``Dim1Range`` (scan size, ``Dim0Unit``), ``Dim2Name``/``Dim2Unit`` (channel and
unit), ``Dim2Min``/``Dim2Range`` (the physical span of the integer range) and ``SaveBits``,
``SaveSign``, ``SaveOrder``. Images follow ``#!`` in the order the group list names them, line
by line. Physical value:

    z = Dim2Min + (raw − raw_min) / 2**SaveBits × Dim2Range,

raw_min = −2**(bits−1) for signed data. With ``Scan direction=Up`` the first stored line is the
bottom of the image; rows are then flipped to put the top first.

Checked: every ``GrN-…`` key of ``[DataSet]`` is a name, id, count or a ``GrN-ChM`` whose
value is ``DataSet-N:M`` of an existing section, no image is listed twice, every
``[DataSet-N:M]`` section with an image is listed, and the binary part after ``#!`` is exactly
the sum of the blocks (points × lines × bytes per value); SaveMode, SaveSign and SaveOrder
must be values the format defines. Channels are named with the group's
direction, ``"Forward Z-Axis"``, as the two ``Z-Axis`` images differ.
"""

from __future__ import annotations

import re

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.model import AfmChannel, Direction, check_grid, si_unit
from labflow.io.afm.quantity import quantity_of

MAGIC = b"[DataSet]"
_CHANNEL = re.compile(r"^Gr(\d+)-Ch(\d+)$")
_GROUP_FIELD = re.compile(r"^Gr(\d+)-(Name|ID|Count)$")
_SECTION = re.compile(r"^DataSet-(\d+):(\d+)$")


def _ini(text: str) -> dict[str, dict[str, str]]:
    sections: dict[str, dict[str, str]] = {}
    current: dict[str, str] = {}
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
        elif "=" in line:
            key, _, value = line.partition("=")
            current[key.strip()] = value.strip()
    return sections


def _float(section: dict[str, str], key: str, where: str) -> float:
    try:
        return float(section[key])
    except (KeyError, ValueError):
        raise InputError(f"{where}: field '{key}' is missing or not a number "
                         f"({section.get(key)!r}); the header is damaged") from None


def _count(section: dict[str, str], key: str, where: str) -> int:
    value = _float(section, key, where)
    if not (value.is_integer() and 1 <= value <= 2**20):
        raise InputError(f"{where}: field '{key}' = {section[key]!r} is not a whole number from 1 "
                         f"to 2**20; the header is damaged")
    return int(value)


def _choice(section: dict[str, str], key: str, allowed: tuple[str, ...], where: str) -> str:
    value = section.get(key, allowed[0])
    if value not in allowed:
        raise InputError(f"{where}: field '{key}' = {value!r} is not one of "
                         f"{', '.join(allowed)}; the header is damaged")
    return value


def _listed(groups: dict[str, str], ini: dict[str, dict[str, str]],
            name: str) -> list[tuple[int, str]]:
    """``(group, section name)`` of every image ``[DataSet]`` lists, each key checked."""
    listed, seen = [], set()
    for key, value in groups.items():
        if not re.match(r"^Gr\d+-", key) or _GROUP_FIELD.match(key):
            continue
        m, target = _CHANNEL.match(key), _SECTION.match(value)
        count = groups.get(f"Gr{m.group(1)}-Count", "") if m else ""
        if (not m or not target or target.group(1) != m.group(1) or value not in ini
                or not count.isdigit() or int(m.group(2)) >= int(count)):
            raise InputError(f"{name}: [DataSet] key {key!r} = {value!r} is not 'GrN-ChM' naming "
                             f"an image section [DataSet-N:M] of the header (M below "
                             f"GrN-Count); the header is damaged")
        if value in seen:
            raise InputError(f"{name}: [DataSet] lists image [{value}] twice; the header is damaged")
        seen.add(value)
        listed.append((int(m.group(1)), int(m.group(2)), value))
    unlisted = [title for title, section in ini.items()
                if _SECTION.match(title) and "Dim2Name" in section and title not in seen]
    if unlisted:
        raise InputError(f"{name}: image section(s) {', '.join(f'[{t}]' for t in unlisted)} are "
                         f"not listed in [DataSet] (GrN-ChM=...); the header is damaged")
    return [(group, value) for group, _, value in sorted(listed)]


def read(raw: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    """Read every image of a Nanosurf ``.nid`` file.

    Parameters
    ----------
    raw
        The file's bytes.
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        One channel per image (forward = trace, backward = retrace; z in SI) and the header.
    """
    split = raw.find(b"#!")
    if not raw.startswith(MAGIC) or split < 0:
        raise InputError(f"{name}: not a Nanosurf .nid file (expected '[DataSet]' ... '#!')")
    ini = _ini(raw[:split].decode("latin-1"))
    groups = ini.get("DataSet", {})
    listed = _listed(groups, ini, name)
    up = ini.get("DataSet\\DataSetInfos\\Scan", {}).get("Scan direction", "Up") != "Down"
    channels, offset, blocks = [], split + 2, []
    for group, section_name in listed:
        section, where = ini[section_name], f"{name} [{section_name}]"
        nx, ny = _count(section, "Points", where), _count(section, "Lines", where)
        bits = _count(section, "SaveBits", where)
        if bits not in (16, 32):
            raise InputError(f"{where}: SaveBits = {bits}; only 16- and 32-bit images are "
                             f"readable, the header is damaged")
        _choice(section, "SaveMode", ("Binary",), where)
        signed = _choice(section, "SaveSign", ("Signed", "Unsigned"), where) == "Signed"
        order = "<" if _choice(section, "SaveOrder", ("Intel", "Motorola"), where) == "Intel" else ">"
        dtype = np.dtype(f"{order}{'i' if signed else 'u'}{bits // 8}")
        blocks.append((offset, nx, ny, dtype, group, section_name, section, where))
        offset += nx * ny * dtype.itemsize
    if offset != len(raw):
        declared = " + ".join(f"{ny}×{nx}×{d.itemsize}" for _, nx, ny, d, *_ in blocks)
        raise InputError(f"{name}: the header declares {offset - split - 2} bytes of images "
                         f"({declared}) but the binary part after '#!' has {len(raw) - split - 2}; "
                         f"the header or the file is damaged")
    for offset, nx, ny, dtype, group, section_name, section, where in blocks:
        counts = np.frombuffer(raw, dtype, nx * ny, offset).reshape(ny, nx).astype(np.float64)
        low = -(2.0 ** (dtype.itemsize * 8 - 1)) if dtype.kind == "i" else 0.0
        factor, unit = si_unit(section.get("Dim2Unit", ""))
        z = (_float(section, "Dim2Min", where)
             + (counts - low) / 2.0 ** (dtype.itemsize * 8) * _float(section, "Dim2Range", where)
             ) * factor
        xy_factor, xy_unit = si_unit(section.get("Dim0Unit", "m"))
        pitch = (_float(section, "Dim1Range", where) * xy_factor / ny,
                 _float(section, "Dim0Range", where) * xy_factor / nx) if xy_unit == "m" else None
        data = z[::-1] if up else z
        check_grid(data, pitch, f"{where} Dim0Range/Dim1Range")
        frame = groups.get(f"Gr{group}-Name", section.get("Frame", "")).lower()
        direction: Direction = ("trace" if "forward" in frame else "retrace" if "backward" in frame
                                else "unknown")
        label = section.get("Dim2Name", "")
        prefix = {"trace": "Forward ", "retrace": "Backward "}.get(direction, "")
        channels.append(AfmChannel(f"{prefix}{label or section_name}", data, unit, pitch,
                                   direction, "size/N", quantity=quantity_of(label)))
    if not channels:
        raise InputError(f"{name}: the [DataSet] section lists no image channel (GrN-ChM=...)")
    return channels, {"header": ini}
