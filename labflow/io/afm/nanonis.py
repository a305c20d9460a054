r"""Nanonis ``.sxm`` images and the topography of ``.3ds`` grid spectroscopy.

``.sxm`` (Nanonis "SXM file format" in the Nanonis programming interface manual): a text
header of ``:TAG:`` lines each followed by its value lines, ended by ``:SCANIT_END:``, then the
bytes ``\x1a\x04`` and the data. ``SCANIT_TYPE`` is ``FLOAT MSBFIRST`` (big-endian float32,
already in the channel's unit) or ``… LSBFIRST``; ``SCAN_PIXELS`` is pixels per line and lines,
``SCAN_RANGE`` the scan size in metres (x, y), ``SCAN_DIR`` ``up`` or ``down``. ``DATA_INFO``
lists the channels (``Channel Name Unit Direction Calibration Offset``); each is stored as one
forward image and, for ``both``, one backward image. The data length must be exactly
(header + 2) + Σ images × pixels × 4 bytes. Orientation (as Gwyddion's ``nanonis`` module
shows it): backward images are stored right-to-left and are mirrored; with ``SCAN_DIR: up``
the first stored line is the bottom of the image, so rows are flipped. Forward is the trace.

``.3ds`` (grid spectroscopy): a text header ``Key=Value`` up to ``:HEADER_END:``, then for each of
``Grid dim`` points the ``# Parameters (4 byte)`` floats followed by the spectra
(``Points`` × channels). Only the per-point fixed parameters are images; the one named
``Z (m)`` (the tip height at each grid point) is stored as the height channel, the spectra
are not stored (the metadata says so).
"""

from __future__ import annotations

import re

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.model import AfmChannel, check_grid, si_unit
from labflow.io.afm.quantity import quantity_of

SXM_MAGIC = b":NANONIS_VERSION:"
GRID_MAGIC = b"Grid dim="
_END = b":SCANIT_END:"


def _tags(text: str) -> dict[str, list[str]]:
    tags: dict[str, list[str]] = {}
    current: list[str] | None = None
    for line in text.splitlines():
        if len(line) > 2 and line.startswith(":") and line.endswith(":"):
            current = tags.setdefault(line[1:-1], [])
        elif current is not None:
            current.append(line)
    return tags


def _numbers(tags: dict[str, list[str]], tag: str, count: int, name: str) -> list[float]:
    try:
        values = [float(v) for v in " ".join(tags[tag]).split()]
    except (KeyError, ValueError):
        values = []
    if len(values) != count:
        raise InputError(f"{name}: tag ':{tag}:' = {' '.join(tags.get(tag, []))!r} is not "
                         f"{count} numbers; the header is damaged")
    return values


