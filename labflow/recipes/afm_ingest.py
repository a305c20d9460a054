"""Recipe ``afm.ingest``: AFM files of any supported vendor into ``afm_scan`` records.

Every file is read (once) and checked before anything is stored, so one bad file stores nothing.
Each file's bytes are stored once, in an ``afm_source`` record; the ``afm_scan`` record of each
channel names it as parent and repeats its sha256. Values are float32 unless the file's precision
needs float64 (:mod:`labflow.afm.precision`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from labflow.errors import InputError
from labflow.recipes._runtime.runner import RunContext
from labflow.records import AfmScan, AfmSource, Source
from labflow.store import Array


@dataclass(frozen=True)
class Params:
    """Parameters. ``channel``: empty for the topography (height) channels only, ``"all"`` for
    every channel (each under an array named for its quantity), or one channel's name.

    ``pitch_m`` (dy, dx) is for files that carry no lateral calibration (matrix or XYZ text);
    ``z_unit`` (``"m"``, ``"nm"`` ...) for files that state no unit for their values.
    """

    files: tuple[str, ...]
    channel: str = ""
    pitch_m: tuple[float, ...] = ()
    z_unit: str = ""


def record_name(path: Path, channel: str, direction: str) -> str:
    """A record name from the file stem, channel and direction (characters a name allows).

    The direction is left out where the vendor's channel name already says it (``Z (backward)``,
    ``Topography (Trace)``); runs of separators become one ``-``.
    """
    stem = Path(path.name.removesuffix(".gz")).stem
    said = re.search(r"\b(re)?trace\b|\bforward\b|\bbackward\b", channel, re.IGNORECASE)
    parts = [stem, channel, "" if direction == "unknown" or said else direction]
    return re.sub(r"[^A-Za-z0-9._+]+", "-", "-".join(p for p in parts if p)).strip("-.")[:128]


def source_name(path: Path) -> str:
    """The ``afm_source`` record name: the file's name in the characters a name allows."""
    return re.sub(r"[^A-Za-z0-9._+]+", "-", path.name).strip("-.")[:128] or "afm-file"


def _chosen(afm, path: Path, channel: str) -> list:
    """The channels to store: heights by default, all, or the one named (already selected)."""
    if channel:
        return afm.channels
    heights = [c for c in afm.channels if c.quantity == "height"]
    if not heights:
        names = ", ".join(f"{c.name!r} ({c.quantity}, {c.z_unit or 'no unit'})"
                          for c in afm.channels)
        unitless = " or --z-unit m if its values are heights in metres" if any(
            not c.z_unit for c in afm.channels) else ""
        raise InputError(f"{path.name} has no topography (height) channel, only {names}; pass "
                         f"--channel all to store every channel under its quantity{unitless}")
    return heights


def run(ctx: RunContext, p: Params) -> None:
    """Read each file, keep the chosen channels, and store one record per channel."""
    if len(p.pitch_m) not in (0, 2):
        raise InputError(f"afm.ingest: pitch_m = {list(p.pitch_m)} must be empty or [dy, dx] in metres")
    for path in map(Path, p.files):  # every file is there before numpy and the readers are imported
        if not path.is_file():
            raise InputError(f"AFM file {path} does not exist")

    import numpy as np

    from labflow.afm.precision import storage_precision
    from labflow.io.afm import file_bytes, read_afm_bytes

    pitch = (p.pitch_m[0], p.pitch_m[1]) if p.pitch_m else None
    wanted = None if p.channel in ("", "all") else p.channel
    read = []
    for i, name in enumerate(p.files):
        path = Path(name)
        raw = file_bytes(path)
        afm = read_afm_bytes(raw, path.name, channel=wanted, pitch=pitch, z_unit=p.z_unit or None)
        read.append((path, raw, afm, _chosen(afm, path, p.channel)))
        ctx.progress_step(f"read {path.name}", i + 1, len(p.files), end=0.5)
    sources: dict[tuple[str, str], str] = {}
    for i, (path, raw, afm, channels) in enumerate(read):
        key = (path.name, afm.source_sha256)
        if key not in sources:
            source = AfmSource(filename=path.name, sha256=afm.source_sha256, size_bytes=len(raw),
                               format=afm.format)
            sources[key] = ctx.put("afm_source", source_name(path), source.to_metadata(),
                                   {"file": Array(np.frombuffer(raw, dtype=np.uint8), "1")}, parents=[])
        for c in channels:
            scan = AfmScan(pitch_m=c.pitch, channel=c.name, z_unit=c.z_unit,
                           source=Source(path.name, afm.source_sha256, afm.format),
                           pitch_convention=c.pitch_convention, quantity=c.quantity, direction=c.direction,
                           instrument=afm.instrument_metadata, levelling=(),
                           extra={"pitch_source": c.pitch_source})
            ctx.put("afm_scan", record_name(path, c.name, c.direction), scan.to_metadata(),
                    {c.quantity: scan.grid_array(c.quantity, storage_precision(c.data), c.z_unit or "1",
                                                 origin=c.origin)}, parents=[sources[key]])
        ctx.progress_step(f"stored {path.name}", i + 1, len(read), start=0.5)
