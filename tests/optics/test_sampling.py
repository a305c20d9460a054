"""Sampling checks raise or warn with the numbers that matter."""

from __future__ import annotations

import math

import pytest
import torch

from labflow.errors import SamplingError
from labflow.optics import (
    Grid,
    SamplingWarning,
    angular_spectrum,
    asm_band_limit,
    asm_critical_distance,
    check_output_window,
    check_padding,
    check_phase_gradient,
    fresnel_critical_distance,
    fresnel_transfer,
    lens_phase,
)

GRID = Grid.centered((64, 64), 2e-6)


def test_fresnel_critical_distance_formula_and_error() -> None:
    # z_c = P dx^2 / lambda with P = 128 padded samples: 128 * 4e-12 / 1e-6 = 512 um
    assert fresnel_critical_distance(GRID, 1e-6) == pytest.approx(512e-6)
    field = torch.ones(64, 64, dtype=torch.complex64)
    fresnel_transfer(field, GRID, 1e-6, 500e-6)
    with pytest.raises(SamplingError, match=r"z_c = .*0\.000512 m"):
        fresnel_transfer(field, GRID, 1e-6, 600e-6)


def test_asm_band_limit_formula() -> None:
    # f_lim = 1 / (lambda sqrt((2 z / (P dx))^2 + 1)); at the critical distance it equals 1/(2 dx)
    z_c = asm_critical_distance(GRID, 1e-6)
    assert asm_band_limit(GRID, 1e-6, z_c)[1] == pytest.approx(1 / (2 * 2e-6), rel=1e-12)
    assert asm_critical_distance(Grid.centered((8, 8), 0.4e-6), 1e-6) == math.inf


def test_asm_warns_only_when_the_band_limit_removes_field_energy() -> None:
    noise = torch.randn(64, 64, dtype=torch.complex128, generator=torch.Generator().manual_seed(0))
    far = 4 * asm_critical_distance(GRID, 1e-6)
    with pytest.warns(SamplingWarning, match=r"drops .*% of the field's spectral energy"):
        angular_spectrum(noise, GRID, 1e-6, far)
    y, x = torch.tensor(GRID.y)[:, None], torch.tensor(GRID.x)[None, :]
    smooth = torch.exp(-(x**2 + y**2) / (20e-6) ** 2).to(torch.complex128)  # all energy near f = 0
    angular_spectrum(smooth, GRID, 1e-6, far)  # filterwarnings=error: any warning would fail here


def test_phase_gradient_check_names_the_step_and_the_pitch_needed() -> None:
    wavelength, focal = 0.45e-6, 1e-3
    # lens phase step at the edge: pi r dx / (lambda f) * 2
    #   ~ 2 * pi * 64 um * 2 um / (0.45 um * 1 mm) ~ 1.8 rad
    assert check_phase_gradient(lens_phase(GRID, wavelength, focal), GRID) < math.pi
    steep = lens_phase(GRID, wavelength, 0.2e-3)
    with pytest.raises(SamplingError, match=r"limit pi at pitch 2e-06 m\); sample at <= "):
        check_phase_gradient(steep, GRID)
    with pytest.warns(SamplingWarning):
        check_phase_gradient(steep, GRID, on_violation="warn")


def test_output_window_must_contain_the_target() -> None:
    check_output_window(GRID, (0.0, 0.0), (100e-6, 100e-6))
    with pytest.raises(SamplingError, match="along x"):
        check_output_window(GRID, (0.0, 60e-6), (10e-6, 20e-6))  # x from 50 to 70 um; window ends at 64 um


def test_padding_adequacy() -> None:
    check_padding(GRID, 0.5e-6, 100e-6, padding=2)  # 100 um * tan(7.2 deg) = 12.6 um < 128 um margin
    with pytest.warns(SamplingWarning, match=r"use padding >= "):
        check_padding(GRID, 0.5e-6, 5e-3, padding=2)
    with pytest.raises(SamplingError, match="below 1"):
        check_padding(GRID, 0.5e-6, 1e-3, padding=0.5)
