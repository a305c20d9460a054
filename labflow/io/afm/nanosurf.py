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
"""

from __future__ import annotations

import re

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.model import AfmChannel, check_grid, si_unit

MAGIC = b"[DataSet]"
_CHANNEL = re.compile(r"^Gr(\d+)-Ch(\d+)$")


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
    listed = sorted((int(m.group(1)), int(m.group(2)), value) for key, value in groups.items()
                    if (m := _CHANNEL.match(key)))
    up = ini.get("DataSet\\DataSetInfos\\Scan", {}).get("Scan direction", "Up") != "Down"
    channels, offset = [], split + 2
    for group, _, section_name in listed:
        section, where = ini.get(section_name), f"{name} [{section_name}]"
        if section is None:
            raise InputError(f"{name}: [DataSet] names section [{section_name}], which the header "
                             f"lacks; the file is damaged")
        nx, ny = int(_float(section, "Points", where)), int(_float(section, "Lines", where))
        bits = int(_float(section, "SaveBits", where))
        if bits not in (16, 32) or nx < 1 or ny < 1:
            raise InputError(f"{where}: {ny}×{nx} pixels of {bits} bits are not readable; only "
                             f"16- and 32-bit images are")
        signed = section.get("SaveSign", "Signed") == "Signed"
        order = "<" if section.get("SaveOrder", "Intel") == "Intel" else ">"
        dtype = np.dtype(f"{order}{'i' if signed else 'u'}{bits // 8}")
        if offset + nx * ny * dtype.itemsize > len(raw):
            raise InputError(f"{where}: image needs bytes {offset}..{offset + nx * ny * dtype.itemsize}"
                             f" but the file has {len(raw)}; it is truncated or damaged")
        counts = np.frombuffer(raw, dtype, nx * ny, offset).reshape(ny, nx).astype(np.float64)
        offset += nx * ny * dtype.itemsize
        low = -(2.0 ** (bits - 1)) if signed else 0.0
        factor, unit = si_unit(section.get("Dim2Unit", ""))
        z = (_float(section, "Dim2Min", where)
             + (counts - low) / 2.0 ** bits * _float(section, "Dim2Range", where)) * factor
        xy_factor, xy_unit = si_unit(section.get("Dim0Unit", "m"))
        pitch = (_float(section, "Dim1Range", where) * xy_factor / ny,
                 _float(section, "Dim0Range", where) * xy_factor / nx) if xy_unit == "m" else None
        data = z[::-1] if up else z
        check_grid(data, pitch, f"{where} Dim0Range/Dim1Range")
        frame = groups.get(f"Gr{group}-Name", section.get("Frame", "")).lower()
        direction = "trace" if "forward" in frame else "retrace" if "backward" in frame else "unknown"
        channels.append(AfmChannel(section.get("Dim2Name", section_name), data, unit, pitch,
                                   direction, "size/N"))
    if not channels:
        raise InputError(f"{name}: the [DataSet] section lists no image channel (GrN-ChM=...)")
    return channels, {"header": ini}
