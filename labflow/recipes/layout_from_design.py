"""Recipe ``layout.from-design``: gray levels for the writer from a design's height map."""

from __future__ import annotations

from dataclasses import dataclass

from labflow.recipes.runner import RunContext
from labflow.store import Array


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
    from labflow.litho.levels import quantise_linear, quantise_through
    from labflow.recipes.inputs import contrast_curve

    design = ctx.input(p.design, "design")
    height = design.read("height")
    meta = {"description": f"depth levels of {design.ref}", "pitch_m": design.metadata["pitch_m"],
            "polarity": "depth"}
    if p.calibration:
        curve, cal = contrast_curve(ctx, p.calibration)
        q = quantise_through(height, curve, design.ref, cal.ref)
        meta["description"] += f" through {cal.ref}"
    else:
        q = quantise_linear(height, p.levels, p.level_height_m, design.ref)
        meta["level_height_m"] = q.level_height
    info = design.arrays["height"]
    meta.update(levels=q.levels, extra={"quantisation_rms_m": q.rms_error, "quantisation_max_m": q.max_error})
    ctx.put("layout", p.name or design.name, meta,
            {"gray": Array(q.gray, "1", pitch=info.pitch, origin=info.origin)})
