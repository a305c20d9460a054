"""NT-MDT ``.mdt`` files (Nova / Nova Px): the images of their MDA frames.

Layout (the structure Gwyddion's ``nt-mdt`` module reads and Kaitai's ``nt_mdt.ksy`` describes;
little-endian): a 33-byte file header (signature ``01 B0 93 FF``, the size of the rest, the last
frame's index), then frames back to back, each opening with its size, type, version and date.
Every frame size is checked to tile the file exactly. Frames of type 106 ("MDA", the format of
current Nova software) hold, after a 76-byte head: the title (``"1F:Iprobe"``), an UTF-16 XML
comment with the scan parameters, view, spec and source blocks, and a variable block with the
array header (element count, cell size, dimension and measurand counts) and one calibration per
dimension and measurand (name, unit, bias, scale, index range, data type). The data start at
the file offset ``data offset``, which must be right after the variable block, and hold
(x range × y range) cells of the measurand's type inside the frame.

Values: z = bias + scale × stored value in the measurand's unit (``nA`` here); pitch = the
dimension's scale (µm). The XML's ``scshXSize`` is (N − 1) × that step (3.00083 µm = 255 ×
0.0117680 µm here), the convention Gwyddion also applies (``size/(N-1)``), and it is checked.
As Gwyddion shows MDA images, the first stored line is the bottom: rows are flipped. The
title's ``F``/``B`` (``1F:``, ``1B:``) is the forward (trace) or backward (retrace) pass.
Scanned (type 0), spectroscopy and curve frames are not read (the metadata lists them).
"""

from __future__ import annotations

import re
import struct

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.model import AfmChannel, Direction, check_grid, si_unit
from labflow.io.afm.quantity import quantity_of

MAGIC = b"\x01\xb0\x93\xff"
_TYPES = {-1: "<i1", -2: "<i2", -4: "<i4", -8: "<i8", 1: "<u1", 2: "<u2", 4: "<u4", 8: "<u8",
          -5892: "<f4", -13320: "<f8"}
_KINDS = {0: "scanned", 1: "spectroscopy", 3: "text", 105: "old MDA", 106: "MDA", 107: "palette",
          190: "curves", 201: "curves"}


def _calibration(block: bytes, at: int, where: str) -> tuple[dict, int]:
    """One MDA calibration at ``at`` in the variable block and the offset after it."""
    try:
        total, size, n_name, n_comment, n_unit = struct.unpack_from("<5I", block, at)
        bias, scale = struct.unpack_from("<2d", block, at + 44)
        low, high = struct.unpack_from("<2q", block, at + 60)
        kind, n_author = struct.unpack_from("<iI", block, at + 76)
    except struct.error:
        raise InputError(f"{where}: an MDA calibration runs past its block; the file is "
                         f"damaged") from None
    start = at + 8 + size
    if size < 80 or start + n_name + n_comment + n_unit + n_author > at + total or \
            at + total > len(block):
        raise InputError(f"{where}: MDA calibration lengths ({total}, {size}, …) do not fit "
                         f"its block; the file is damaged")
    text = block[start:start + n_name + n_comment + n_unit]
    cal = {"name": text[:n_name].decode("utf-8", "replace"),
           "unit": text[n_name + n_comment:].decode("utf-8", "replace"),
           "bias": bias, "scale": scale, "count": high - low + 1, "type": kind}
    return cal, at + total


