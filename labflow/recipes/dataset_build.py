"""Recipe ``dataset.build``: aligned (layout, AFM) crops for litho-model training, from registered scans."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from labflow.errors import InputError
from labflow.recipes._runtime.runner import RunContext
from labflow.records import AfmScan, Dataset, Layout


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
    for ref in p.scans:  # a scan not in the store is refused before torch; noted as an input below, in order
        ctx.store.get(ref, "afm_scan")
    import numpy as np

    from labflow.afm.pairs import Cropping, cut_pairs
    from labflow.recipes._runtime.inputs import written_depth

    cropping = Cropping(p.input_pitch_m, p.output_pitch_m, p.crop_px, p.stride_px)
    inputs, targets = [], []
    pairs: list[dict[str, Any]] = []
    for ref in p.scans:
        scan = AfmScan.from_record(ctx.input(ref, "afm_scan"))
        reg = scan.registration
        if not reg:
            raise InputError(f"{scan.ref} is not registered to a layout; run `labflow afm register` first")
        stored = ctx.input(reg["layout"], "layout")
        layout = Layout.from_record(stored)
        cut = cut_pairs(written_depth(ctx, stored), layout.pitch_m, scan.layout_heights(),
                        scan.valid.read(), scan.pitch_m, cropping, scan.ref)
        inputs.append(cut.inputs)
        targets.append(cut.targets)
        sign = scan.layout_sign
        pairs.extend({"scan": scan.id, "layout": layout.id, "crop_px": corner, "target_sign": sign}
                     for corner in cut.corners.tolist())
    if not pairs:
        raise InputError(f"no {p.crop_px} px crop lies fully inside the registered scans; use a smaller "
                         f"crop_px")
    dataset = Dataset(input_pitch_m=(p.input_pitch_m, p.input_pitch_m),
                      output_pitch_m=(p.output_pitch_m, p.output_pitch_m), pairs=tuple(pairs),
                      extra={"upsample_ratio": cropping.r, "crop_px": p.crop_px,
                             "stride_px": cropping.stride})
    ctx.put("dataset", p.name, dataset.to_metadata(),
            {"inputs": dataset.grid_array("inputs", np.concatenate(inputs), "m"),
             "targets": dataset.grid_array("targets", np.concatenate(targets), "m")})
