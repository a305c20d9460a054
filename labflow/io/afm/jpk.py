"""JPK Instruments (Bruker) NanoWizard images: ``.jpk`` / ``.jpk-qi-image`` TIFFs and ``.h5-jpk``.

**TIFF** (tags from JPK's ``jpk.h`` as published with Gwyddion's ``jpkscan`` module): the first
directory is a thumbnail carrying the scan: grid origin 0x8040/0x8041 (32832/32833), lengths
0x8042/0x8043 (uLength × vLength, metres), pixels 0x8046/0x8047 (iLength × jLength), reflect
0x8045, start date 0x8003, feedback mode 0x8030 and setpoint 0x8033, slow-axis motion 0x804B.
Each further directory is one channel (32-bit or 16-bit grey): name 0x8050, retrace flag 0x8051,
fancy name 0x8052, the number of calibration slots 0x8080 and the default slot's name 0x8081.
Slot ``n`` has its tags at 0x8090 + 0x30·n: name, type, parent; encoder (the stored integer
type, ``SignedInteger`` …) at +0x11, unit +0x12, scaling type +0x13 and the ``LinearScaling``
multiplier/offset +0x14/+0x15. Each slot's scaling maps the *stored integer* to that slot
directly (as Gwyddion applies the default slot): the ``volts`` slot of a height channel maps
±2**31 onto 0..100 V, and chaining it into the ``nominal`` slot would give heights of 1e-13 m.
The value stored is the default slot's (JPK Data Processing shows that one).

**HDF5** (``.h5-jpk``, JPK SPM 8 "JPK SCAN" format 3.0): ``Measurement_000`` holds the grid
(``position-pattern.grid.*``) and one group per channel whose dataset is pixels × frames of
``encoder.type`` integers. Here each conversion is relative: ``encoder.scaling`` maps the
integer to the base slot (volts), and each ``conversion.<slot>.scaling`` maps its
``base-calibration-slot``'s value on, up to ``conversions.default``. Every frame of the time
series is stored as its own channel (``"Height (retrace) frame 2"``); ``Position_Indices`` must
be the raster the grid declares and ``Position_Values`` must step by the grid length / pixels.

Orientation: the first stored line is the bottom of the image unless the grid is reflected
(Gwyddion's convention; the HDF5 positions confirm it, y grows with the stored row), so rows are
flipped to put the top first. Pitch: uLength / iLength (``size/N``, the HDF5 positions step by
exactly that). Channel names: the fancy name (or, for a QI fit result, the algorithm's fancy
name such as ``"Ref. Force Height at 40%"``) and ``(trace)``/``(retrace)``.
"""

from __future__ import annotations

import io
import math
import re
import struct

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.library import decoding
from labflow.io.afm.model import AfmChannel, Direction, check_grid
from labflow.io.afm.quantity import quantity_of

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_ULENGTH, _VLENGTH, _ILENGTH, _JLENGTH, _REFLECT = 0x8042, 0x8043, 0x8046, 0x8047, 0x8045
_NAME, _RETRACE, _FANCY, _DESCRIPTION, _SLOTS, _DEFAULT = (0x8050, 0x8051, 0x8052, 0x8053,
                                                            0x8080, 0x8081)
_ENCODERS = {"SignedInteger": "int32", "UnsignedInteger": "uint32", "SignedShort": "int16",
             "UnsignedShort": "uint16",
             "signedinteger": "int32", "unsignedinteger": "uint32", "signedshort": "int16",
             "unsignedshort": "uint16"}


