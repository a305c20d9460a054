"""Each format's file size and writing time predicted from a sample of tiles, before any file is written.

A few tiles spread over the layout (a regular subset of the export's own tile grid) are encoded
exactly as the export encodes them (:func:`labflow.handoff.package._encode_tile` for GDS and OASIS,
the bitmaps' own row layout and DEFLATE for PNG) and timed; sizes and times are scaled by the
pixels of the whole layout over those sampled. A format whose predicted file would not fit in the
free space of the target's disk is refused in one line, and nothing is written.
"""

from __future__ import annotations

import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labflow.errors import InputError
from labflow.handoff.grid import Grid
from labflow.handoff.layers import layer_tables
from labflow.handoff.package import (
    BLOCK,
    ExportOptions,
    LayoutSource,
    _check_options,
    _encode_tile,
    plan_tiles,
)
from labflow.io.bitmap import png_band

SAMPLE_TILES = 8
MARGIN = 1.1  # a predicted size is refused above the free space over this factor


@dataclass(frozen=True)
class Prediction:
    """One format's predicted file: ``bytes`` and writing ``seconds`` (on this machine, one job)."""

    format: str
    bytes: int
    seconds: float


def _sample(src: LayoutSource, tile: tuple[int, int], k: int) -> tuple[list[np.ndarray], int]:
    """Every n-th tile of the layout's tile grid (row-major), about ``k`` of them, and their pixel
    count; read one by one where the source can read a block alone, else by reading the tiles in order."""
    h, w = src.shape
    across = math.ceil(w / tile[1])
    total = math.ceil(h / tile[0]) * across
    step = max(1, total // k)
    if src.region is not None:
        corners = [(i // across * tile[0], i % across * tile[1]) for i in range(0, total, step)][:k]
        picked = [np.asarray(src.region((slice(r, min(r + tile[0], h)), slice(c, min(c + tile[1], w)))))
                  for r, c in corners]
    else:
        picked = [np.asarray(block) for i, (_, block) in enumerate(src.tiles(tile)) if i % step == 0][:k]
    return picked, sum(b.size for b in picked)


def predict(src: LayoutSource, opt: ExportOptions, k: int = SAMPLE_TILES) -> list[Prediction]:
    """The predicted size and time of each of ``opt.formats``."""
    _check_options(src, opt)
    h, w = src.shape
    vector = [f for f in opt.formats if f in ("gds", "oasis")]
    tile = plan_tiles(src.shape, src.pitch_m, opt.tile_mm) if vector and opt.tile_mm else (BLOCK, BLOCK)
    blocks, px = _sample(src, tile, k)
    scale = h * w / max(px, 1)
    out = []
    if vector:
        grid = Grid.from_layout(src.shape, src.pitch_m)
        layer, datatype = layer_tables(src.levels, opt.layer_map, np.zeros(0, np.int64))
        for fmt in vector:
            t, size = time.perf_counter(), 0
            for b in blocks:
                e = _encode_tile(b, 0, 0, b.shape[0], grid.pitch, src.levels, layer, datatype, opt,
                                 frozenset([fmt]))
                size += len((e.gds if fmt == "gds" else e.oasis) or b"")
            out.append(Prediction(fmt, round(size * scale), (time.perf_counter() - t) * scale))
    bitmaps = [f for f in opt.formats if f not in ("gds", "oasis")]
    if bitmaps:  # bands of whole rows, as the bitmaps are written
        blocks, px = _sample(src, (max(1, (1 << 20) // (2 * max(w, 1))), max(w, 1)), k)
        scale = h * w / max(px, 1)
    for fmt in bitmaps:
        t = time.perf_counter()
        if fmt == "png":  # each band deflated on its own, as the writer does
            nbytes = round(sum(len(png_band(b).data) for b in blocks) * scale)
        else:
            nbytes = h * w * (2 if fmt == "tiff" else 1)  # uncompressed: the pixels decide
        out.append(Prediction(fmt, nbytes, (time.perf_counter() - t) * scale))
    return out


def free_bytes(out: Path) -> int:
    """Free space on the disk that will hold ``out`` (its nearest existing folder), bytes."""
    p = Path(out).resolve()
    while not p.exists():
        p = p.parent
    return shutil.disk_usage(p).free


def check_fits(predictions: list[Prediction], out: Path) -> None:
    """Refuse, in one line, the first format whose predicted file would not fit on ``out``'s disk (with
    the others of the export written beside it)."""
    free = free_bytes(out)
    total = 0
    for p in predictions:
        total += p.bytes
        if total * MARGIN > free:
            raise InputError(f"the {p.format.upper()} file of this layout would take about "
                             f"{p.bytes / 1e9:.3g} GB ({total / 1e9:.3g} GB with the formats before it); "
                             f"{out.parent} has "
                             f"{free / 1e9:.3g} GB free; free disk space, choose another disk or drop "
                             f"--format {p.format}")
