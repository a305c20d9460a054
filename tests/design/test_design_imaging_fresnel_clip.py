"""The Fresnel baseline of an imaging design clipped to a height range below one 2π height."""

from __future__ import annotations

import torch

from labflow.design.forward import LithoStage
from labflow.design.imaging import ImagingForward, Lens, Spectrum
from labflow.litho.neural import Conventional
from labflow.optics import get_material


def test_the_fresnel_heights_are_clipped_to_the_height_range_and_unchanged_below_it():
    silica = get_material("fused silica")
    fw = ImagingForward(
        LithoStage(Conventional(), 2e-6, 2e-6),
        2e-6,
        silica,
        Spectrum.even(450e-9, 650e-9, 3),
        Lens(2.5e-3, 128e-6),
        4e-6,
        9,
    )
    full = fw.fresnel_heights(550e-9)
    top = 0.6 * float(full.max())
    clipped = fw.fresnel_heights(550e-9, top)
    assert float(clipped.max()) == top and float(clipped.min()) >= 0
    below = full <= top
    assert bool(below.any()) and bool((~below).any())
    torch.testing.assert_close(clipped[below], full[below], rtol=0, atol=0)
    assert bool((clipped[~below] == top).all())