def read_sxm(raw: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    """Read every image of a Nanonis ``.sxm`` file.

    Parameters
    ----------
    raw
        The file's bytes.
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        Forward then backward image of each ``DATA_INFO`` channel (names ``"Z (forward)"``;
        z in the stated SI unit) and the header tags as metadata.
    """
    end = raw.find(_END)
    start = raw.find(b"\x1a\x04", end) + 2 if end >= 0 else 1
    if not raw.startswith(SXM_MAGIC) or end < 0 or start < 2:
        raise InputError(f"{name}: not a Nanonis .sxm file (expected ':NANONIS_VERSION:' … "
                         f"':SCANIT_END:' and the data marker 1A 04)")
    tags = _tags(raw[:end].decode("latin-1"))
    kind = " ".join(" ".join(tags.get("SCANIT_TYPE", [])).split())
    orders = {"FLOAT MSBFIRST": ">f4", "FLOAT LSBFIRST": "<f4"}
    if kind not in orders:
        raise InputError(f"{name}: ':SCANIT_TYPE:' = {kind!r}; only FLOAT MSBFIRST/LSBFIRST "
                         f"are Nanonis data types")
    nx, ny = (int(v) for v in _numbers(tags, "SCAN_PIXELS", 2, name))
    width, height = _numbers(tags, "SCAN_RANGE", 2, name)
    for tag, value in (("Scan>pixels/line", nx), ("Scan>lines", ny)):
        if tag in tags and _numbers(tags, tag, 1, name)[0] != value:
            raise InputError(f"{name}: ':{tag}:' = {tags[tag][0]!r} disagrees with "
                             f"':SCAN_PIXELS:' ({nx} {ny}); the header is damaged")
    rows = [line.split("\t") for line in tags.get("DATA_INFO", [])[1:] if line.strip()]
    info = [[c.strip() for c in r if c.strip()] for r in rows]
    if not info or any(len(r) != 6 or r[3] not in ("both", "forward", "backward") for r in info):
        raise InputError(f"{name}: ':DATA_INFO:' does not list channels as 'Channel Name Unit "
                         f"Direction Calibration Offset'; the header is damaged")
    images = [(r, d) for r in info for d in (("forward", "backward") if r[3] == "both"
                                             else (r[3],))]
    size = nx * ny * 4
    if nx < 1 or ny < 1 or len(raw) - start != len(images) * size:
        raise InputError(f"{name}: {len(images)} images of {ny}×{nx} float32 need "
                         f"{len(images) * size} bytes after the header, the file has "
                         f"{len(raw) - start}; ':SCAN_PIXELS:', ':DATA_INFO:' or the file length "
                         f"is damaged")
    direction_y = " ".join(tags.get("SCAN_DIR", [""])).strip()
    if direction_y not in ("up", "down"):
        raise InputError(f"{name}: ':SCAN_DIR:' = {direction_y!r}, expected up or down")
    pitch = (height / ny, width / nx)
    channels = []
    for number, (row, direction) in enumerate(images):
        values = np.frombuffer(raw, orders[kind], nx * ny, start + number * size)
        data = values.reshape(ny, nx).astype(np.float64)
        data = data[::-1] if direction_y == "up" else data
        data = data[:, ::-1] if direction == "backward" else data
        factor, unit = si_unit(row[2])
        check_grid(data, pitch, f"{name} ':SCAN_RANGE:'")
        channels.append(AfmChannel(f"{row[1]} ({direction})", data * factor, unit, pitch,
                                   "trace" if direction == "forward" else "retrace", "size/N",
                                   quantity=quantity_of(row[1], unit)))
    meta = {"tags": tags, "date": " ".join(tags.get("REC_DATE", [""])).strip() + " "
            + " ".join(tags.get("REC_TIME", [""])).strip(), "scan_direction": direction_y,
            "instrument": "Nanonis " + " ".join(tags.get("NanonisMain>SW Version", [""])),
            "setpoint": " ".join(tags.get("Z-Controller>Setpoint", [""])) + " "
            + " ".join(tags.get("Z-Controller>Setpoint unit", [""]))}
    return channels, meta


def read_3ds(raw: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    """Read the per-point topography ``Z (m)`` of a Nanonis ``.3ds`` grid.

    Parameters
    ----------
    raw
        The file's bytes.
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        One channel ``"Z (m)"`` (the tip height at each grid point, metres) and the header;
        the spectra are not stored, as the metadata's ``"not_stored"`` says.
    """
    end = raw.find(b":HEADER_END:")
    if not raw.startswith(GRID_MAGIC) or end < 0:
        raise InputError(f"{name}: not a Nanonis .3ds grid (expected 'Grid dim=' … "
                         f"':HEADER_END:')")
    header = {}
    for line in raw[:end].decode("latin-1").splitlines():
        key, sep, value = line.partition("=")
        if sep:
            header[key.strip()] = value.strip().strip('"')
    try:
        dims = re.fullmatch(r"(\d+)\s*x\s*(\d+)", header["Grid dim"])
        nx, ny = (int(dims[1]), int(dims[2])) if dims else (0, 0)  # 0: refused below as damaged
        settings = [float(v) for v in header["Grid settings"].split(";")]
        n_params, n_points = int(header["# Parameters (4 byte)"]), int(header["Points"])
        params = header["Fixed parameters"].split(";") + header["Experiment parameters"].split(";")
        spectra = header["Channels"].split(";")
    except (KeyError, ValueError):
        raise InputError(f"{name}: .3ds header lacks a readable 'Grid dim', 'Grid settings', "
                         f"'# Parameters (4 byte)', 'Points', parameters or 'Channels'; the "
                         f"header is damaged") from None
    start = end + len(b":HEADER_END:") + 2
    per_point = n_params + n_points * len(spectra)
    if len(params) != n_params or len(settings) != 5 or nx < 2 or ny < 2 or n_points < 1:
        raise InputError(f"{name}: '# Parameters (4 byte)' = {n_params} but {len(params)} "
                         f"parameters are named, or 'Grid settings'/'Grid dim' is damaged")
    if len(raw) - start != nx * ny * per_point * 4:
        raise InputError(f"{name}: {nx}×{ny} points of {per_point} float32 need "
                         f"{nx * ny * per_point * 4} bytes after ':HEADER_END:', the file has "
                         f"{len(raw) - start}; the header or file length is damaged")
    if header.get("Experiment size (bytes)") != str(n_points * len(spectra) * 4) or \
            not {"X (m)", "Y (m)", "Z (m)"} <= set(params):
        raise InputError(f"{name}: 'Experiment size (bytes)' is not Points × channels × 4 or "
                         f"the parameters lack 'X (m)', 'Y (m)', 'Z (m)'; the header is damaged "
                         f"or the grid holds no topography (spectra are not read)")
    block = np.frombuffer(raw, ">f4", nx * ny * per_point, start).reshape(ny, nx, per_point)
    xy = block[:, :, [params.index("X (m)"), params.index("Y (m)")]].astype(np.float64)
    z = block[:, :, params.index("Z (m)")].astype(np.float64)
    width, height = settings[2], settings[3]
    pitch = (height / ny, width / nx)
    fast, slow = xy[0, -1] - xy[0, 0], xy[-1, 0] - xy[0, 0]
    steps = np.array([np.hypot(*slow) / (ny - 1), np.hypot(*fast) / (nx - 1)])
    if not (np.isfinite(z).all() and np.isfinite(xy).all()) or \
            not np.allclose(steps, pitch, rtol=1e-3):
        raise InputError(f"{name}: the points' X/Y (m) do not step by 'Grid settings' size / "
                         f"'Grid dim' ({pitch} m), or hold NaN (an unfinished grid); the "
                         f"header or data is damaged")
    # The slow axis turned counter-clockwise from the fast one: the first line is the bottom.
    z = z[::-1] if fast[0] * slow[1] - fast[1] * slow[0] > 0 else z
    check_grid(z, pitch, f"{name} 'Grid settings'")
    meta = {"header": header, "grid_angle_deg": settings[4],
            "not_stored": f"{nx * ny} spectra of {n_points} points in channels "
                          f"{', '.join(spectra)}",
            "instrument": "Nanonis grid spectroscopy", "date": header.get("Date")}
    return [AfmChannel("Z (m)", z, "m", pitch, "unknown", "size/N", quantity="height")], meta
