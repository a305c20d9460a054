"""Park Systems TIFF (``.tiff``): a preview TIFF whose private tags hold the measurement.

Tags: 50432 magic ``0x0E031301``, 50433 version (``0x01000001`` or ``0x01000002``), 50434 the
data (int16 in version 1; version 2 names int16, int32 or float32 in the header), 50435 the
binary header (little-endian): image type, source name (32 UTF-16 chars), image mode, pixel
counts, scan size in µm, data gain, scale and offset, z unit. Physical value:

    z = gain × (scale × raw + offset)   in the header's z unit (µm when empty).

The first stored line is the bottom of the image; rows are flipped to put the top first. The file's
own preview (the instrument software's rendering, top line first) agrees: for the scan-down
(``scan_up = 0``) file in the test data the flipped heights correlate with it at 0.995, unflipped at
0.04. Scan-up files are read the same way; no file here shows whether they store the other order.
The data and header tags must lie inside the file without overlapping the IFD, another tag's
value or an image strip, and the data must be exactly the declared pixel count.
"""

from __future__ import annotations

import io
import struct

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.library import decoding
from labflow.io.afm.model import AfmChannel, Direction, check_grid, si_unit
from labflow.io.afm.quantity import quantity_of

MAGIC = 0x0E031301
_TAG_MAGIC, _TAG_VERSION, _TAG_DATA, _TAG_HEADER = 50432, 50433, 50434, 50435
# (name, struct code or number of UTF-16 characters) in the order the header stores them.
_FIELDS = [
    ("image_type", "I"), ("source_name", 32), ("image_mode", 8), ("lpf_strength", "d"),
    ("auto_flatten", "I"), ("ac_track", "I"), ("nx", "I"), ("ny", "I"), ("angle_deg", "d"),
    ("sine_scan", "I"), ("overscan_rate", "d"), ("forward", "I"), ("scan_up", "I"),
    ("swap_xy", "I"), ("width_um", "d"), ("height_um", "d"), ("x_offset_um", "d"),
    ("y_offset_um", "d"), ("scan_rate_hz", "d"), ("set_point", "d"), ("set_point_unit", 8),
    ("tip_bias_v", "d"), ("sample_bias_v", "d"), ("data_gain", "d"), ("data_scale", "d"),
    ("data_offset", "d"), ("z_unit", 8), ("data_min", "i"), ("data_max", "i"),
    ("data_avg", "i"), ("compression", "I"), ("log_scale", "I"), ("square", "I"),
]
_V2_FIELDS = [("servo_gain", "d"), ("scanner_range", "d"), ("xy_voltage_mode", 8),
              ("z_voltage_mode", 8), ("xy_servo_mode", 8), ("data_type", "I")]
_DTYPES = {0: "<i2", 1: "<i4", 2: "<f4"}


def _unpack(buffer: bytes, fields: list, offset: int) -> tuple[dict, int]:
    values = {}
    for key, code in fields:
        if isinstance(code, int):
            values[key] = buffer[offset:offset + 2 * code].decode("utf-16-le", "replace")
            values[key] = values[key].split("\x00")[0]
            offset += 2 * code
        else:
            values[key] = struct.unpack_from("<" + code, buffer, offset)[0]
            offset += struct.calcsize(code)
    return values, offset


def _tags(raw: bytes, name: str) -> tuple[dict[int, object], dict[object, tuple[int, int]]]:
    """Tag values of the first page, and the byte extent ``(start, stop)`` of everything in the
    file: the TIFF header, the IFD, each tag's out-of-line value and each image strip."""
    import tifffile

    with decoding(name, "TIFF structure", "tifffile"), tifffile.TiffFile(io.BytesIO(raw)) as tif:
        page = tif.pages[0]
        tags = {tag.code: tag.value for tag in page.tags.values()}
        extents: dict[object, tuple[int, int]] = {
            "TIFF header": (0, 8), "IFD": (page.offset, page.offset + 2 + 12 * len(page.tags) + 4)}
        extents.update({tag.code: (tag.valueoffset, tag.valueoffset + tag.valuebytecount)
                        for tag in page.tags.values() if tag.valuebytecount > 4})
        extents.update({f"strip {k}": (int(o), int(o) + int(n)) for k, (o, n) in
                        enumerate(zip(page.dataoffsets, page.databytecounts))})
    return tags, extents


