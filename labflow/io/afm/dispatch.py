"""Choose the reader for an AFM file by its magic bytes and extension, and finish the result.

Detection order: magic bytes first (``GWYP``/``GWYO``, ``Gwyddion Simple Field``,
``\\*File list``, ``\\*Force file list``, NT-MDT, Seiko, WSxM, Nanonis, PicoView, TIFF (JPK's
grid tag before Park's), HDF5 (JPK), ``[DataSet]``, gzip (Anasys XML or text)), then the
extension (``.ibw``, text). The caller's ``pitch`` fills in files without lateral calibration
(matrix and XYZ text, unit-less ``.gwy`` or ``.ibw``); for a file that has its own pitch a
differing ``pitch`` is refused, naming both.
"""

from __future__ import annotations

import dataclasses
import difflib
import gzip
import hashlib
import math
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from labflow.errors import InputError
from labflow.io.afm import (
    agilent_mi,
    anasys,
    gsf,
    gwy,
    igor,
    jpk,
    nanonis,
    nanoscope,
    nanosurf,
    ntmdt,
    park,
    seiko,
    text,
    wsxm,
)
from labflow.io.afm.model import AfmChannel, AfmFile, si_unit
from labflow.validate import check_pitch

TEXT_SUFFIXES = {".txt", ".asc", ".csv", ".dat", ".xyz"}
NANOSCOPE_SUFFIXES = {".di", ".spm"}
# The readers of issue 16: each extension and the start its content must have.
MORE_MAGICS = {".top": "'WSxM file copyright'", ".stp": "'WSxM file copyright'",
               ".sxm": "':NANONIS_VERSION:'", ".3ds": "'Grid dim='", ".mi": "'fileType      Image'",
               ".jpk": "a TIFF header", ".jpk-qi-image": "a TIFF header", ".h5-jpk": "an HDF5 header",
               ".mdt": "the NT-MDT signature 01 B0 93 FF", ".xqd": "'SPIZ000'",
               ".axz": "a gzip header"}
SUFFIXES = sorted({".gwy", ".gsf", ".ibw", ".tif", ".tiff", ".nid", ".gz", ".001"}
                  | TEXT_SUFFIXES | NANOSCOPE_SUFFIXES | set(MORE_MAGICS))
# every byte but the control characters a text table cannot hold (tab, LF, CR are allowed)
_NOT_CONTROL = bytes(b for b in range(256) if not (b < 32 and b not in (9, 10, 13) or b == 127))
_TIFF_MAGIC = (b"II*\x00", b"MM\x00*")


