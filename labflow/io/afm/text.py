"""Text height maps: Gwyddion ASCII export, gridded XYZ columns and plain matrices.

* Gwyddion ASCII export: ``# Width: 12.34 µm``, ``# Height: …``, ``# Value units: m`` comment
  lines, then one image row per line. The extent spans N pixels (``"size/N"``).
* XYZ: three columns x, y, z on a complete regular grid (any order). The coordinates carry no
  unit, so the caller gives the pitch; z is taken as metres.
* Matrix: one image row per line, whitespace or comma separated; z is taken as metres and the
  caller gives the pitch (the raw litho scans are of this kind, gzip-compressed).

Values are SI on input (metres), as labflow's own exports write them.
"""

from __future__ import annotations

import io
import re

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.model import AfmChannel, check_grid, si_unit

_LENGTH = re.compile(r"^\s*([-+0-9.eE]+)\s*(\S*)\s*$")


def _table(text: str, name: str) -> np.ndarray:
    """Parse the non-comment lines of ``text`` into a 2-D float64 array (rows × columns)."""
    text = text.replace(",", " ")
    if not any(line.strip() and not line.lstrip().startswith("#") for line in text.splitlines()):
        raise InputError(f"{name}: no numeric rows found; expected a text table of heights")
    try:
        return np.loadtxt(io.StringIO(text), comments="#", ndmin=2)
    except ValueError as error:
        reason = str(error).split(";")[0].rstrip(".")
        raise InputError(f"{name}: {reason} (rows counted from 0 after comments); expected a "
                         f"numeric height table with rows of equal length") from None


def _header(text: str) -> dict[str, str]:
    """``# Key: value`` comment lines as a dict."""
    fields = {}
    for line in text.splitlines():
        if line.startswith("#"):
            key, sep, value = line[1:].partition(":")
            if sep:
                fields[key.strip()] = value.strip()
    return fields


def _length(header: dict[str, str], key: str, name: str) -> float:
    match = _LENGTH.match(header.get(key, ""))
    factor, unit = si_unit(match.group(2)) if match else (1.0, "")
    if not match or unit != "m":
        raise InputError(f"{name}: header field '# {key}:' = {header.get(key)!r} is not a length "
                         f"such as '12.3 µm'; fix the header or export the file again")
    try:
        return float(match.group(1)) * factor
    except ValueError:
        raise InputError(f"{name}: header field '# {key}:' = {header[key]!r} is not a number; "
                         f"fix the header or export the file again") from None


def is_gwyddion_ascii(text: str) -> bool:
    """Whether ``text`` starts with a Gwyddion ASCII export header (``# Width:`` line)."""
    head = text[:4096]
    return text.startswith("#") and "Width:" in head and "Height:" in head


def read_gwyddion_ascii(text: str, name: str) -> tuple[list[AfmChannel], dict]:
    """Read a Gwyddion ASCII export; pitch = Width/columns, Height/rows (``"size/N"``)."""
    header = _header(text)
    data = _table(text, name)
    pitch = (_length(header, "Height", name) / data.shape[0],
             _length(header, "Width", name) / data.shape[1])
    factor, unit = si_unit(header.get("Value units", "m"))
    check_grid(data, pitch, f"{name} (# Width/# Height)")
    channel = AfmChannel(header.get("Channel", "Data"), data * factor, unit, pitch, "unknown",
                         "size/N")
    return [channel], {"header": header}


def _grid_index(values: np.ndarray) -> tuple[np.ndarray, int] | None:
    """Index of each value on a uniform axis, and the axis length; ``None`` if not uniform."""
    axis = np.unique(values)
    if axis.size < 2:
        return None
    steps = np.diff(axis)
    if np.ptp(steps) > 1e-6 * steps.mean():
        return None
    return np.searchsorted(axis, values), axis.size


def xyz_grid(table: np.ndarray) -> np.ndarray | None:
    """The z image of a three-column table whose x, y fill a regular grid, else ``None``."""
    if table.shape[1] != 3 or table.shape[0] < 4 or not np.isfinite(table[:, :2]).all():
        return None
    cols, rows = _grid_index(table[:, 0]), _grid_index(table[:, 1])
    if cols is None or rows is None or cols[1] * rows[1] != table.shape[0]:
        return None
    flat = rows[0] * cols[1] + cols[0]
    if np.unique(flat).size != flat.size:
        return None
    image = np.empty(rows[1] * cols[1])
    image[flat] = table[:, 2]
    return image.reshape(rows[1], cols[1])


def read_table(text: str, name: str) -> tuple[list[AfmChannel], dict, str]:
    """Read gridded XYZ or a plain matrix; returns channels, metadata and the format name.

    The channel has no pitch (``None``): the dispatcher takes it from the caller.
    """
    table = _table(text, name)
    image = xyz_grid(table)
    fmt = "matrix" if image is None else "xyz"
    data = table if image is None else image
    check_grid(data, None, name)
    return [AfmChannel("Height", data, "m", None, "unknown", "size/N")], {}, fmt