def _tiff_pages(raw: bytes, name: str) -> list[dict]:
    """``[{tag: value, "array": ndarray | None}]`` per directory.

    Every strip lies inside the file, and no two of the directories, tag values (over 4 bytes)
    and strips overlap: TIFF has no checksum, so a damaged offset is caught here or not at all.
    """
    import tifffile

    pages, spans = [], []
    with decoding(name, "TIFF structure", "tifffile"), tifffile.TiffFile(io.BytesIO(raw)) as tif:
        for number, page in enumerate(tif.pages):
            tags = {tag.code: tag.value for tag in page.tags.values()}
            offsets, counts = page.dataoffsets, page.databytecounts
            if any(o < 0 or c < 0 or o + c > len(raw) for o, c in zip(offsets, counts)):
                raise InputError(f"{name}: TIFF directory {number} has image strips beyond the "
                                 f"end of the file ({len(raw)} bytes); the file is truncated")
            entries = struct.unpack_from(tif.byteorder + "H", raw, page.offset)[0]
            spans += [(page.offset, 6 + 12 * entries, f"directory {number}")]
            spans += [(t.valueoffset, t.valuebytecount, f"tag {t.code} of directory {number}")
                      for t in page.tags.values() if t.valuebytecount > 4]
            spans += [(o, c, f"strip of directory {number}") for o, c in zip(offsets, counts)]
            grey = tags.get(262) in (0, 1) and page.dtype is not None and page.dtype.itemsize > 1
            if grey and sum(counts) != page.shape[0] * page.shape[1] * page.dtype.itemsize:
                raise InputError(f"{name}: TIFF directory {number} strips hold {sum(counts)} "
                                 f"bytes, not {page.shape[0]}×{page.shape[1]} "
                                 f"{page.dtype} values; the file is damaged")
            tags["array"] = page.asarray() if grey else None
            pages.append(tags)
    spans.sort()
    for (start, size, what), (after, _, other) in zip(spans, spans[1:]):
        if after < start + size:
            raise InputError(f"{name}: TIFF {what} (bytes {start}..{start + size}) overlaps "
                             f"{other} at byte {after}; an offset in the file is damaged")
    return pages


def is_jpk_tiff(raw: bytes, name: str) -> bool:
    """Whether a TIFF carries JPK's grid tags (0x8042 uLength in its first directory)."""
    import tifffile

    with decoding(name, "TIFF structure", "tifffile"), tifffile.TiffFile(io.BytesIO(raw)) as tif:
        return bool(tif.pages) and _ULENGTH in tif.pages[0].tags


def _slot_scaling(tags: dict, where: str) -> tuple[float, float, str, str]:
    """Multiplier, offset, unit and encoder of the default slot of a TIFF channel."""
    default, count = tags.get(_DEFAULT), tags.get(_SLOTS)
    if not isinstance(default, str) or not isinstance(count, int) or not 0 < count < 64:
        raise InputError(f"{where}: tags 0x8080 (slots) = {count!r} / 0x8081 (default slot) = "
                         f"{default!r} are missing or invalid; the file is damaged")
    for n in range(count):
        base = 0x8090 + 0x30 * n
        if tags.get(base) == default:
            kind, multiplier, offset = tags.get(base + 0x13), tags.get(base + 0x14), tags.get(
                base + 0x15)
            if kind != "LinearScaling" or not (isinstance(multiplier, float) and isinstance(offset, float)
                                               and np.isfinite([multiplier, offset]).all()):
                raise InputError(f"{where}: default slot {default!r} has scaling {kind!r} "
                                 f"({multiplier!r}, {offset!r}); only finite LinearScaling is "
                                 f"read")
            unit, encoder = tags.get(base + 0x12, ""), tags.get(base + 0x11)
            if not isinstance(unit, str) or not isinstance(encoder, str):
                raise InputError(f"{where}: default slot {default!r} unit / encoder tags are "
                                 f"{unit!r} / {encoder!r}, not text; the file is damaged")
            return multiplier, offset, unit, encoder
    raise InputError(f"{where}: default slot {default!r} is not among its {count} slots; the "
                     f"file is damaged")


def _name(tags: dict, where: str) -> str:
    if not all(isinstance(tags.get(code, ""), str) for code in (_NAME, _FANCY, _DESCRIPTION)):
        raise InputError(f"{where}: channel name tags 0x8050/0x8052/0x8053 are not text; the "
                         f"file is damaged")
    description = tags.get(_DESCRIPTION, "")
    found = re.search(r"^algorithm\.object-name\.fancy-name : (.+)$",
                      description if isinstance(description, str) else "", re.M)
    return found[1].strip() if found else str(tags.get(_FANCY) or tags.get(_NAME) or "channel")


