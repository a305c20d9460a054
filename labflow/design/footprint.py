"""Peak memory estimates of the designs and trainings, bytes, from their sizes alone (nothing allocated).

Recipes refuse parameters whose estimate exceeds the memory available before any work starts
(:func:`labflow.recipes._runtime.params.check_memory`). Each figure is a per-sample cost times a sample count;
the per-sample costs were read from the runs' ``peak_memory_bytes`` (above the memory at start) and
rounded up, so an estimate errs towards refusing: a conventional ``design.hologram`` of 1536² px
peaked 844 MB and of 512² px 341 MB, ~240 B per added simulation pixel; ``design.imaging`` of a
0.2 mm aperture at 2 µm (100² px) peaked 298 MB with 8 channels and 370 MB with 64, ~128 B per
pixel and channel, and of 2 mm (1000² px) with 3 channels 720 MB, ~36 B per pixel besides (the
~300 MB of torch itself is common to every run and left out).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

HOLOGRAM_BYTES_PER_PIXEL = 256
"""Adam through the forward model: relief, field, 2×-padded spectrum, far field, their gradients."""
IMAGING_BYTES_PER_PIXEL = 48
IMAGING_BYTES_PER_PIXEL_CHANNEL = 160
"""Relief and mask per simulation pixel, plus per channel its field, padded spectrum, |U|² and
their gradients."""


def hologram_bytes(design_px: int, ratio: float) -> int:
    """A hologram design of ``design_px``² writer pixels simulated ``ratio`` times finer, bytes."""
    side = int(design_px * max(ratio, 1.0))
    return HOLOGRAM_BYTES_PER_PIXEL * side * side


def imaging_bytes(simulation_px: int, channels: int, sensor_px: int) -> int:
    """A broadband imaging design of ``simulation_px``² simulation pixels and ``channels``
    wavelengths, with a PSF of ``sensor_px``² sensor pixels per channel, bytes."""
    per_pixel = IMAGING_BYTES_PER_PIXEL + IMAGING_BYTES_PER_PIXEL_CHANNEL * channels
    grid = simulation_px * simulation_px * per_pixel
    return grid + 16 * channels * sensor_px * sensor_px


def training_bytes(batch: int, crop: int, ratio: int, f0: int, fi: int, n_blocks: int) -> int:
    """One step of the neural litho model (Table S1) on ``batch`` crops of ``crop``² input pixels,
    output ``ratio`` times finer, bytes: its ``2 n_blocks + 2`` convolutions run on the input grid
    (float32 activations of up to ``max(f0, fi)`` channels, kept for the backward pass with their
    gradients and the ReLUs' outputs, ×3), the last one with ``ratio``² channels that PixelShuffle
    spreads on the output grid (with the target, the loss and their gradients, ×4)."""
    pixels = batch * crop * crop
    return 12 * pixels * max(f0, fi, 1) * (2 * n_blocks + 2) + 16 * pixels * max(ratio, 1) ** 2


def layouts_bytes(count: int, side_px: int) -> int:
    """``count`` float64 layouts of ``side_px``² pixels, bytes."""
    return 8 * count * side_px * side_px


def blur_bytes(side_px: int, sigma_px: float, batch: int) -> int:
    """The physical litho model's Gaussian blur of ``batch`` images of ``side_px``² pixels, padded by
    its kernel's half-width ``ceil(4 sigma_px)`` each side: float32, with gradients (×4), bytes."""
    padded = side_px + 2 * math.ceil(4 * sigma_px)
    return 16 * max(batch, 1) * padded * padded


def blur_pitch_bytes(crop_px: int, ratio: int, sigma_m: float, output_pitch_m: Sequence[float],
                     batch: int) -> int:
    """:func:`blur_bytes` of one training step of the physical litho model: ``batch`` crops of
    ``crop_px``² input pixels predicted ``ratio`` times finer, on an output grid of pitch
    ``output_pitch_m`` (dy, dx) metres, blurred by σ = ``sigma_m`` metres (in pixels of the finer axis),
    bytes."""
    return blur_bytes(crop_px * ratio, sigma_m / min(output_pitch_m), batch)


def physical_fit_bytes(layout_px: int, design_pitch: float, simulation_pitch: float, sigma: float,
                       n_layouts: int) -> int:
    """:func:`blur_bytes` of the physical litho model fitted to ``n_layouts`` layouts, bytes.

    Parameters
    ----------
    layout_px : int
        Side of each layout, writer (design) pixels.
    design_pitch, simulation_pitch : float
        Writer pitch and the pitch of the simulation grid the blur runs on, metres.
    sigma : float
        Standard deviation of the Gaussian blur, metres.
    n_layouts : int
        Layouts blurred at once (the fit's full batch).
    """
    side = int(layout_px * (design_pitch / simulation_pitch))
    return blur_bytes(side, sigma / simulation_pitch, n_layouts)


def hologram_pitch_bytes(design_px: int, design_pitch: float, simulation_pitch: float) -> int:
    """:func:`hologram_bytes` of a design at ``design_pitch`` simulated at ``simulation_pitch`` metres
    (0: on the design grid itself)."""
    return hologram_bytes(design_px, design_pitch / (simulation_pitch or design_pitch))


def imaging_aperture_bytes(aperture: float, simulation_pitch: float, channels: int, sensor_px: int) -> int:
    """:func:`imaging_bytes` of an aperture ``aperture`` metres wide simulated at ``simulation_pitch``."""
    return imaging_bytes(math.ceil(aperture / simulation_pitch), channels, sensor_px)
