"""Recipe ``layout.from-design``: gray levels for the writer from a design's height map.

The height is read, and the gray levels written, in tiles of ``TILE_PX`` x ``TILE_PX`` samples, in
two passes (:func:`labflow.litho.levels.deepest`, then :func:`~labflow.litho.levels.quantise_tiles`):
memory stays a few planes of one tile whatever the design's size.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from labflow.recipes._runtime.runner import RunContext
from labflow.records import Design, Layout

TILE_PX = 1024  # tile side, samples: ~40 MB of float64 depth, error and levels in flight
CHUNK_PX = 512  # HDF5 chunk side of gray (512 KiB uint16): tiles cover whole chunks


@dataclass(frozen=True)
class Params:
    """Parameters. ``levels``: gray levels of the writer (1024 for the DWL 66+ grayscale mode).

    With ``calibration`` (a contrast-curve record) the levels come from the measured curve;
    without it, from a linear depth scale of ``level_height_m`` per level (or the design's full
    height over ``levels - 1`` when 0).
    """

    design: str
    name: str = ""
    levels: int = 1024
    level_height_m: float = 0.0
    calibration: str = ""


def run(ctx: RunContext, p: Params) -> None:
    """Turn a design's height into the gray levels that write it (through the contrast curve if given).

    The NIL replica's height ``h`` is moulded from the master's written depth ``d = h`` (see
    :class:`labflow.optics.Polarity`), so the layout holds the levels that write depth ``h``.
    """
    design = Design.from_record(ctx.input(p.design, "design"))  # a missing design is refused before scipy
    import numpy as np

    from labflow.litho.levels import curve_level_map, deepest, linear_level_map, quantise_tiles
    from labflow.recipes._runtime.inputs import contrast_curve

    curve, cal = contrast_curve(ctx, p.calibration) if p.calibration else (None, None)
    info = design.height.info
    tiles = lambda: design.height.tiles((TILE_PX, TILE_PX))  # noqa: E731  ((index, block) pairs)
    top = deepest((block for _, block in tiles()), design.ref)
    description = f"depth levels of {design.ref}"
    if curve is not None and cal is not None:
        level_map = curve_level_map(top, curve, design.ref, cal.ref)
        description += f" through {cal.ref}"
    else:
        level_map = linear_level_map(top, p.levels, p.level_height_m, design.ref)
    layout = Layout(pitch_m=design.pitch_m, levels=level_map.levels, polarity="depth",
                    description=description,
                    level_height_m=None if curve is not None else level_map.level_height)

    def fill(writer: Any) -> dict[str, Any]:
        chunks = tuple(min(CHUNK_PX, n) for n in info.shape)
        out = writer.create_array("gray", info.shape, np.uint16, "1", pitch=layout.pitch_m,
                                  origin=info.origin, chunks=chunks)
        q = quantise_tiles(level_map, tiles(), out)
        return {"extra": {"quantisation_rms_m": q.rms_error, "quantisation_max_m": q.max_error}}

    ctx.put("layout", p.name or design.name, layout.to_metadata(), fill=fill)
