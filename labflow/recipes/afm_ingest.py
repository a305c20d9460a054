"""Recipe ``afm.ingest``: AFM files of any supported vendor into ``afm_scan`` records."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from labflow.errors import InputError
from labflow.recipes.runner import RunContext
from labflow.store import Array


@dataclass(frozen=True)
class Params:
    """Parameters. ``channel``: a channel name, ``"all"``, or empty for the height channels (z in m).

    ``pitch_m`` (dy, dx) is for files that carry no lateral calibration (matrix or XYZ text).
    """

    files: tuple[str, ...]
    channel: str = ""
    pitch_m: tuple[float, ...] = ()


def record_name(path: Path, channel: str, direction: str) -> str:
    """A record name from the file stem, channel and direction (characters a name allows)."""
    stem = path.name.split(".")[0]
    parts = [stem, channel] + ([direction] if direction != "unknown" else [])
    return re.sub(r"[^A-Za-z0-9._+-]+", "-", "-".join(p for p in parts if p)).strip("-.")[:128]


def run(ctx: RunContext, p: Params) -> None:
    """Read each file, keep the chosen channels in metres, and store one record per channel."""
    import numpy as np

    from labflow.io.afm import read_afm

    if len(p.pitch_m) not in (0, 2):
        raise InputError(f"afm.ingest: pitch_m = {list(p.pitch_m)} must be empty or [dy, dx] in metres")
    pitch = tuple(p.pitch_m) or None
    for i, name in enumerate(p.files):
        path = Path(name)
        if not path.is_file():
            raise InputError(f"AFM file {path} does not exist")
        wanted = None if p.channel in ("", "all") else p.channel
        afm = read_afm(path, channel=wanted, pitch=pitch)
        channels = afm.channels
        if not p.channel:
            channels = [c for c in channels if c.z_unit == "m"] or channels
        raw = np.frombuffer(path.read_bytes(), dtype=np.uint8)
        for c in channels:
            ctx.put("afm_scan", record_name(path, c.name, c.direction), {
                "pitch_m": list(c.pitch), "pitch_convention": c.pitch_convention,
                "channel": c.name, "direction": c.direction, "z_unit": c.z_unit,
                "source": {"filename": path.name, "sha256": afm.source_sha256, "format": afm.format},
                "instrument": afm.instrument_metadata, "levelling": [],
                "extra": {"pitch_source": c.pitch_source}},
                {"height": Array(c.data, c.z_unit or "1", pitch=c.pitch, origin=c.origin),
                 "source_file": Array(raw, "1")})
        ctx.progress(path.name, (i + 1) / len(p.files))
