"""Camera RAW files (DNG, CR2, NEF, ARW, ...) read through rawpy/LibRaw into a :class:`RawFrame`.

Only Bayer sensors are read: the 2x2 colour-filter pattern comes from the file (``raw_pattern``
through ``color_desc``), never assumed. X-Trans, Foveon and linear (demosaiced) DNG or sRAW files are
refused, as are files that are not RAW, corrupt or truncated.

A TIFF-based file (DNG, NEF, CR2, ...) is checked as a format before LibRaw sees it
(:mod:`labflow.capture.raw_structure`: IFDs, tiles and strips, levels, CFA tags, linearisation).
Every file, TIFF-based or not (CR3, RAF, ...), is checked after decoding (:func:`check_mosaic`): a
mosaic mostly 0 under a black level above 0, a tile or strip decoded all 0, or one mostly below its
black level is refused, since LibRaw fills what it cannot decode with zeros.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labflow.capture.raw_structure import RawLayout, check_structure
from labflow.errors import InputError
from labflow.io.c_stderr import c_stderr

BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")
_TIFF_MAGIC = (b"II*\x00", b"MM\x00*", b"IIRO", b"IIU\x00")  # TIFF, Olympus ORF, Panasonic RW2
_TIFF_SUFFIXES = {".dng", ".tif", ".tiff", ".nef", ".nrw", ".cr2", ".arw", ".srf", ".sr2", ".pef", ".srw",
                  ".orf", ".rw2", ".erf", ".3fr", ".iiq", ".mos", ".dcr", ".kdc"}


@dataclass(frozen=True)
class RawFrame:
    """One Bayer RAW frame: the visible mosaic and what is needed to make it linear RGB.

    Attributes
    ----------
    mosaic
        Visible sensor area, (rows, columns), DN (uint16 from a file; float32 when frames are averaged).
    pattern
        Colours of the 2x2 cell, row-major: ``"RGGB"``, ``"BGGR"``, ``"GRBG"`` or ``"GBRG"``.
    black_level
        Black level of each 2x2 position, row-major (same order as ``pattern``), DN.
    white_level
        Saturation level, DN.
    white_balance
        As-shot white-balance multipliers ``(R, G, B, G2)``; a zero G2 in the file takes G.
    color_matrix
        LibRaw's camera-to-sRGB matrix (3, 4), zeros where the file has none.
    rgb_xyz_matrix
        Camera-from-XYZ matrix (4, 3), zeros where the file has none.
    exposure
        Exposure metadata the file has: ``exposure_s``, ``iso``, ``f_number``, ``focal_length_m``.
    camera
        Make and model.
    source_name, sha256, format
        The file's name, the SHA-256 of its bytes and its format (file suffix, upper case).
    frames
        Number of frames averaged into ``mosaic`` (1 for a file).
    white_balance_source
        ``"as_shot"``, or ``"daylight"`` where the file has no usable as-shot multipliers.
    """

    mosaic: np.ndarray
    pattern: str
    black_level: tuple[float, float, float, float]
    white_level: float
    white_balance: tuple[float, float, float, float]
    color_matrix: np.ndarray = field(default_factory=lambda: np.zeros((3, 4)))
    rgb_xyz_matrix: np.ndarray = field(default_factory=lambda: np.zeros((4, 3)))
    exposure: dict[str, float] = field(default_factory=dict)
    camera: str = ""
    source_name: str = ""
    sha256: str = ""
    format: str = ""
    frames: int = 1
    white_balance_source: str = "as_shot"

    def __post_init__(self) -> None:
        if self.pattern not in BAYER_PATTERNS:
            raise InputError(f"RAW frame {self.source_name or '?'}: pattern '{self.pattern}' is not a "
                             f"Bayer pattern ({', '.join(BAYER_PATTERNS)})")
        rows, cols = self.mosaic.shape
        if rows < 2 or cols < 2 or rows % 2 or cols % 2:
            raise InputError(f"RAW frame {self.source_name or '?'}: mosaic {rows}x{cols} must have an "
                             f"even number of rows and columns (whole 2x2 cells)")
        if not max(self.black_level) < self.white_level:
            raise InputError(f"RAW frame {self.source_name or '?'}: black level {list(self.black_level)}"
                             f" is not below the white level {self.white_level}")

    @property
    def size(self) -> tuple[int, int]:
        """(rows, columns) of the visible mosaic, pixels."""
        return self.mosaic.shape

    def position(self, colour: str, second: bool = False) -> tuple[int, int]:
        """(row, column) offset in the 2x2 cell of ``colour`` (``"R"``, ``"G"``, ``"B"``).

        For G, ``second=False`` is the green of the red row (G1), ``True`` that of the blue row (G2).
        """
        if colour != "G":
            i = self.pattern.index(colour)
            return divmod(i, 2)
        red_row = self.pattern.index("R") // 2
        for i, c in enumerate(self.pattern):
            if c == "G" and (i // 2 == red_row) != second:
                return divmod(i, 2)
        raise AssertionError(self.pattern)  # unreachable for a Bayer pattern


def frame_metadata(frame: RawFrame) -> dict[str, Any]:
    """The JSON-ready metadata of a frame (everything but the mosaic), as records store it."""
    return {"bayer_pattern": frame.pattern, "black_level": [float(b) for b in frame.black_level],
            "white_level": float(frame.white_level),
            "as_shot_wb": [float(w) for w in frame.white_balance],
            "color_matrix": np.asarray(frame.color_matrix, float).tolist(),
            "rgb_xyz_matrix": np.asarray(frame.rgb_xyz_matrix, float).tolist(),
            "exposure": dict(frame.exposure), "camera": frame.camera, "frames": frame.frames,
            "white_balance_source": frame.white_balance_source,
            "source": {"filename": frame.source_name, "sha256": frame.sha256, "format": frame.format}}


def frame_from_metadata(fields: Mapping[str, Any], mosaic: np.ndarray) -> RawFrame:
    """Rebuild a :class:`RawFrame` from the fields :func:`frame_metadata` gives, and its mosaic.

    A stored capture is read through :meth:`labflow.records.PsfCapture.frame`, which passes its
    typed fields here.
    """
    source = fields.get("source", {})
    try:
        return RawFrame(
            mosaic=np.asarray(mosaic), pattern=str(fields["bayer_pattern"]),
            black_level=tuple(float(b) for b in fields["black_level"]),  # type: ignore[arg-type]
            white_level=float(fields["white_level"]),
            white_balance=tuple(float(w) for w in fields["as_shot_wb"]),  # type: ignore[arg-type]
            color_matrix=np.asarray(fields.get("color_matrix", np.zeros((3, 4))), float),
            rgb_xyz_matrix=np.asarray(fields.get("rgb_xyz_matrix", np.zeros((4, 3))), float),
            exposure=dict(fields.get("exposure", {})), camera=str(fields.get("camera", "")),
            source_name=str(source.get("filename", "")), sha256=str(source.get("sha256", "")),
            format=str(source.get("format", "")), frames=int(fields.get("frames", 1)),
            white_balance_source=str(fields.get("white_balance_source", "as_shot")))
    except KeyError as e:
        raise InputError(f"capture metadata lacks {e}; it was not stored from a Bayer RAW file") from None


MAX_ZERO_FRACTION = 0.01
"""Largest share of samples that may read exactly 0 when the black level is above 0.