def read_tiff(raw: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    """Read every channel of a JPK image or QI-image TIFF.

    Parameters
    ----------
    raw
        The file's bytes.
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        One channel per data directory, in its default slot's SI unit, and the scan metadata.
    """
    pages = _tiff_pages(raw, name)
    head = pages[0]
    try:
        width, height = abs(float(head[_ULENGTH])), abs(float(head[_VLENGTH]))
        nx, ny = int(head[_ILENGTH]), int(head[_JLENGTH])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{name}: JPK grid tags 0x8042/0x8043 (size) or 0x8046/0x8047 (pixels) "
                         f"missing from the first TIFF directory; the file is damaged") from None
    channels = []
    for number, tags in enumerate(pages[1:], 1):
        array = tags["array"]
        if array is None or _DEFAULT not in tags:
            continue
        where = f"{name} TIFF directory {number}"
        if array.shape != (ny, nx):
            raise InputError(f"{where}: image of {array.shape[0]}×{array.shape[1]} pixels but "
                             f"the grid (0x8046/0x8047) declares {ny}×{nx}; the file is damaged")
        multiplier, offset, unit, encoder = _slot_scaling(tags, where)
        if _ENCODERS.get(encoder, "") != array.dtype.name:
            raise InputError(f"{where}: default slot encodes {encoder!r} but the image holds "
                             f"{array.dtype}; the file is damaged")
        data = array.astype(np.float64) * multiplier + offset
        data = data if head.get(_REFLECT) else data[::-1]
        pitch = (height / ny, width / nx)
        check_grid(data, pitch, f"{name} JPK grid 0x8042/0x8043")
        retrace = bool(tags.get(_RETRACE))
        direction: Direction = "retrace" if retrace else "trace"
        channels.append(AfmChannel(f"{_name(tags, where)} ({direction})", data, unit, pitch,
                                   direction, "size/N",
                                   quantity=quantity_of(str(tags.get(_NAME, "")), unit)))
    if not channels:
        raise InputError(f"{name}: the JPK TIFF has no channel directories (only a thumbnail)")
    meta = {"date": head.get(0x8003), "instrument": f"JPK SPM {head.get(0x8000, '')}".strip(),
            "feedback_mode": head.get(0x8030), "setpoint": head.get(0x8033),
            "scan_direction": head.get(0x804B), "grid_origin_m": [head.get(0x8040),
                                                                  head.get(0x8041)],
            "grid_angle_rad": head.get(0x8044), "sample": head.get(0x8004)}
    return channels, meta


def _text(value: object) -> str:
    return value.decode("utf-8", "replace") if isinstance(value, bytes) else str(value)