def _json_safe(value: Any) -> Any:
    """``value`` as str/int/float/bool/list/dict only; non-finite floats become strings."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else str(float(value))
    if isinstance(value, bytes):
        return value.decode("latin-1")
    return str(value)


def _text_reader(raw: bytes, name: str,
                 pitch: tuple[float, float] | None) -> tuple[list[AfmChannel], dict, str]:
    control = raw.translate(None, _NOT_CONTROL)  # the control bytes only (C speed)
    if control:
        at = raw.find(control[:1])
        raise InputError(f"{name}: control byte {control[:1]!r} at byte {at} in a text file; "
                         f"expected a text height table (the file is damaged or binary)")
    content = raw.decode("utf-8", "replace")
    if text.is_gwyddion_ascii(content):
        return (*text.read_gwyddion_ascii(content, name), "gwyddion-ascii")
    return text.read_table(content, name, pitch)


def _decode(raw: bytes, name: str, suffix: str,
            pitch: tuple[float, float] | None) -> tuple[list[AfmChannel], dict, str]:
    """Channels, metadata and format name of ``raw``, chosen by magic bytes then suffix."""
    if raw.startswith((gwy.MAGIC, gwy.LEGACY_MAGIC)):
        return (*gwy.read(raw, name), "gwy")
    if raw.startswith(gsf.MAGIC[:21]):
        return (*gsf.read(raw, name), "gsf")
    if raw.startswith(nanoscope.MAGIC) or raw.startswith(b"?*File list"):
        return (*nanoscope.read(raw, name), "nanoscope")
    if raw.startswith(nanoscope.FORCE_MAGIC):
        return (*nanoscope.read_force_volume(raw, name), "nanoscope-force-volume")
    if raw.startswith(ntmdt.MAGIC):
        return (*ntmdt.read(raw, name), "nt-mdt")
    if raw.startswith(seiko.MAGIC):
        return (*seiko.read(raw, name), "seiko-xqd")
    if raw.startswith(wsxm.MAGIC):
        return (*wsxm.read(raw, name), "wsxm")
    if raw.startswith(nanonis.SXM_MAGIC):
        return (*nanonis.read_sxm(raw, name), "nanonis-sxm")
    if raw.startswith(nanonis.GRID_MAGIC):
        return (*nanonis.read_3ds(raw, name), "nanonis-3ds")
    if raw.startswith(agilent_mi.MAGIC):
        return (*agilent_mi.read(raw, name), "agilent-mi")
    if raw.startswith(_TIFF_MAGIC) and jpk.is_jpk_tiff(raw, name):
        return (*jpk.read_tiff(raw, name), "jpk-tiff")
    if raw.startswith(jpk.HDF5_MAGIC):
        return (*jpk.read_hdf5(raw, name), "jpk-hdf5")
    if raw.startswith(_TIFF_MAGIC):
        return (*park.read(raw, name), "park-tiff")
    if raw.startswith(nanosurf.MAGIC):
        return (*nanosurf.read(raw, name), "nid")
    if raw.startswith(b"\x1f\x8b"):
        try:
            inner = gzip.decompress(raw)
        except (OSError, EOFError, zlib.error) as error:
            raise InputError(f"{name}: gzip stream cannot be decompressed ({error}); the file "
                             f"is truncated or damaged") from None
        if anasys.is_anasys(inner):
            return (*anasys.read(inner, name), "anasys-axz")
        return _text_reader(inner, name, pitch)
    if suffix == ".ibw":
        return (*igor.read(raw, name), "ibw")
    if suffix in TEXT_SUFFIXES:
        return _text_reader(raw, name, pitch)
    expected = {".gwy": "GWYP", ".gsf": "Gwyddion Simple Field 1.0", ".tif": "a TIFF header",
                ".tiff": "a TIFF header", ".nid": "[DataSet]", ".gz": "a gzip header"} | MORE_MAGICS
    if suffix in expected or suffix in NANOSCOPE_SUFFIXES or suffix[1:].isdigit():
        want = expected.get(suffix, "\\*File list")
        raise InputError(f"{name}: content does not start with {want} as a {suffix} file must "
                         f"(first bytes {raw[:12]!r}); the file is damaged or misnamed")
    raise InputError(f"{name}: unknown AFM file type {suffix!r}; supported: "
                     f"{', '.join(SUFFIXES)} (and .000–.999 Nanoscope)")


MAX_HEIGHT_M = 1.0  # no AFM scanner reaches 1 mm in z; 1 m is beyond any instrument


TEXT_FORMATS = ("gwyddion-ascii", "xyz", "matrix")
_Z_UNITS = {"m", "V", "N", "A", "Hz", "deg", "rad", "W", "Pa", "s", "K", "F", "S", "Ohm"}


def _plausible(ch: AfmChannel, name: str, fmt: str) -> None:
    """Refuse a topography channel that is not a length, and lengths beyond any scanner where
    they come from a binary header's scale factors (text values are taken as written)."""
    if ch.quantity == "height" and ch.z_unit != "m":
        raise InputError(f"{name}: channel {ch.name!r} is a height by the vendor's name but its "
                         f"values are in {ch.z_unit or 'no unit'}, not metres; its calibration "
                         f"in the header is missing or damaged")
    if fmt in TEXT_FORMATS or ch.z_unit != "m":
        return
    largest = max(float(ch.data.max()), -float(ch.data.min())) if ch.data.size else 0.0
    if largest != largest:  # NaN in the data (masked pixels): the slower NaN-aware maximum
        largest = float(np.nanmax(np.abs(ch.data), initial=0.0))
    if largest > MAX_HEIGHT_M:
        raise InputError(f"{name}: channel {ch.name!r} holds values up to {largest:.3g} m, "
                         f"beyond any scanner's range (1 m); the header's scale factors or "
                         f"data offset are damaged")


def _select(channels: list[AfmChannel], channel: str | int | None,
            name: str) -> list[AfmChannel]:
    if channel is None:
        return channels
    if isinstance(channel, int):
        if not -len(channels) <= channel < len(channels):
            raise InputError(f"{name}: channel index {channel} out of range; the file has "
                             f"{len(channels)} channels")
        return [channels[channel]]
    chosen = [c for c in channels if c.name == channel]
    if not chosen:
        names = [c.name for c in channels]
        close = difflib.get_close_matches(channel, names, n=3)
        hint = f"; did you mean {', '.join(map(repr, close))}?" if close else ""
        raise InputError(f"{name}: no channel {channel!r}; it has "
                         f"{', '.join(map(repr, names))}{hint}")
    return chosen


