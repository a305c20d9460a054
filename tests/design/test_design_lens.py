"""The Fresnel lens (labflow.design.lens): one wave of relief, zones at √(2mλf), and it focuses at f."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from labflow.design.lens import fresnel_lens
from labflow.optics import Grid, angular_spectrum, lens_phase, transmission
from labflow.optics.materials import ORMOCOMP

LAM, F, D, PITCH = 633e-9, 0.5e-3, 200e-6, 1e-6  # R² / (2λf) = 15.8 zones, within BL-ASM at 2x padding


@pytest.fixture(scope="module")
def lens():
    return fresnel_lens(PITCH, D, LAM, F, ORMOCOMP)


def test_the_relief_is_at_most_one_wave_and_zero_outside_the_aperture(lens):
    n = 200
    assert lens.grid.shape == (n, n) and lens.grid.pitch == (PITCH, PITCH)
    assert lens.grid.origin == pytest.approx((-(n - 1) / 2 * PITCH,) * 2, rel=1e-12)  # centre of pixel 0
    assert lens.grid.x[-1] == pytest.approx(-lens.grid.x[0], rel=1e-12)  # footprint centred on the axis
    one_wave = LAM / (float(ORMOCOMP.n(LAM)) - 1)
    assert float(lens.height.min()) >= 0 and float(lens.height.max()) < one_wave
    r2 = lens.grid.y[:, None] ** 2 + lens.grid.x[None, :] ** 2
    assert (lens.height.numpy()[r2 > (D / 2) ** 2] == 0).all()
    assert (lens.phase.numpy()[r2 > (D / 2) ** 2] == 0).all()


def test_zone_edges_lie_at_the_fresnel_radii(lens):
    """The wrapped phase −πr²/(λf) mod 2π jumps up by 2π where r² = 2mλf."""
    row = lens.phase.numpy()[100]  # y = +0.5 µm
    x = lens.grid.x
    jumps = x[1:][np.diff(row) > math.pi]
    right = np.sort(jumps[jumps > 0])
    y2 = lens.grid.y[100] ** 2
    radii = np.sqrt(2 * np.arange(1, 16) * LAM * F - y2)
    assert len(right) == 15
    np.testing.assert_allclose(right, radii, atol=PITCH)


def test_the_relief_transmits_the_ideal_lens_and_focuses_at_f(lens):
    """Wrapping by whole waves leaves exp(iφ) unchanged: inside the aperture the relief's transmission
    is the ideal thin lens's, and its focal plane has its peak on the axis and higher than at 0.8 f."""
    t = transmission(lens.height, LAM, ORMOCOMP, dtype=torch.complex128)
    ideal = torch.polar(torch.ones((), dtype=torch.float64), lens_phase(lens.grid, LAM, F))
    inside = torch.as_tensor(lens.grid.y[:, None] ** 2 + lens.grid.x[None, :] ** 2 <= (D / 2) ** 2)
    assert float((t - ideal)[inside].abs().max()) < 1e-9
    field = torch.where(inside, t, torch.zeros((), dtype=t.dtype)).to(torch.complex64)
    grid = Grid(lens.grid.shape, lens.grid.pitch, lens.grid.origin)
    lam = torch.tensor([LAM], dtype=torch.float64)
    focus, short = (angular_spectrum(field[None], grid, lam, z)[0].abs() ** 2 for z in (F, 0.8 * F))
    peak = np.unravel_index(int(focus.argmax()), focus.shape)
    assert abs(peak[0] - 99.5) <= 0.5 and abs(peak[1] - 99.5) <= 0.5  # on the axis: pixels 99/100
    assert float(focus.max()) > 4 * float(short.max())


def test_tile_memory_is_seven_float64_planes_of_one_tile_at_most():
    """The tiled design holds TILE_PLANES float64 planes of one tile: of the whole lens when it is smaller
    than a tile, of one tile whatever the lens's size otherwise, and never less than the height and phase
    planes of the largest tile it yields."""
    from labflow.design.lens import FresnelLensSpec, tile_memory_bytes

    assert tile_memory_bytes(1e-6, 200e-6, 0.0, 1024) == 7 * 8 * 200 * 200  # 200 samples across
    assert tile_memory_bytes(1e-6, 200e-6, 300e-6, 1024) == 7 * 8 * 300 * 300  # the window is wider
    one_tile = 7 * 8 * 1024**2
    assert tile_memory_bytes(1e-7, 0.1, 0.0, 1024) == tile_memory_bytes(1e-7, 1.0, 0.0, 1024) == one_tile
    spec = FresnelLensSpec(PITCH, 150e-6, LAM, F, ORMOCOMP)
    yielded = max(h.numel() * h.element_size() + phi.numel() * phi.element_size()
                  for _, h, phi in spec.tiles(64))
    assert yielded == 2 * 8 * 64 * 64 <= tile_memory_bytes(PITCH, 150e-6, 0.0, 64)
