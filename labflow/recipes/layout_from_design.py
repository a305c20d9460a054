"""Recipe ``layout.from-design``: gray levels for the writer from a design's height map."""

from __future__ import annotations

from dataclasses import dataclass

from labflow.errors import InputError
from labflow.recipes.runner import RunContext
from labflow.store import Array


@dataclass(frozen=True)
class Params:
    """Parameters. ``levels``: gray levels of the writer (1024 for the DWL 66+ grayscale mode)."""

    design: str
    name: str = ""
    levels: int = 1024
    level_height_m: float = 0.0


def run(ctx: RunContext, p: Params) -> None:
    """Quantise a design's height to gray levels on a linear depth scale (one level = one step).

    The NIL replica's height ``h`` is moulded from the master's written depth ``d = h`` (see
    :class:`labflow.optics.Polarity`), so the layout holds depth levels ``round(h / step)``. The
    step is ``level_height_m``, or the design's full height over ``levels - 1`` when 0.
    """
    import numpy as np

    design = ctx.input(p.design, "design")
    if p.levels < 2:
        raise InputError(f"layout.from-design: levels = {p.levels}; a writer needs at least 2")
    height = design.read("height")
    top = float(height.max())
    step = p.level_height_m or top / (p.levels - 1)
    if step <= 0:
        raise InputError(f"{design.ref} is flat (max height {top} m); nothing to write")
    gray = np.rint(height / step)
    if gray.max() > p.levels - 1:
        raise InputError(f"{design.ref} needs {int(gray.max()) + 1} levels of {step:.4g} m; the "
                         f"writer has {p.levels}: raise level_height_m or levels")
    error = height - gray * step
    info = design.arrays["height"]
    ctx.put("layout", p.name or design.name, {
        "description": f"linear depth levels of {design.ref}",
        "pitch_m": design.metadata["pitch_m"], "levels": p.levels, "polarity": "depth",
        "level_height_m": step,
        "extra": {"quantisation_rms_m": float(np.sqrt(np.mean(error**2))),
                  "quantisation_max_m": float(np.abs(error).max())}},
        {"gray": Array(gray.astype(np.uint16), "1", pitch=info.pitch, origin=info.origin)},
        parents=[design.id])