def _with_pitch(ch: AfmChannel, pitch: tuple[float, float] | None, name: str) -> AfmChannel:
    if pitch is not None and len(check_pitch(pitch, f"pitch for {name}")) != 2:
        raise InputError(f"pitch {pitch!r} for {name} must be (dy, dx), two positive lengths in "
                         f"metres")
    if ch.pitch is None:
        if pitch is None:
            raise InputError(f"{name}: channel {ch.name!r} has no lateral calibration; give its pixel "
                             f"pitch (--pitch 100nm on the command line, pitch=(dy, dx) in metres in Python)")
        return dataclasses.replace(ch, pitch=(float(pitch[0]), float(pitch[1])),
                                   pitch_convention="size/N", pitch_source="caller")
    if pitch is not None and not np.allclose(pitch, ch.pitch, rtol=1e-6, atol=0):
        raise InputError(f"{name}: channel {ch.name!r} has pitch {ch.pitch} m from the file, "
                         f"the caller gave {tuple(pitch)} m; drop the pitch argument or fix the "
                         f"file")
    return ch


def _with_z_unit(channels: list[AfmChannel], z_unit: str | None,
                 name: str) -> list[AfmChannel]:
    """Give unit-less channels the caller's z unit; refuse it for a file that states its own."""
    if z_unit is None:
        return channels
    factor, unit = si_unit(z_unit)
    if unit not in _Z_UNITS:
        raise InputError(f"z unit {z_unit!r} for {name} is not a unit labflow knows; give one "
                         f"such as m, nm, um, V or deg")
    if all(c.z_unit for c in channels):
        units = ", ".join(sorted({c.z_unit for c in channels}))
        raise InputError(f"{name}: the file gives its values in {units}; drop --z-unit "
                         f"(z_unit={z_unit!r}), it is only for files that state no unit")
    return [c if c.z_unit else dataclasses.replace(
        c, data=c.data * factor, z_unit=unit, name="Height" if c.name == "z" and unit == "m"
        else c.name, quantity="height" if unit == "m" and c.quantity == "unknown" else c.quantity)
        for c in channels]


def read_afm(path: str | Path, channel: str | int | None = None,
             pitch: tuple[float, float] | None = None, z_unit: str | None = None) -> AfmFile:
    """Read an AFM file of any supported format into SI channels.

    Parameters
    ----------
    path
        The file: ``.gwy``, ``.gsf``, ``.ibw``, ``.spm``/``.di``/``.00N``, Park ``.tiff``,
        ``.nid``, Gwyddion ASCII export, XYZ or matrix text (optionally ``.gz``).
    channel
        Keep only the channels of this name (trace and retrace where a format names both
        alike), or the one at this index; ``None`` keeps all.
    pitch
        ``(dy, dx)`` in metres for files without lateral calibration; for a file that has one it
        must agree (to 1e-6 relative) or be left out. For XYZ text it must be the points'
        spacing in some SI multiple of the metre.
    z_unit
        The unit of the values of a file that states none (XYZ or matrix text, a unit-less
        ``.gwy`` or ``.ibw``): ``"m"``, ``"nm"``, ``"V"`` ...; a length makes an unnamed channel
        a height. Refused for a file whose channels all state their unit.

    Returns
    -------
    AfmFile
        Channels with float64 data in SI units (heights in metres), the file's SHA-256, the
        format name and JSON-serialisable vendor metadata.

    Raises
    ------
    InputError
        For a missing, unsupported, damaged or inconsistent file, in one line naming the file
        and the field.
    """
    path = Path(path)
    return read_afm_bytes(file_bytes(path), path.name, channel, pitch, z_unit)


def file_bytes(path: Path) -> bytes:
    """The bytes of the file at ``path``, read in one call; :class:`InputError` if unreadable."""
    try:
        return Path(path).read_bytes()
    except OSError as error:
        raise InputError(f"{path}: cannot be read ({error.strerror}); check the path") from None


def read_afm_bytes(raw: bytes, name: str, channel: str | int | None = None,
                   pitch: tuple[float, float] | None = None, z_unit: str | None = None) -> AfmFile:
    """:func:`read_afm` of a file's bytes already in memory; ``name`` (with its extension)
    stands for the file in messages and chooses the reader where the magic bytes do not."""
    suffix = ".gz" if name.lower().endswith(".gz") else Path(name).suffix.lower()
    with np.errstate(over="raise", invalid="raise"):
        try:
            channels, meta, fmt = _decode(raw, name, suffix, pitch)
        except FloatingPointError as error:
            raise InputError(f"{name}: scaling the stored values overflows ({error}); the "
                             f"header's scale factors are damaged") from None
    channels = _with_z_unit(channels, z_unit, name)
    for ch in channels:
        _plausible(ch, name, fmt)
    chosen = [_with_pitch(c, pitch, name) for c in _select(channels, channel, name)]
    return AfmFile(chosen, hashlib.sha256(raw).hexdigest(), fmt, _json_safe(meta))
