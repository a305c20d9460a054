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
    from labflow.capture.raw import average_frames, clipped_count, frame_metadata, read_raw

    if not p.files:
        raise InputError("capture.ingest: give at least one RAW file")
    if p.role == "psf" and not p.pitch_m > 0:
        raise InputError("capture.ingest: a PSF capture needs the sensor pixel pitch (--pitch 3.45um); "
                         "RAW files do not record it")
    frames = []
    for i, name in enumerate(p.files):
        frames.append(read_raw(Path(name)))
        ctx.progress(Path(name).name, (i + 1) / (len(p.files) + 1))
    frame = average_frames(frames)
    meta = frame_metadata(frame)
    sources = [{"filename": f.source_name, "sha256": f.sha256, "format": f.format} for f in frames]
    clipped = clipped_count(frames)
    name = p.name or record_name(Path(p.files[0]))
    image = Array(frame.mosaic, "DN")
    if p.role == "psf":
        exposure = meta["exposure"]
        ctx.put("psf_capture", name, {
            **meta, "pixel_pitch_m": [p.pitch_m, p.pitch_m], "sources": sources,
            "clipped_pixels": clipped, **({"exposure_s": exposure["exposure_s"]}
                                          if "exposure_s" in exposure else {})},
            {"image": Array(frame.mosaic, "DN", pitch=(p.pitch_m, p.pitch_m))})
    elif p.role == "dark":
        hot, quality = dark_reference(frame)
        ctx.put("calibration", name, {
            "calibration_type": "dark_reference",
            "description": f"dark frame, mean of {frame.frames} RAW frame(s)",
            "params": meta, "quality": {**quality, "clipped_pixels": clipped},
            "extra": {"sources": sources}},
            {"image": image, "hot_pixels": Array(hot, "1")})
    else:
        mask, quality = white_reference(frame, clipped)
        ctx.put("calibration", name, {
            "calibration_type": "white_reference",
            "description": f"white (flat-field) reference, mean of {frame.frames} RAW frame(s); "
                           f"shading_mask is the B.4 vignetting mask over its mean",
            "params": meta, "quality": {"clipped_pixels": clipped, **quality},
            "extra": {"sources": sources}},
            {"image": image, "shading_mask": Array(mask, "1")})
    ctx.progress("stored", 1.0)
