r"""Bruker / Veeco / Digital Instruments Nanoscope files (``.spm``, ``.di``, ``.001`` …).

The file opens with a latin-1 text header of ``\*Section`` lines and ``\Key: value`` lines, ended
by ``\*File list end``. Each ``\*Ciao image list`` section describes one image: ``Data offset``
and ``Data length`` (bytes from the start of the file), ``Bytes/pixel`` (2 or 4, little-endian
signed), ``Samps/line`` × ``Number of lines``, ``Scan Size: 10 10 ~m`` (``~`` is µ) and

    \@2:Z scale: V [Sens. Zsens] (0.0050354 V/LSB) 329.995 V

whose last number is the full-scale value for 2**(8·bpp) counts; the bracket names a
sensitivity ``\@Sens. Zsens: V 34.55 nm/V`` in the scanner list. So

    z = raw / 2**(8·bpp) × 329.995 V × 34.55 nm/V     (metres after the unit prefix),

the convention Gwyddion follows ("full scale / 2**(8*bytes per pixel)"). The other convention,
raw × the printed hard scale (V/LSB) × sensitivity, is *not* the same: the hard scale is rounded
(0.005035400 against 329.9950 / 2**16 = 0.0050353241 V in di-3.di, 1.5e-5 relative). Both are
kept in ``instrument_metadata["z_scaling"]`` with the convention applied. A sensitivity without
a unit (phase, amplitude error) leaves z in the value's own unit (``º`` → deg, V).
The first stored line is the bottom of the image; rows are flipped to put the top first.

Checked: no key twice in a section (a damaged ``\*`` line merges two images), every section
that holds image data is an image list the reader knows, ``Data length`` is exactly
``Samps/line × Number of lines × Bytes/pixel``, the data lie after the header (``\Data length``
of the ``\*File list``) and inside the file without overlapping another image, and every
sensitivity a Z scale names is in the header.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from labflow.errors import InputError
from labflow.io.afm.model import AfmChannel, Direction, check_grid, si_unit
from labflow.io.afm.quantity import quantity_of

MAGIC = b"\\*File list"
END = b"\\*File list end"
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_SCALE = re.compile(rf"^V\s*(?:\[(?P<soft>[^\]]*)\])?\s*(?:\((?P<hard>{_NUMBER})\s*[^)]*\))?"
                    rf"\s*(?P<value>{_NUMBER})\s*(?P<unit>\S*)")
_SENS = re.compile(rf"^V\s+(?P<value>{_NUMBER})\s*(?P<unit>\S*)")


_IMAGE_LISTS = ("ciao image list", "afm image list")
CONVENTION = "full scale / 2**(8*bytes per pixel)"


def _sections(header: str, name: str) -> list[tuple[str, dict[str, str]]]:
    """``(section name, {lower-case key: value})`` for each ``\\*`` section, in order."""
    sections: list[tuple[str, dict[str, str]]] = []
    for line in header.splitlines():
        if line.startswith("\\*"):
            sections.append((line[2:].strip().lower(), {}))
        elif line.startswith("\\") and sections:
            key, _, value = line[1:].partition(": ")
            key = key.strip().lower()
            if key in sections[-1][1]:
                raise InputError(f"{name}: key '\\{key}' appears twice in section "
                                 f"'\\*{sections[-1][0]}'; a section line of the header is "
                                 f"damaged")
            sections[-1][1][key] = value.strip()
    for title, fields in sections:
        if "@2:image data" in fields and title not in _IMAGE_LISTS:
            raise InputError(f"{name}: section '\\*{title}' holds an image but is not a "
                             f"'\\*Ciao image list'; the section title is damaged")
    return sections


def _int(image: dict[str, str], key: str, where: str, default: int | None = None) -> int:
    if key not in image and default is not None:
        return default
    try:
        return int(float(image[key]))
    except (KeyError, ValueError):
        raise InputError(f"{where}: field '\\{key}' is missing or not a number "
                         f"({image.get(key)!r}); the header is damaged") from None


def _scan_size(image: dict[str, str], where: str) -> tuple[float, float]:
    """``(height, width)`` of the scan in metres from ``Scan Size: sx [sy] unit``."""
    parts = image.get("scan size", "").split()
    try:
        numbers = [float(p) for p in parts[:-1]]
        factor, unit = si_unit(parts[-1])
    except (ValueError, IndexError):
        numbers, unit = [], ""
    if unit != "m" or len(numbers) not in (1, 2):
        raise InputError(f"{where}: field '\\Scan Size' = {image.get('scan size')!r} is not "
                         f"'<x> [<y>] <length unit>'; the header is damaged")
    return numbers[-1] * factor, numbers[0] * factor


def _z_scale(image: dict[str, str], sens: dict[str, str], where: str) -> tuple[float, str, dict]:
    """Physical value of one count (raw × this) and its SI unit, with the parsed parts."""
    match = _SCALE.match(image.get("@2:z scale", ""))
    if not match:
        raise InputError(f"{where}: field '\\@2:Z scale' = {image.get('@2:z scale')!r} is not "
                         f"'V [sensitivity] (hard scale) value unit'; the header is damaged")
    value_factor, value_unit = si_unit(match["unit"])
    bpp = _int(image, "bytes/pixel", where, 2)
    per_count = float(match["value"]) * value_factor / 2.0 ** (8 * bpp)
    parts = {"z_scale_value": float(match["value"]), "z_scale_unit": match["unit"],
             "hard_scale": float(match["hard"]) if match["hard"] else None,
             "sensitivity_name": match["soft"] or "", "convention": CONVENTION}
    if not match["soft"]:
        return per_count, value_unit, parts
    soft = sens.get(f"@{match['soft']}".lower())
    found = _SENS.match(soft) if soft else None
    if not found:
        raise InputError(f"{where}: its Z scale names the sensitivity '{match['soft']}', which the "
                         f"header lacks or does not give as 'V <number> <unit>' ({soft!r}); the "
                         f"header is damaged")
    numerator, _, denominator = found["unit"].partition("/")
    parts.update(sensitivity=float(found["value"]), sensitivity_unit=found["unit"])
    if not numerator:
        return per_count * float(found["value"]), value_unit, parts
    num_factor, num_unit = si_unit(numerator)
    den_factor, den_unit = si_unit(denominator or value_unit)
    if den_unit != value_unit:
        raise InputError(f"{where}: sensitivity '{match['soft']}' is in {found['unit']} but the "
                         f"Z scale is in {match['unit']}; units do not cancel, file not readable")
    return per_count * float(found["value"]) * num_factor / den_factor, num_unit, parts


def _channel_name(image: dict[str, str]) -> str:
    """The vendor's bracket name (``[ZSensor]``), else the quoted description, else "Image"."""
    field = image.get("@2:image data", "")
    quoted = re.search(r'"([^"]*)"', field)
    bracket = re.search(r"\[([^\]]*)\]", field)
    found = bracket or quoted
    return found.group(1) if found else "Image"