def _linear(attrs, key: str, where: str) -> tuple[float, float, str]:
    """Multiplier, offset and unit of the scaling ``<key>.scaling.*``; only linear ones are read."""
    kind = _text(attrs.get(f"{key}.scaling.type", "linear"))
    style = _text(attrs.get(f"{key}.scaling.style", "offsetmultiplier"))
    if kind != "linear" or style != "offsetmultiplier":
        raise InputError(f"{where}: {key} has a {kind} ({style}) scaling; labflow reads only linear "
                         f"offset-multiplier scalings")
    try:
        multiplier = float(attrs[f"{key}.scaling.multiplier"])
        offset = float(attrs[f"{key}.scaling.offset"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{where}: {key} scaling lacks a numeric multiplier or offset; the file is "
                         f"damaged") from None
    if not (np.isfinite(multiplier) and np.isfinite(offset)):
        raise InputError(f"{where}: {key} scaling is not finite; the file is damaged")
    return multiplier, offset, _text(attrs.get(f"{key}.scaling.unit.unit", ""))


def _conversion(attrs, where: str) -> tuple[float, float, str]:
    """Multiplier, offset and unit from the stored integer to ``conversions.default``.

    The encoder's scaling (integer to the base slot) is followed by each slot's scaling on the way
    up to the default slot. Where the file also states the composed scaling (``net-encoder``),
    the two must agree (to 1e-9 in the multiplier and a thousandth of a count in the offset).
    """
    steps: list[tuple[float, float, str]] = []  # (multiplier, offset, unit) of each calibration slot
    slot, base = _text(attrs.get("conversions.default", "")), _text(attrs.get("conversions.base", ""))
    while slot != base:
        key = f"conversion.{slot}"
        if len(steps) > 16 or f"{key}.scaling.multiplier" not in attrs:
            raise InputError(f"{where}: calibration slot {slot!r} has no scaling on the way to "
                             f"the base slot {base!r}; the file is damaged")
        steps.append(_linear(attrs, key, where))
        slot = _text(attrs.get(f"{key}.base-calibration-slot", ""))
    multiplier, offset, unit = _linear(attrs, "encoder", where)
    for m, o, u in reversed(steps):
        multiplier, offset, unit = multiplier * m, offset * m + o, u
    if "net-encoder.scaling.multiplier" in attrs:
        net_m, net_o, net_unit = _linear(attrs, "net-encoder", where)
        if (net_unit != unit or not math.isclose(net_m, multiplier, rel_tol=1e-9)
                or abs(net_o - offset) > 1e-3 * abs(multiplier)):
            raise InputError(f"{where}: its calibration slots scale a count by {multiplier:.6g} "
                             f"{unit} + {offset:.6g} {unit}, but its net-encoder says {net_m:.6g} "
                             f"{net_unit} + {net_o:.6g} {net_unit}; the file is damaged")
    return multiplier, offset, unit


def read_hdf5(raw: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    """Read every frame of every channel of a JPK HDF5 (``.h5-jpk``) time series.

    Parameters
    ----------
    raw
        The file's bytes.
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        Channels ``"<fancy name> (<trace|retrace>) frame <k>"`` in the default slot's unit, and
        the measurement's metadata (frame start times in ms since 1970).
    """
    import h5py

    with decoding(name, "HDF5 structure", "h5py"), h5py.File(io.BytesIO(raw), "r") as h5:
        if _text(h5.attrs.get("file-format-info", "")) != "JPK SCAN" or "Measurement_000" \
                not in h5:
            raise InputError(f"{name}: an HDF5 file that is not a JPK scan (file-format-info "
                             f"{_text(h5.attrs.get('file-format-info', ''))!r}); not AFM data "
                             f"labflow reads")
        m = h5["Measurement_000"]
        attrs = m.attrs
        try:
            nx, ny = int(attrs["position-pattern.grid.ilength"]), int(
                attrs["position-pattern.grid.jlength"])
            width, height = float(attrs["position-pattern.grid.ulength"]), float(
                attrs["position-pattern.grid.vlength"])
            indices, positions = m["Position_Indices"][()], m["Position_Values"][()]
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{name}: Measurement_000 lacks position-pattern.grid.* or "
                             f"Position_Indices/Values; the file is damaged") from None
        raster = np.stack(np.meshgrid(np.arange(nx), np.arange(ny)), -1).reshape(-1, 2)
        pitch = (height / ny, width / nx)
        if nx < 2 or ny < 2 or indices.shape != raster.shape or \
                not np.array_equal(indices, raster) or positions.shape != raster.shape:
            raise InputError(f"{name}: Position_Indices is not the {ny}×{nx} raster the grid "
                             f"declares; the file is damaged")
        grid = positions.reshape(ny, nx, 2)
        steps = (np.diff(grid[:, 0, 1]), np.diff(grid[0, :, 0]))
        if not all(np.allclose(s, p, rtol=1e-6) for s, p in zip(steps, pitch)):
            raise InputError(f"{name}: Position_Values do not step by the grid length / pixels "
                             f"({pitch} m); the file is damaged")
        channels = []
        for key in sorted(k for k in m if k.startswith("Channel_")):
            group, where = m[key], f"{name} {key}"
            datasets = [d for d in group.values()
                        if isinstance(d, h5py.Dataset) and d.name.split("/")[-1] != "thumbnail"]
            if len(datasets) != 1 or datasets[0].ndim != 2 or datasets[0].shape[0] != nx * ny:
                raise InputError(f"{where}: expected one dataset of {nx * ny} pixels × frames; "
                                 f"the file is damaged")
            values = datasets[0][()]
            if _ENCODERS.get(_text(group.attrs.get("encoder.type", ""))) != values.dtype.name:
                raise InputError(f"{where}: encoder.type {_text(group.attrs.get('encoder.type'))!r}"
                                 f" does not match the stored {values.dtype}; the file is damaged")
            multiplier, offset, unit = _conversion(group.attrs, where)
            fancy = _text(group.attrs.get("channel.fancy-name", key))
            retrace = _text(group.attrs.get("retrace", "false")) == "true"
            direction: Direction = "retrace" if retrace else "trace"
            quantity = quantity_of(_text(group.attrs.get("channel.name", "")), unit)
            for frame in range(values.shape[1]):
                data = values[:, frame].reshape(ny, nx).astype(np.float64) * multiplier + offset
                data = data[::-1] if steps[0].mean() > 0 else data
                check_grid(data, pitch, f"{name} position-pattern.grid")
                channels.append(AfmChannel(f"{fancy} ({direction}) frame {frame}", data, unit,
                                           pitch, direction, "size/N", quantity=quantity))
        meta_data = m.get("meta-data")
        starts = meta_data["start-times"][()].ravel().tolist() if meta_data is not None \
            and "start-times" in meta_data else []
        meta = {"date": _text(attrs.get("start-time", "")),
                "instrument": _text(attrs.get("description.instrument", "")),
                "setpoint": float(attrs.get(
                    "feedback-settings.setpoint-feedback-settings.relative-setpoint", np.nan)),
                "scan_direction": _text(attrs.get("motion", "")),
                "frames": int(values.shape[1]) if channels else 0, "frame_start_ms": starts,
                "feedback_mode": _text(attrs.get("feedback-mode.name", ""))}
    if not channels:
        raise InputError(f"{name}: the JPK HDF5 file holds no channel groups")
    return channels, meta
