"""Recipe ``capture.ingest``: camera RAW files into a ``psf_capture`` or a dark/white ``calibration``.

Several files are repeated frames of one camera mode and are averaged into one record. A dark
reference also stores its hot-pixel map; a white reference its B.4 shading mask.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from labflow.choices import CaptureRole
from labflow.errors import InputError
from labflow.recipes._runtime.runner import RunContext
from labflow.records import Calibration, PsfCapture
from labflow.store import Array


@dataclass(frozen=True)
class Params:
    """Parameters. ``role``: ``psf`` (a capture; needs ``pitch_m``, metres), ``dark`` or ``white``."""

    files: tuple[str, ...]
    name: str = ""
    role: CaptureRole = "psf"
    pitch_m: float = 0.0


def record_name(path: Path) -> str:
    """A record name from a file stem (characters a name allows)."""
    return re.sub(r"[^A-Za-z0-9._+-]+", "-", path.name.split(".")[0]).strip("-.")[:128] or "capture"


def run(ctx: RunContext, p: Params) -> None:
    """Read RAW files (repeated frames averaged) into a psf_capture or a dark/white calibration record."""
    from labflow.capture.linear import dark_reference, white_reference
    from labflow.capture.raw import average_frames, clipped_count, read_raw

    if not p.files:
        raise InputError("capture.ingest: give at least one RAW file")
    if p.role == "psf" and not p.pitch_m > 0:
        raise InputError("capture.ingest: a PSF capture needs the sensor pixel pitch (--pitch 3.45um); "
                         "RAW files do not record it")
    frames = []
    for i, name in enumerate(p.files):
        frames.append(read_raw(Path(name)))
        ctx.progress_step(Path(name).name, i + 1, len(p.files) + 1)
    frame = average_frames(frames)
    clipped = clipped_count(frames)
    name = p.name or record_name(Path(p.files[0]))
    if p.role == "psf":
        capture = PsfCapture.of_frames(frame, frames, p.pitch_m, clipped)
        ctx.put("psf_capture", name, capture.to_metadata(),
                {"image": capture.grid_array("image", frame.mosaic, "DN")})
    elif p.role == "dark":
        hot, quality = dark_reference(frame)
        dark = Calibration.of_frames("dark_reference", f"dark frame, mean of {frame.frames} RAW frame(s)",
                                     frame, frames, quality, clipped)
        ctx.put("calibration", name, dark.to_metadata(),
                {"image": Array(frame.mosaic, "DN"), "hot_pixels": Array(hot, "1")})
    else:
        mask, quality = white_reference(frame, clipped)
        white = Calibration.of_frames(
            "white_reference", f"white (flat-field) reference, mean of {frame.frames} RAW frame(s); "
                               f"shading_mask is the B.4 vignetting mask over its mean",
            frame, frames, quality, clipped)
        ctx.put("calibration", name, white.to_metadata(),
                {"image": Array(frame.mosaic, "DN"), "shading_mask": Array(mask, "1")})
    ctx.progress("stored", 1.0)
