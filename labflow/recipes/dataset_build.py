"""Recipe ``dataset.build``: aligned (layout, AFM) crops for litho-model training, from registered scans."""

from __future__ import annotations

from dataclasses import dataclass

from labflow.errors import InputError
from labflow.recipes._runtime.runner import RunContext
from labflow.store import Array


@dataclass(frozen=True)
class Params:
    """Parameters (SI). ``scans``: ``afm_scan`` records made by ``afm.register``.

    Inputs are the heights the layout writes on the litho model's input grid, ``input_pitch_m``:
    gray level × ``level_height_m``, or the depth its contrast-curve parent maps each level to.
    Targets are the registered AFM heights on its output grid, ``output_pitch_m`` (input pitch /
    r), in the layout's sense: a scan registered with polarity −1 (the resist master, whose pits
    are the written depth) enters negated. Crops are ``crop_px`` input pixels square, every
    ``stride_px`` (default: ``crop_px``), kept only where the scan covers the whole crop. An output
    pitch finer than a registered scan's pitch is refused: its targets would be repeated pixels.
    """

    scans: tuple[str, ...]
    input_pitch_m: float
    output_pitch_m: float
    crop_px: int = 64
    stride_px: int = 0
    name: str = "pairs"


def run(ctx: RunContext, p: Params) -> None:
    """Cut aligned crops from each registered scan and its layout into one ``dataset`` record."""
    import numpy as np

    from labflow.afm.pairs import Cropping, cut_pairs
    from labflow.recipes._runtime.inputs import written_depth

    cropping = Cropping(p.input_pitch_m, p.output_pitch_m, p.crop_px, p.stride_px)
    inputs, targets, pairs = [], [], []
    for ref in p.scans:
        scan = ctx.input(ref, "afm_scan")
        reg = scan.metadata.get("registration")
        if not reg:
            raise InputError(f"{scan.ref} is not registered to a layout; run `labflow afm register` first")
        layout = ctx.input(reg["layout"], "layout")
        sign = -1 if reg.get("polarity", 1) < 0 else 1  # -1: the master, whose pits are the written depth
        cut = cut_pairs(written_depth(ctx, layout), layout.metadata["pitch_m"], sign * scan.read("height"),
                        scan.read("valid"), scan.metadata["pitch_m"], cropping, scan.ref)
        inputs.append(cut.inputs)
        targets.append(cut.targets)
        pairs += [{"scan": scan.id, "layout": layout.id, "crop_px": corner, "target_sign": sign}
                  for corner in cut.corners.tolist()]
    if not pairs:
        raise InputError(f"no {p.crop_px} px crop lies fully inside the registered scans; use a smaller "
                         f"crop_px")
    ctx.put("dataset", p.name, {
        "input_pitch_m": [p.input_pitch_m] * 2, "output_pitch_m": [p.output_pitch_m] * 2, "pairs": pairs,
        "extra": {"upsample_ratio": cropping.r, "crop_px": p.crop_px, "stride_px": cropping.stride}},
        {"inputs": Array(np.concatenate(inputs), "m", pitch=(p.input_pitch_m,) * 2),
         "targets": Array(np.concatenate(targets), "m", pitch=(p.output_pitch_m,) * 2)})
