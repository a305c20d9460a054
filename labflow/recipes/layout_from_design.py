"""Recipe ``layout.from-design``: gray levels for the writer from a design's height map."""

from __future__ import annotations

from dataclasses import dataclass

from labflow.errors import InputError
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
    import numpy as np

    design = ctx.input(p.design, "design")
    height = design.read("height")
    meta = {"description": f"depth levels of {design.ref}", "pitch_m": design.metadata["pitch_m"],
            "polarity": "depth"}
    if p.calibration:
        from labflow.litho.contrast_curve import ContrastCurve

        cal = ctx.input(p.calibration, "calibration")
        if cal.metadata["calibration_type"] != "contrast_curve":
            raise InputError(f"{cal.ref} is a {cal.metadata['calibration_type']} calibration, not a "
                             f"contrast curve")
        curve = ContrastCurve.from_dict(cal.metadata["params"])
        deepest = float(curve.forward(curve.invertible_levels[-1]))
        if height.max() > deepest * (1 + 1e-6):
            raise InputError(f"{design.ref} needs {height.max() * 1e6:.4f} µm of depth but {cal.ref} "
                             f"reaches {deepest * 1e6:.4f} µm; scale the design or calibrate deeper")
        gray, error = curve.inverse(height)
        levels = curve.n_levels
        meta["description"] += f" through {cal.ref}"
    else:
        levels = p.levels
        if levels < 2:
            raise InputError(f"layout.from-design: levels = {levels}; a writer needs at least 2")
        top = float(height.max())
        step = p.level_height_m or top / (levels - 1)
        if step <= 0:
            raise InputError(f"{design.ref} is flat (max height {top} m); nothing to write")
        gray = np.rint(height / step)
        if gray.max() > levels - 1:
            raise InputError(f"{design.ref} needs {int(gray.max()) + 1} levels of {step:.4g} m; the "
                             f"writer has {levels}: raise level_height_m or levels")
        error = gray * step - height
        meta["level_height_m"] = step
    info = design.arrays["height"]
    meta.update(levels=levels, extra={"quantisation_rms_m": float(np.sqrt(np.mean(error**2))),
                                      "quantisation_max_m": float(np.abs(error).max())})
    ctx.put("layout", p.name or design.name, meta,
            {"gray": Array(gray.astype(np.uint16), "1", pitch=info.pitch, origin=info.origin)})
