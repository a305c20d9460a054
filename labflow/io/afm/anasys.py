"""Anasys / Bruker nanoIR Analysis Studio documents (``.axz``: a gzipped ``.axd`` XML file).

The document (UTF-16 XML in the ``www.anasysinstruments.com`` namespace) holds ``HeightMaps``,
each one image: ``DataChannel`` (``height``, ``deflection``, ``lateral``, ``ringfreqrmsamp``
for the IR amplitude), ``Label`` (``"Height 3"``), ``Size`` X/Y in µm, ``Resolution`` X/Y in
pixels, ``Units`` and ``UnitPrefix`` of the values, ``Tags`` (scan rate, setpoint, mode,
``TraceRetrace``, IR wavenumber …), ``TimeStamp`` and ``SampleBase64``: the values as
little-endian float32, Resolution.Y rows of Resolution.X, whose decoded length must be exactly
X × Y × 4 bytes. Every map is one channel, named by its ``Label``; spectra and other documents
parts are not images and are not stored (the metadata counts them).

Conventions (Anasys's own ``anasys-python-tools``: the array is reshaped to (Y, X) and shown
with its first row at the top over ``Size`` µm): row 0 is the top, no flip; pitch = Size /
Resolution (``size/N``). ``PrimaryTrace`` is the trace, ``PrimaryRetrace`` the retrace.
"""

from __future__ import annotations

import base64
import binascii
import xml.etree.ElementTree as ET
from typing import Any

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.model import AfmChannel, Direction, check_grid, si_unit
from labflow.io.afm.quantity import quantity_of

_NS = "{www.anasysinstruments.com}"


def is_anasys(inner: bytes) -> bool:
    """Whether decompressed bytes are an Analysis Studio document (UTF-16 or UTF-8 XML)."""
    head = inner[:4096]
    text = head.decode("utf-16", "replace") if head.startswith((b"\xff\xfe", b"\xfe\xff")) \
        else head.decode("utf-8", "replace")
    return text.lstrip("\ufeff").startswith("<?xml") and "anasysinstruments.com" in text


def _number(node: ET.Element | None, path: str, where: str) -> float:
    child = node.find(path) if node is not None else None
    try:
        return float(child.text)  # type: ignore[union-attr, arg-type]
    except (AttributeError, TypeError, ValueError):
        raise InputError(f"{where}: field {path.replace(_NS, '')!r} is missing or not a number; "
                         f"the document is damaged") from None


def read(inner: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    """Read every height map of a decompressed Analysis Studio document.

    Parameters
    ----------
    inner
        The XML document's bytes (after gunzip).
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        One channel per ``HeightMap`` (SI units) and the maps' tags as metadata.
    """
    try:
        root = ET.fromstring(inner)
    except ET.ParseError as error:
        raise InputError(f"{name}: the Analysis Studio XML cannot be parsed ({error}); the file "
                         f"is damaged") from None
    maps = root.find(f"{_NS}HeightMaps")
    if maps is None or not len(maps):
        raise InputError(f"{name}: the Analysis Studio document has no HeightMaps; only images "
                         f"are read (spectra are not)")
    channels: list[AfmChannel] = []
    described: list[dict[str, Any]] = []  # each map's label, channel, tags, time and unit
    for number, node in enumerate(maps.findall(f"{_NS}HeightMap")):
        label = node.get("Label") or f"HeightMap {number}"
        where = f"{name} HeightMap {number} ({label!r})"
        nx, ny = (int(_number(node, f"{_NS}Resolution/{_NS}{a}", where)) for a in "XY")
        width, height = (_number(node, f"{_NS}Size/{_NS}{a}", where) * 1e-6 for a in "XY")
        try:
            raw = base64.b64decode(node.findtext(f"{_NS}SampleBase64") or "", validate=True)
        except (binascii.Error, ValueError):
            raise InputError(f"{where}: SampleBase64 is not valid base64; the file is "
                             f"damaged") from None
        if nx < 1 or ny < 1 or len(raw) != nx * ny * 4:
            raise InputError(f"{where}: SampleBase64 holds {len(raw)} bytes, Resolution "
                             f"{nx}×{ny} float32 needs {nx * ny * 4}; the file is damaged")
        written = (node.findtext(f"{_NS}UnitPrefix") or "") + (node.findtext(f"{_NS}Units") or "")
        factor, unit = si_unit(written)
        data = np.frombuffer(raw, "<f4").reshape(ny, nx).astype(np.float64) * factor
        if not np.isfinite(data).all():
            raise InputError(f"{where}: the image holds NaN or infinite values; the file is "
                             f"damaged")
        pitch = (height / ny, width / nx)
        check_grid(data, pitch, f"{where} Size")
        tags = {t.get("Name"): t.get("Value") for t in node.iter(f"{_NS}Tag")}
        trace = tags.get("TraceRetrace") or ""
        direction: Direction = "trace" if trace.endswith("Trace") and "Retrace" not in trace else \
            "retrace" if trace.endswith("Retrace") else "unknown"
        channel_kind = node.get("DataChannel", "")
        channels.append(AfmChannel(label, data, unit, pitch, direction, "size/N",
                                   quantity=quantity_of(f"{channel_kind} {label}", unit)))
        described.append({"label": label, "data_channel": channel_kind, "tags": tags,
                          "time": node.findtext(f"{_NS}TimeStamp"), "unit_as_written": written})
    spectra = root.find(f"{_NS}RenderedSpectra")
    first = described[0]["tags"] if described else {}
    meta = {"maps": described, "date": described[0]["time"] if described else None,
            "instrument": first.get("System"), "setpoint": first.get("Setpoint"),
            "scan_mode": first.get("ScanMode"),
            "not_stored": f"{len(spectra) if spectra is not None else 0} rendered IR spectra"}
    return channels, meta
