"""Recipe ``dataset.build``: aligned (layout, AFM) crops for litho-model training, from registered scans."""

from __future__ import annotations

from dataclasses import dataclass

from labflow.errors import InputError
from labflow.recipes.runner import RunContext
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

    from labflow.optics.grid import Grid, integer_ratio, resample
    from labflow.recipes.simulate_psf import written_depth

    r, coarser = integer_ratio(p.input_pitch_m, p.output_pitch_m)
    if coarser != 1:
        raise InputError(f"output pitch {p.output_pitch_m:g} m is coarser than the input pitch "
                         f"{p.input_pitch_m:g} m; the litho model predicts at the input pitch / r")
    stride = p.stride_px or p.crop_px
    inputs, targets, pairs = [], [], []
    for ref in p.scans:
        scan = ctx.input(ref, "afm_scan")
        reg = scan.metadata.get("registration")
        if not reg:
            raise InputError(f"{scan.ref} is not registered to a layout; run `labflow afm register` first")
        layout = ctx.input(reg["layout"], "layout")
        written = written_depth(ctx, layout)
        lay_grid = Grid(written.shape, tuple(layout.metadata["pitch_m"]))
        x = resample(written, lay_grid, lay_grid.resampled(p.input_pitch_m), mode="nearest")
        sign = int(np.sign(reg.get("polarity", 1)))  # -1: the master, whose pits are the written depth
        z, valid = sign * scan.read("height"), scan.read("valid")
        scan_grid = Grid(z.shape, tuple(scan.metadata["pitch_m"]))
        if p.output_pitch_m < min(scan_grid.pitch) * (1 - 1e-9):
            raise InputError(
                f"{scan.ref} is registered at {max(scan_grid.pitch) * 1e9:g} nm per pixel; targets at "
                f"{p.output_pitch_m * 1e9:g} nm would repeat its pixels, not measure finer detail. Use an "
                f"output pitch of at least {max(scan_grid.pitch) * 1e9:g} nm, or register the raw scan "
                f"finer (labflow afm register --upsample N) if it was sampled finer than the layout")
        out_grid = scan_grid.resampled(p.output_pitch_m)
        y = resample(z, scan_grid, out_grid, mode="area")
        ok = resample(valid.astype(np.float64), scan_grid, out_grid, mode="area") > 0.999
        if y.shape != (x.shape[0] * r, x.shape[1] * r):
            raise InputError(f"{scan.ref} on the output grid is {y.shape}, but {layout.ref} on the input "
                             f"grid is {x.shape} x {r}; register the scan to this layout again")
        for y0 in range(0, x.shape[0] - p.crop_px + 1, stride):
            for x0 in range(0, x.shape[1] - p.crop_px + 1, stride):
                out = np.s_[y0 * r:(y0 + p.crop_px) * r, x0 * r:(x0 + p.crop_px) * r]
                if ok[out].all():
                    inputs.append(x[y0:y0 + p.crop_px, x0:x0 + p.crop_px])
                    targets.append(y[out])
                    pairs.append({"scan": scan.id, "layout": layout.id, "crop_px": [y0, x0],
                                  "target_sign": sign})
    if not pairs:
        raise InputError(f"no {p.crop_px} px crop lies fully inside the registered scans; use a smaller "
                         f"crop_px")
    ctx.put("dataset", p.name, {
        "input_pitch_m": [p.input_pitch_m] * 2, "output_pitch_m": [p.output_pitch_m] * 2, "pairs": pairs,
        "extra": {"upsample_ratio": r, "crop_px": p.crop_px, "stride_px": stride}},
        {"inputs": Array(np.stack(inputs).astype(np.float32), "m", pitch=(p.input_pitch_m,) * 2),
         "targets": Array(np.stack(targets).astype(np.float32), "m", pitch=(p.output_pitch_m,) * 2)})