def _mda_image(raw: bytes, start: int, size: int, where: str) -> tuple[AfmChannel, dict]:
    body = start + 22
    try:
        head, total = struct.unpack_from("<2I", raw, body)
        sizes = struct.unpack_from("<8I", raw, body + 44)
    except struct.error:
        raise InputError(f"{where}: MDA frame header is truncated; the file is damaged") from None
    n_title, n_xml, n_view, n_spec, n_source, n_var, data_offset, data_size = sizes
    if head != 76 or head + sum(sizes[:6]) != total or body + total > start + size:
        raise InputError(f"{where}: MDA header blocks ({head} + {sum(sizes[:6])} bytes) do not "
                         f"add up to its stated length {total} inside the frame; the file is "
                         f"damaged")
    title = raw[body + head:body + head + n_title].decode("utf-8", "replace")
    xml = raw[body + head + n_title:body + head + n_title + n_xml].decode("utf-16-le", "replace")
    var_at = body + head + n_title + n_xml + n_view + n_spec + n_source
    block = raw[var_at:var_at + n_var]
    try:
        length, header, count, cell, n_dims, n_meas = struct.unpack_from("<2IQ3I", block, 0)
    except struct.error:
        raise InputError(f"{where}: MDA array header is truncated; the file is damaged") from None
    if length != n_var or n_dims != 2 or n_meas != 1:
        raise InputError(f"{where}: MDA array of {n_dims} dimensions and {n_meas} measurands "
                         f"(block length {length} of {n_var}); only 2-D images of one measurand "
                         f"are read")
    at, cals = 8 + header, []
    for _ in range(3):
        cal, at = _calibration(block, at, where)
        cals.append(cal)
    x_axis, y_axis, z_axis = cals
    dtype = _TYPES.get(z_axis["type"])
    nx, ny = x_axis["count"], y_axis["count"]
    data_at = data_offset
    if dtype is None or np.dtype(dtype).itemsize != cell or nx < 1 or ny < 1 \
            or count != nx * ny or data_size != count * cell or data_at != var_at + n_var \
            or data_at + data_size > start + size:
        raise InputError(f"{where}: MDA data of {nx}×{ny} cells of {cell} bytes (type "
                         f"{z_axis['type']}) at {data_at}..{data_at + data_size} do not match "
                         f"the element count {count} or the frame end {start + size}; the file "
                         f"is damaged")
    values = np.frombuffer(raw, dtype, count, data_at).reshape(ny, nx).astype(np.float64)
    z_factor, z_unit = si_unit(z_axis["unit"])
    data = (z_axis["bias"] + z_axis["scale"] * values)[::-1] * z_factor
    (x_factor, x_unit), (y_factor, y_unit) = si_unit(x_axis["unit"]), si_unit(y_axis["unit"])
    if x_unit != "m" or y_unit != "m":
        raise InputError(f"{where}: MDA axes in {x_axis['unit']!r}/{y_axis['unit']!r}, not "
                         f"lengths; not an image")
    pitch = (abs(y_axis["scale"]) * y_factor, abs(x_axis["scale"]) * x_factor)
    check_grid(data, pitch, f"{where} MDA axis scales")
    fields = dict(re.findall(r"<(\w+)>([^<]*)</\1>", xml))
    for axis, n, step in (("X", nx, pitch[1]), ("Y", ny, pitch[0])):
        stated = fields.get(f"scsh{axis}Size")
        if stated is not None and not np.isclose(float(stated) * 1e-6, (n - 1) * step,
                                                 rtol=1e-6):
            raise InputError(f"{where}: XML scsh{axis}Size = {stated} um but the axis calibration"
                             f" gives ({n} - 1) × {step:g} m; the file is damaged")
    direction: Direction = "trace" if ":" in title and "F" in title.split(":")[0] else \
        "retrace" if ":" in title and "B" in title.split(":")[0] else "unknown"
    signal = title.split(":")[-1]
    channel = AfmChannel(title, data, z_unit, pitch, direction, "size/(N-1)",
                         quantity=quantity_of(signal, z_unit))
    keep = ("Date", "StartTime", "DeviceType", "ScanMode", "Technic", "BuildID", "scshYDir",
            "scshXDir", "scshDirXY", "ID")
    return channel, {"title": title, **{k: fields[k] for k in keep if k in fields}}


def _looks_like_mda(raw: bytes, start: int, size: int) -> bool:
    """Whether a frame's body has the MDA head (76 bytes, block lengths adding up)."""
    if size < 22 + 76:
        return False
    head, total = struct.unpack_from("<2I", raw, start + 22)
    return head == 76 and head + sum(struct.unpack_from("<6I", raw, start + 66)) == total \
        and total <= size - 22


def read(raw: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    """Read the MDA images of an NT-MDT ``.mdt`` file.

    Parameters
    ----------
    raw
        The file's bytes.
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        One channel per MDA image frame (SI units) and per-frame metadata.
    """
    if not raw.startswith(MAGIC) or len(raw) < 33:
        raise InputError(f"{name}: not an NT-MDT .mdt file (expected the signature 01 B0 93 FF)")
    size, last = struct.unpack_from("<I4xH", raw, 4)
    if size + 33 != len(raw):
        raise InputError(f"{name}: the header says {size + 33} bytes, the file has {len(raw)}; "
                         f"it is truncated or damaged")
    channels, frames, at = [], [], 33
    for number in range(last + 1):
        where = f"{name} frame {number}"
        if at + 22 > len(raw):
            raise InputError(f"{where}: starts at byte {at}, beyond the end of the file; the "
                             f"frame sizes are damaged")
        frame_size, kind = struct.unpack_from("<IH", raw, at)
        date = struct.unpack_from("<6H", raw, at + 8)
        if frame_size < 22 or at + frame_size > len(raw):
            raise InputError(f"{where}: size {frame_size} runs past the end of the file; the "
                             f"file is damaged")
        entry = {"type": _KINDS.get(kind, str(kind)),
                 "date": "{:04d}-{:02d}-{:02d} {:02d}:{:02d}:{:02d}".format(*date)}
        if kind == 106:
            channel, meta = _mda_image(raw, at, frame_size, where)
            channels.append(channel)
            entry.update(meta)
        elif _looks_like_mda(raw, at, frame_size):
            raise InputError(f"{where}: laid out as an MDA image frame but typed {kind} "
                             f"({entry['type']}); the frame type is damaged")
        frames.append(entry)
        at += frame_size
    if at != len(raw):
        raise InputError(f"{name}: the {last + 1} frames end at byte {at} of {len(raw)}; the frame "
                         f"count or sizes are damaged")
    if not channels:
        raise InputError(f"{name}: no MDA image frame among its frames "
                         f"({', '.join(f['type'] for f in frames)}); scanned-frame and spectra "
                         f"files are not read")
    images = [f for f in frames if "title" in f]
    meta = {"frames": frames, "date": f"{images[0].get('Date', '')} {images[0].get('StartTime', '')}",
            "instrument": images[0].get("DeviceType"), "scan_mode": images[0].get("ScanMode"),
            "scan_direction": images[0].get("scshYDir")}
    return channels, meta
