"""Aligned (layout, AFM) training pairs cut from a scan registered onto its layout's grid.

The input of a pair is the depth the layout writes, on the litho model's input grid; its target is
the registered AFM height on the output grid (input pitch / r), over the same footprint. Crops are
kept only where the scan covers every target pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labflow.errors import InputError
from labflow.optics.grid import Grid, integer_ratio, resample

FULL_COVER = 0.999  # an output pixel counts as measured when this share of its area is


@dataclass(frozen=True)
class Cropping:
    """Where pairs are sampled: ``input_pitch`` and ``output_pitch`` (m, an integer ratio r, output
    not coarser), crops ``crop_px`` input pixels square every ``stride_px`` (0: ``crop_px``)."""

    input_pitch: float
    output_pitch: float
    crop_px: int
    stride_px: int = 0

    def __post_init__(self) -> None:
        if self.crop_px < 1 or self.stride < 1:
            raise InputError(f"dataset.build: crop_px = {self.crop_px} and stride_px = {self.stride} must be "
                             f">= 1")
        if integer_ratio(self.input_pitch, self.output_pitch)[1] != 1:
            raise InputError(f"output pitch {self.output_pitch:g} m is coarser than the input pitch "
                             f"{self.input_pitch:g} m; the litho model predicts at the input pitch / r")

    @property
    def stride(self) -> int:
        """Step between crops, input pixels."""
        return self.stride_px or self.crop_px

    @property
    def r(self) -> int:
        """Upsampling ratio input pitch / output pitch."""
        return integer_ratio(self.input_pitch, self.output_pitch)[0]


@dataclass(frozen=True)
class Pairs:
    """Crops cut from one scan: ``inputs`` (n, c, c) and ``targets`` (n, rc, rc), float32 metres, and
    ``corners`` (n, 2): the (row, column) of each crop's first pixel on the input grid."""

    inputs: np.ndarray
    targets: np.ndarray
    corners: np.ndarray


def cut_pairs(written: np.ndarray, layout_pitch: tuple[float, float], height: np.ndarray, valid: np.ndarray,
              scan_pitch: tuple[float, float], cropping: Cropping, where: str = "scan") -> Pairs:
    """Every crop of a registered scan that the scan covers in full.

    Parameters
    ----------
    written : numpy.ndarray
        Depth the layout writes on its own grid, metres (:func:`labflow.litho.written.written_depth`).
    layout_pitch : (float, float)
        The layout's pitch, metres; ``written`` is nearest-upsampled to the input pitch.
    height : numpy.ndarray
        The scan on the layout's footprint (``afm.register``), in the layout's sense (a master's
        scan negated), metres; area-averaged to the output pitch.
    valid : numpy.ndarray
        Where the scan measured, same shape as ``height``.
    scan_pitch : (float, float)
        The registered scan's pitch, metres (the layout pitch / its upsampling).
    cropping : Cropping
        Pitches and crop sizes.
    where : str
        The scan, for messages.

    Raises
    ------
    InputError
        If the output pitch is finer than the scan's (targets would repeat its pixels, not measure
        finer detail), or the scan does not cover the layout's footprint.
    """
    c, r, stride = cropping.crop_px, cropping.r, cropping.stride
    if cropping.output_pitch < min(scan_pitch) * (1 - 1e-9):
        coarse = max(scan_pitch) * 1e9
        raise InputError(
            f"{where} is registered at {coarse:g} nm per pixel; targets at {cropping.output_pitch * 1e9:g} "
            f"nm would repeat its pixels, not measure finer detail. Use an output pitch of at least "
            f"{coarse:g} nm, or register the raw scan finer (labflow afm register --upsample N) if it was "
            f"sampled finer than the layout")
    lay_grid = Grid(written.shape, (layout_pitch[0], layout_pitch[1]))
    x = resample(np.asarray(written, np.float64), lay_grid, lay_grid.resampled(cropping.input_pitch),
                 mode="nearest")
    scan_grid = Grid(height.shape, (scan_pitch[0], scan_pitch[1]))
    out_grid = scan_grid.resampled(cropping.output_pitch)
    y = resample(np.asarray(height, np.float64), scan_grid, out_grid, mode="area")
    ok = resample(np.asarray(valid, np.float64), scan_grid, out_grid, mode="area") > FULL_COVER
    if y.shape != (x.shape[0] * r, x.shape[1] * r):
        raise InputError(f"{where} on the output grid is {y.shape}, but its layout on the input grid is "
                         f"{x.shape} x {r}; register the scan to this layout again")
    starts = [(y0, x0) for y0 in range(0, x.shape[0] - c + 1, stride)
              for x0 in range(0, x.shape[1] - c + 1, stride)]
    corners = [(y0, x0) for y0, x0 in starts if ok[y0 * r:(y0 + c) * r, x0 * r:(x0 + c) * r].all()]
    inputs = np.zeros((len(corners), c, c), np.float32)
    targets = np.zeros((len(corners), r * c, r * c), np.float32)
    for i, (y0, x0) in enumerate(corners):
        inputs[i] = x[y0:y0 + c, x0:x0 + c]
        targets[i] = y[y0 * r:(y0 + c) * r, x0 * r:(x0 + c) * r]
    return Pairs(inputs, targets, np.array(corners, np.int64).reshape(-1, 2))