def read(raw: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    """Read every image of a binary Nanoscope file.

    Parameters
    ----------
    raw
        The file's bytes.
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        One channel per ``Ciao image list`` (z in SI: heights in metres, phase in deg), and the
        header sections as metadata.
    """
    end = raw.find(END)
    if not raw.startswith(MAGIC) or end < 0:
        raise InputError(f"{name}: not a binary Nanoscope file (expected a '\\*File list' header "
                         f"ended by '\\*File list end')")
    sections = _sections(raw[:end].decode("latin-1"), name)
    sens: dict[str, str] = {}
    for title, fields in sections:
        if "image list" not in title:
            sens.update({k: v for k, v in fields.items() if k.startswith("@sens.")})
    images = [fields for title, fields in sections if title in _IMAGE_LISTS]
    if not images:
        raise InputError(f"{name}: the Nanoscope header lists no image ('\\*Ciao image list'); "
                         f"force curves and empty files are not read")
    header_bytes = _int(sections[0][1], "data length", f"{name} '\\*File list'", 0)
    if header_bytes and header_bytes < end:
        raise InputError(f"{name}: '\\*File list' gives the header as {header_bytes} bytes but "
                         f"it ends at byte {end}; the header is damaged")
    channels, meta_images = [], []
    extents: list[tuple[int, int]] = []  # (start, stop) bytes of each image's data
    for number, image in enumerate(images):
        where = f"{name} image {number} ({_channel_name(image)!r})"
        nx, ny = _int(image, "samps/line", where), _int(image, "number of lines", where)
        bpp = _int(image, "bytes/pixel", where, 2)
        offset, length = _int(image, "data offset", where), _int(image, "data length", where)
        if bpp not in (2, 4) or nx < 1 or ny < 1 or length != nx * ny * bpp:
            raise InputError(f"{where}: 'Data length' = {length} is not Samps/line × Number of "
                             f"lines × Bytes/pixel = {nx}×{ny}×{bpp}; the header is damaged")
        if offset < max(header_bytes, end) or offset + length > len(raw):
            raise InputError(f"{where}: data at bytes {offset}..{offset + length} lies inside the "
                             f"header or beyond the end of the file ({len(raw)} bytes); the file "
                             f"is truncated or damaged, copy it again from the instrument")
        for other, (start, stop) in enumerate(extents):
            if offset < stop and start < offset + length:
                raise InputError(f"{where}: data at bytes {offset}..{offset + length} overlap "
                                 f"those of image {other} ({start}..{stop}); a 'Data offset' is "
                                 f"damaged")
        extents.append((offset, offset + length))
        per_count, unit, parts = _z_scale(image, sens, where)
        height, width = _scan_size(image, where)
        counts = np.frombuffer(raw, f"<i{bpp}", nx * ny, offset).reshape(ny, nx)[::-1]
        data = counts.astype(np.float64) * per_count
        pitch = (height / ny, width / nx)
        check_grid(data, pitch, f"{where} '\\Scan Size'")
        line = image.get("line direction", "").lower()
        direction: Direction = "trace" if line == "trace" else "retrace" if line == "retrace" else "unknown"
        channels.append(AfmChannel(_channel_name(image), data, unit, pitch, direction, "size/N",
                                   quantity=quantity_of(_channel_name(image))))
        meta_images.append(parts)
    meta = {"sections": [{"section": title, "fields": fields} for title, fields in sections],
            "z_scaling": meta_images}
    return channels, meta


FORCE_MAGIC = b"\\*Force file list"
_IMAGE_SECTION = re.compile(rb"\\\*Ciao image list\r?\n(?:\\[^*][^\n]*\n)*")


def _widen_images(header: bytearray, name: str) -> list[int]:
    r"""Set ``Bytes/pixel`` to 4 in image sections whose ``Data length`` says 4 bytes a pixel.

    Nanoscope 9 force-volume files declare ``\Bytes/pixel: 2`` for the height image but store
    it, like the force curves, as 4-byte integers: ``Data length`` is 4 × ``Samps/line`` ×
    ``Number of lines`` (1024 bytes for 16 × 16 pixels here), the stored words pair into
    smooth 32-bit heights, and only a 2**32 full scale keeps them inside the Z range the
    header's ``Z scale`` allows (a 2**16 one would put them 5× beyond it). The length wins, as
    in PyFMReader; any other mismatch is left for :func:`read` to refuse. Returns the sections
    changed (their numbers).
    """
    changed = []
    for number, match in enumerate(_IMAGE_SECTION.finditer(bytes(header))):
        fields = _sections(match[0].decode("latin-1"), name)[0][1]
        where = f"{name} image {number}"
        pixels = _int(fields, "samps/line", where) * _int(fields, "number of lines", where)
        if fields.get("bytes/pixel") == "2" and _int(fields, "data length", where) == 4 * pixels:
            at = match[0].find(b"\\Bytes/pixel: 2")
            if at >= 0:
                header[match.start() + at:match.start() + at + 15] = b"\\Bytes/pixel: 4"
                changed.append(number)
    return changed


def read_force_volume(raw: bytes, name: str) -> tuple[list[AfmChannel], dict]:
    r"""Read the height image of a Nanoscope force-volume file (``\*Force file list``).

    A force-volume file has the layout of an image file: the same header sections, one
    ``\*Ciao force image list`` describing the force curves (one per pixel, extend and
    retract) and a ``\*Ciao image list`` holding the height image recorded at the same time.
    The height image is read as in :func:`read`; the force curves are not stored (the
    metadata's ``"not_stored"`` says how many), but their block must lie inside the file and
    not overlap the image.

    Parameters
    ----------
    raw
        The file's bytes.
    name
        File name, for messages.

    Returns
    -------
    tuple of (list of AfmChannel, dict)
        The image channels (the height map) and the header, as :func:`read` gives them.
    """
    if not raw.startswith(FORCE_MAGIC):
        raise InputError(f"{name}: not a Nanoscope force-volume file (expected '\\*Force file "
                         f"list')")
    # The first line is renamed to the image-file title of the same length, so every offset
    # in the header still points at the same bytes.
    patched = bytearray(MAGIC.ljust(len(FORCE_MAGIC)) + raw[len(FORCE_MAGIC):])
    widened = _widen_images(patched, name)
    channels, meta = read(bytes(patched), name)
    meta["bytes_per_pixel_from_data_length"] = widened
    channels = [ch if ch.quantity != "unknown" else
                dataclasses.replace(ch, quantity=quantity_of(ch.name, ch.z_unit))
                for ch in channels]
    sections = [(s["section"], s["fields"]) for s in meta["sections"]]
    curves = [fields for title, fields in sections if title == "ciao force image list"]
    if len(curves) != 1:
        raise InputError(f"{name}: a force-volume header must list one '\\*Ciao force image "
                         f"list', it lists {len(curves)}; the header is damaged")
    offset = _int(curves[0], "data offset", f"{name} force curves")
    length = _int(curves[0], "data length", f"{name} force curves")
    images = [(_int(f, "data offset", name), _int(f, "data length", name))
              for title, f in sections if title == "ciao image list"]
    if offset < 0 or length < 1 or offset + length > len(raw) or any(
            offset < start + size and start < offset + length for start, size in images):
        raise InputError(f"{name}: the force curves at bytes {offset}..{offset + length} lie "
                         f"outside the file ({len(raw)} bytes) or overlap the height image; the "
                         f"header is damaged")
    first = dict(kv for _, fields in sections for kv in fields.items())
    meta.update(date=sections[0][1].get("date"), instrument=first.get("microscope"),
                operating_mode=first.get("operating mode"))
    samples = curves[0].get("samps/line", "?")
    meta["not_stored"] = (f"force curves ({length} bytes, one per pixel, {samples} samples "
                          f"extend/retract) are not stored; only the height image is")
    return channels, meta
