"""Single-FFT Fresnel, Fraunhofer and focal plane refuse what would alias, against the square aperture.

The Fresnel field of a square aperture ``[x0, x1] x [y0, y1]`` is separable and analytic (Goodman,
Introduction to Fourier Optics, 3rd ed., sec. 4.5.1):
``U = exp(ikz) u(x) u(y)``, ``u(x) = [C(t1) - C(t0) + i (S(t1) - S(t0))] / sqrt(2i)`` with
``t = sqrt(2 / (lambda z)) (edge - x)`` and C, S the Fresnel integrals; its Fraunhofer field is
``exp(ikz) exp(i pi u^2/(lambda z)) / (i lambda z)`` times the Fourier transform of the aperture.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.special import fresnel

from labflow.errors import SamplingError
from labflow.optics import Grid, focal_plane, fraunhofer, fresnel_output_grid, fresnel_single_fft

LAMBDA = 0.5e-6
GRID = Grid.centered((256, 256), 1e-6)
HALF = 32  # the aperture covers pixels -32..31 per axis: 64 um, edges on pixel boundaries


def square_aperture(grid: Grid = GRID, half: int = HALF) -> tuple[torch.Tensor, tuple[float, float]]:
    inside = (np.abs(grid.x + 0.5e-6) < half * 1e-6)  # pixel centres -31.5..31.5 um, shifted by the grid
    mask = torch.as_tensor(inside[:, None] & inside[None, :], dtype=torch.complex128)
    d = grid.pitch[1]
    x = grid.x[inside]
    return mask, (float(x.min() - d / 2), float(x.max() + d / 2))


def fresnel_1d(x: np.ndarray, edges: tuple[float, float], z: float) -> np.ndarray:
    scale = math.sqrt(2 / (LAMBDA * z))
    s1, c1 = fresnel(scale * (edges[1] - x))
    s0, c0 = fresnel(scale * (edges[0] - x))
    return ((c1 - c0) + 1j * (s1 - s0)) / np.sqrt(2j)


def test_fresnel_square_aperture_matches_the_analytic_field_when_sampled_well() -> None:
    # the chirp of the 64 um aperture is below Nyquist from z = 2 dx 32 um / lambda = 128 um; at
    # z = 2 mm (Fresnel number 4) the FFT output pitch is lambda z / (N dx) = 3.9 um
    z = 2e-3
    field, edges = square_aperture()
    out = fresnel_single_fft(field, GRID, LAMBDA, z)
    grid_out = fresnel_output_grid(GRID, LAMBDA, z)
    expected = np.abs(fresnel_1d(grid_out.y, edges, z)[:, None] * fresnel_1d(grid_out.x, edges, z)[None, :])
    error = np.abs(out.abs().numpy() - expected).max() / expected.max()
    # midpoint-rule sum of a chirp over 1 um pixels: error ~ (pi dx u / (lambda z))^2 / 6 at the
    # window's edge; measured 9e-3 over the whole window
    assert error < 0.02


def test_fresnel_input_chirp_below_nyquist_is_refused_with_numbers() -> None:
    field, edges = square_aperture()
    z = 60e-6  # needs z >= 2 * 1 um * 32 um / 0.5 um = 128 um
    unchecked = fresnel_single_fft(field, GRID, LAMBDA, z, check=False)
    grid_out = fresnel_output_grid(GRID, LAMBDA, z)
    expected = np.abs(fresnel_1d(grid_out.y, edges, z)[:, None] * fresnel_1d(grid_out.x, edges, z)[None, :])
    assert np.abs(unchecked.abs().numpy() - expected).max() / expected.max() > 0.5  # aliased: measured 5.2
    with pytest.raises(SamplingError,
                       match=r"input chirp aliases at z = 6e-05 m.*\|y\| = 3\.2e-05 m.*z >= 0\.000128 m"):
        fresnel_single_fft(field, GRID, LAMBDA, z)
    # a batch refuses its worst member; a tensor distance is read the same
    with pytest.raises(SamplingError, match="input chirp"):
        fresnel_single_fft(field, GRID, LAMBDA, torch.tensor([[2e-3], [60e-6]], dtype=torch.float64),
                           output_grid=Grid.centered((8, 8), 2e-6))


def test_output_grid_beyond_the_alias_period_shows_ghosts_and_is_refused() -> None:
    field, edges = square_aperture()
    z = 2e-3
    period = LAMBDA * z / GRID.pitch[1]  # 1 mm: the discrete sum repeats every lambda z / dx
    line = Grid((1, 5), (1e-9, period / 2), (0.0, -period))  # x = -P, -P/2, 0, P/2, P
    unchecked = fraunhofer(field, GRID, LAMBDA, z, output_grid=line, check=False).abs()[0].numpy()
    # Fraunhofer truth at u = P: 64 um sinc(64 um P / (lambda z)) = sinc(64) = 0; the sum gives the peak
    assert unchecked[4] / unchecked[2] > 0.98 and unchecked[0] / unchecked[2] > 0.98
    for call in (fraunhofer, focal_plane, fresnel_single_fft):
        with pytest.raises(SamplingError, match=r"repeats the field every lambda z / d = 0\.001 m along x.*"
                                                r"from -0\.001 to 0\.001 m, beyond \+-0\.0005 m"):
            call(field, GRID, LAMBDA, z, output_grid=line)


def test_output_grid_inside_the_alias_window_passes_at_both_ends() -> None:
    field, _ = square_aperture()
    z = 2e-3
    period = LAMBDA * z / GRID.pitch[1]
    edge = Grid((3, 3), (period / 2, period / 2), (-0.5 * period,) * 2)  # samples at -P/2, 0, +P/2
    assert fraunhofer(field, GRID, LAMBDA, z, output_grid=edge).shape == (3, 3)
    # the sinc of the aperture along one axis:
    #   |U(u)| = dx dy / (lambda z) |sum_j exp(-2 pi i x_j u / (lambda z))|
    axis = Grid((1, 9), (1e-9, 20e-6), (0.0, -80e-6))  # x = -80 um .. 80 um
    u = fraunhofer(field, GRID, LAMBDA, z, output_grid=axis).abs()[0].numpy()
    a = 64e-6
    expected = a * a / (LAMBDA * z) * np.abs(np.sinc(a * axis.x / (LAMBDA * z)))
    # the pixel sum is a Dirichlet kernel, the sinc times 1 - (pi dx u / (lambda z))^2 / 6 + ...: within
    # 1e-3 of the peak here (measured 3.2e-4)
    assert np.abs(u - expected).max() < 1e-3 * expected.max()