A sensor with a black level (pedestal) above 0 reads 0 only at dead pixels, parts per million
(0.05 % in the real Blackmagic DNG); a larger share means blocks of the image were not decoded."""
MAX_ZERO_FRACTION_NO_BLACK = 0.99
"""Largest share of zero samples when the black level is 0 (black already subtracted and clipped).

Read noise still lifts about half the samples of even a dark frame above 0; 99 % zeros is no image."""
MAX_BELOW_BLACK_FRACTION = 0.99
"""Largest share of samples that may lie below the black level.

Read noise is symmetric about the black level, so even a dark frame has about half of its samples
below it and a lit frame fewer; 99 % means the data or the levels do not belong to one sensor."""


def check_mosaic(raw_image: np.ndarray, black: float, path: Path, layout: RawLayout | None = None) -> None:
    """Refuse a decoded mosaic that is mostly zero, mostly below black, or has an undecoded block.

    Parameters
    ----------
    raw_image
        The decoded sensor samples (rows, columns), DN.
    black
        The lowest black level of the 2x2 positions, DN.
    path
        The file, for messages.
    layout
        Its checked TIFF structure: where its size matches ``raw_image``, each tile or strip that
        decoded entirely to 0 (black above 0) is refused by its number.

    Raises
    ------
    InputError
        With the share found and the limit (:data:`MAX_ZERO_FRACTION`,
        :data:`MAX_ZERO_FRACTION_NO_BLACK`, :data:`MAX_BELOW_BLACK_FRACTION`).
    """
    y = np.asarray(raw_image)
    if y.size == 0:
        raise InputError(f"RAW file {path} decoded to an empty mosaic; the file is corrupt")
    zeros = float(np.count_nonzero(y == 0)) / y.size
    if black <= 0 and zeros > MAX_ZERO_FRACTION_NO_BLACK:
        raise InputError(f"RAW file {path} holds no image: {100 * zeros:.1f}% of its samples are 0 (more "
                         f"than {100 * MAX_ZERO_FRACTION_NO_BLACK:g}%, even a dark frame's noise lifts about "
                         f"half above 0); the file is corrupt or the exposure empty")
    if black > 0:
        if zeros > MAX_ZERO_FRACTION:
            raise InputError(f"RAW file {path} is corrupt: {100 * zeros:.1f}% of its samples are 0 under a "
                             f"black level of {black:g} DN (at most {100 * MAX_ZERO_FRACTION:g}% dead "
                             f"pixels); parts of the image were not decoded")
        if layout is not None and y.shape == (layout.height, layout.width):
            for k, b in enumerate(layout.blocks):
                if not y[b.row:b.row + b.rows, b.column:b.column + b.columns].any():
                    raise InputError(f"RAW file {path} is corrupt: its tile/strip {k} (at byte {b.offset}) "
                                     f"decoded to all zeros under a black level of {black:g} DN")
    below = float(np.count_nonzero(y < black)) / y.size
    if below > MAX_BELOW_BLACK_FRACTION:
        raise InputError(f"RAW file {path}: {100 * below:.1f}% of its samples lie below its black level "
                         f"{black:g} DN (a real frame, even a dark one, has about half or fewer); its data "
                         f"or its levels are wrong")


def _exposure(raw: Any) -> dict[str, float]:
    """Shutter, ISO, aperture and focal length where the file records them (zero means absent)."""
    other = getattr(raw, "other", None)
    out: dict[str, float] = {}
    if other is None:
        return out
    for key, name, scale in (("exposure_s", "shutter_speed", 1.0), ("iso", "iso_speed", 1.0),
                             ("f_number", "aperture", 1.0), ("focal_length_m", "focal_length", 1e-3)):
        value = getattr(other, name, None)
        if value is not None and np.isfinite(value) and value > 0:
            out[key] = float(value) * scale
    return out


def _pattern(raw: Any, path: Path) -> str:
    pattern = np.asarray(raw.raw_pattern)
    desc = raw.color_desc.decode("ascii", "replace")
    if pattern.shape != (2, 2):
        kind = "an X-Trans" if pattern.shape == (6, 6) else f"a {pattern.shape[0]}x{pattern.shape[1]} CFA"
        raise InputError(f"RAW file {path} has {kind} sensor; only 2x2 Bayer sensors are supported")
    try:
        text = "".join(desc[i] for i in pattern.ravel())
    except IndexError:
        raise InputError(f"RAW file {path}: CFA pattern {pattern.tolist()} does not index its colours "
                         f"'{desc}'; the file is corrupt") from None
    if text not in BAYER_PATTERNS:
        raise InputError(f"RAW file {path} has CFA colours '{text}' (colour description '{desc}'); "
                         f"only RGB Bayer sensors ({', '.join(BAYER_PATTERNS)}) are supported")
    return text


def _frame(raw: Any, path: Path, data: bytes, layout: RawLayout | None) -> RawFrame:
    """The :class:`RawFrame` of an opened LibRaw file (LibRaw errors pass to the caller)."""
    import rawpy

    if raw.raw_type != rawpy.RawType.Flat or raw.num_colors not in (3, 4):
        raise InputError(f"RAW file {path} holds no Bayer mosaic (a linear DNG, sRAW or Foveon "
                         f"image of {raw.num_colors} colours per pixel); it cannot be used")
    pattern = _pattern(raw, path)
    mosaic = np.array(raw.raw_image_visible, dtype=np.uint16, copy=True)
    sizes = raw.sizes
    if mosaic.shape != (sizes.height, sizes.width) or mosaic.size == 0:
        raise InputError(f"RAW file {path}: decoded mosaic {mosaic.shape} differs from the declared "
                         f"visible size {sizes.height}x{sizes.width}; the file is corrupt")
    if mosaic.shape[0] % 2 or mosaic.shape[1] % 2:  # keep whole 2x2 cells
        mosaic = mosaic[:mosaic.shape[0] // 2 * 2, :mosaic.shape[1] // 2 * 2]
    desc = raw.color_desc.decode("ascii", "replace")
    index = np.asarray(raw.raw_pattern).ravel()
    black_by_colour = [float(b) for b in raw.black_level_per_channel]
    black = tuple(black_by_colour[i] for i in index)
    white = float(raw.white_level)
    if layout is not None and layout.dng and (sizes.raw_height, sizes.raw_width) != (layout.height,
                                                                                      layout.width):
        raise InputError(f"RAW file {path}: LibRaw decodes {sizes.raw_height}x{sizes.raw_width} samples "
                         f"but the DNG declares {layout.height}x{layout.width}; the file is corrupt")
    check_mosaic(raw.raw_image, min(black), path, layout)
    check_mosaic(mosaic, min(black), path)
    wb = [float(w) for w in raw.camera_whitebalance]
    if len(wb) < 4 or not all(np.isfinite(wb)):
        raise InputError(f"RAW file {path}: as-shot white balance {wb} is unusable")
    by_colour: dict[str, list[float]] = {}
    for i, c in enumerate(desc[:4]):
        by_colour.setdefault(c, []).append(wb[i])
    g = by_colour["G"][0]
    g2 = by_colour["G"][1] if len(by_colour["G"]) > 1 and by_colour["G"][1] > 0 else g
    balance = (by_colour["R"][0], g, by_colour["B"][0], g2)
    wb_source = "as_shot"
    if not (g > 0 and balance[0] > 0 and balance[2] > 0):
        day = [float(w) for w in raw.daylight_whitebalance[:3]]
        balance, wb_source = (day[0], day[1], day[2], day[1]), "daylight"
        if not min(balance) > 0:
            raise InputError(f"RAW file {path}: no usable white balance (as shot {wb}, daylight "
                             f"{list(raw.daylight_whitebalance)})")
    return RawFrame(
        mosaic=mosaic, pattern=pattern, black_level=black, white_level=white,
        white_balance=balance,
        color_matrix=np.array(raw.color_matrix, dtype=float),
        rgb_xyz_matrix=np.array(raw.rgb_xyz_matrix, dtype=float), exposure=_exposure(raw),
        camera=layout.camera if layout else "", source_name=path.name,
        sha256=hashlib.sha256(data).hexdigest(), format=path.suffix.lstrip(".").upper(),
        white_balance_source=wb_source)


def read_raw(path: str | Path) -> RawFrame:
    """Read the Bayer mosaic and its metadata from a camera RAW file.

    Parameters
    ----------
    path
        A RAW file LibRaw reads (DNG, CR2, NEF, ARW, ...).

    Returns
    -------
    RawFrame
        The visible mosaic (uint16 DN) with pattern, levels, white balance and colour matrices.

    Raises
    ------
    InputError
        For a missing, non-RAW (a plain TIFF among them), corrupt or truncated file (its TIFF structure
        by :func:`labflow.capture.raw_structure.check_structure`, its decoded mosaic by
        :func:`check_mosaic`) and for non-Bayer sensors (X-Trans, Foveon, linear DNG/sRAW), in one line.
    """
    import rawpy

    path = Path(path)
    if not path.is_file():
        raise InputError(f"RAW file {path} does not exist")
    data = path.read_bytes()
    if data[:4] in _TIFF_MAGIC:
        layout: RawLayout | None = check_structure(data, str(path))
    elif path.suffix.lower() in _TIFF_SUFFIXES:
        raise InputError(f"RAW file {path} does not start with a TIFF header (a {path.suffix.upper()[1:]} "
                         f"file is TIFF-based); it is corrupt or not a RAW file")
    else:
        layout = None
    with c_stderr() as complaints:  # LibRaw reports data errors there
        try:
            raw = rawpy.imread(str(path))
        except rawpy.LibRawFileUnsupportedError:
            raise InputError(f"{path} is not a camera RAW file LibRaw can read (DNG, CR2, NEF, ARW, ...)") \
                from None
        except (rawpy.LibRawError, OSError) as e:
            raise InputError(f"RAW file {path} is corrupt or truncated: {type(e).__name__}: {e}") from None
        try:
            with raw:
                frame = _frame(raw, path, data, layout)
        except (rawpy.LibRawError, OSError) as e:
            raise InputError(f"RAW file {path} is corrupt or truncated: {type(e).__name__}: {e}") from None
    if complaints:  # LibRaw reports damaged data on stderr and goes on decoding
        raise InputError(f"RAW file {path} is corrupt: LibRaw reports '{complaints[0].split(': ', 1)[-1]}'"
                         f" while decoding; copy the file again")
    return frame


def average_frames(frames: list[RawFrame]) -> RawFrame:
    """The mean of repeated frames of one camera mode (float32 DN mosaic, ``frames`` = their number).

    Raises
    ------
    InputError
        When the frames differ in size, pattern, black or white level, naming both values.
    """
    import dataclasses

    if not frames:
        raise InputError("no frames to average")
    first = frames[0]
    if len(frames) == 1:
        return first
    for f in frames[1:]:
        for what, a, b in (("size", first.size, f.size), ("pattern", first.pattern, f.pattern),
                           ("black level", first.black_level, f.black_level),
                           ("white level", first.white_level, f.white_level)):
            if a != b:
                raise InputError(f"cannot average {f.source_name} with {first.source_name}: {what} "
                                 f"{b} vs {a}; average only repeated frames of one camera mode")
    total = np.zeros(first.size, np.float64)
    for f in frames:
        total += f.mosaic
    return dataclasses.replace(first, mosaic=(total / len(frames)).astype(np.float32),
                               frames=sum(f.frames for f in frames))


def clipped_count(frames: list[RawFrame]) -> int:
    """Mosaic positions at or above the white level in any of the frames."""
    hit = np.zeros(frames[0].size, bool)
    for f in frames:
        hit |= np.asarray(f.mosaic) >= f.white_level
    return int(hit.sum())