def _check_extent(extents: dict[object, tuple[int, int]], code: int, size: int, name: str) -> None:
    """Refuse a tag whose value runs past the file's end or overlaps anything else in the file."""
    start, stop = extents.get(code, (0, 0))
    if stop > size:
        raise InputError(f"{name}: Park TIFF tag {code} claims bytes {start}..{stop} but the file "
                         f"has {size}; the file is truncated or its tag is damaged")
    for other, (a, b) in extents.items():
        if other != code and a < stop and start < b:
            what = f"tag {other}" if isinstance(other, int) else str(other)
            raise InputError(f"{name}: Park TIFF tag {code} (bytes {start}..{stop}) overlaps "
                             f"{what} (bytes {a}..{b}); the tag's offset or count is damaged")


def read(raw: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    """Read a Park Systems TIFF.

    Parameters
    ----------
    raw
        The file's bytes.
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        One channel (z in SI, pitch = scan size / N) and the decoded header as metadata.
    """
    tags, extents = _tags(raw, name)
    if tags.get(_TAG_MAGIC) != MAGIC:
        raise InputError(f"{name}: a TIFF without the Park Systems tag 50432 = 0x0E031301; "
                         f"plain image TIFFs are not AFM data")
    version, header, data = tags.get(_TAG_VERSION), tags.get(_TAG_HEADER), tags.get(_TAG_DATA)
    if version not in (0x01000001, 0x01000002) or not isinstance(header, bytes) \
            or not isinstance(data, bytes):
        raise InputError(f"{name}: Park TIFF tags 50433 (version {version!r}), 50434 (data) or "
                         f"50435 (header) missing or of unknown version; the file is damaged")
    for code in (_TAG_DATA, _TAG_HEADER):
        _check_extent(extents, code, len(raw), name)
    try:
        fields, end = _unpack(header, _FIELDS, 0)
        fields.update(_unpack(header, _V2_FIELDS, end)[0] if version == 0x01000002
                      else {"data_type": 0})
    except struct.error:
        raise InputError(f"{name}: Park header (tag 50435) is {len(header)} bytes, too short for "
                         f"its fields; the file is damaged") from None
    nx, ny, dtype = fields["nx"], fields["ny"], _DTYPES.get(fields["data_type"])
    if fields["image_type"] != 0 or dtype is None:
        raise InputError(f"{name}: Park header (tag 50435) has image type "
                         f"{fields['image_type']} / data type {fields['data_type']}; only 2-D "
                         f"images of int16, int32 or float32 are read")
    if nx < 1 or ny < 1 or len(data) != nx * ny * np.dtype(dtype).itemsize:
        raise InputError(f"{name}: Park data (tag 50434) has {len(data)} bytes, not the "
                         f"{nx * ny * np.dtype(dtype).itemsize} of {ny}×{nx} {dtype} values the "
                         f"header (tag 50435) declares; the file is damaged")
    factor, unit = si_unit(fields["z_unit"] or "um")
    scale = fields["data_scale"] or 1.0
    counts = np.frombuffer(data, dtype, nx * ny).reshape(ny, nx)[::-1].astype(np.float64)
    z = factor * fields["data_gain"] * (scale * counts + fields["data_offset"])
    pitch = (fields["height_um"] * 1e-6 / ny, fields["width_um"] * 1e-6 / nx)
    check_grid(z, pitch, f"{name} Park header scan size")
    direction: Direction = "trace" if fields["forward"] else "retrace"
    origin = (fields["y_offset_um"] * 1e-6, fields["x_offset_um"] * 1e-6)
    channel = AfmChannel(fields["source_name"] or "Height", z, unit, pitch, direction, "size/N",
                         origin, quantity=quantity_of(fields["source_name"]))
    return [channel], {"header": fields, "version": version}
