"""Propagators against analytic optics: Gaussian beams, the Airy disk, Talbot images, energy,
reversibility and direct Rayleigh-Sommerfeld integration."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.special import j1

from labflow.optics import (
    Grid,
    angular_spectrum,
    focal_plane,
    fraunhofer,
    fresnel_single_fft,
    fresnel_transfer,
    lens_phase,
    unit_phasor,
)


def coords(grid: Grid) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.tensor(grid.y)[:, None], torch.tensor(grid.x)[None, :]


def gaussian(grid: Grid, waist: float, center: tuple[float, float] = (0.0, 0.0)) -> torch.Tensor:
    y, x = coords(grid)
    return torch.exp(-((y - center[0]) ** 2 + (x - center[1]) ** 2) / waist**2).to(torch.complex128)


def relative_l2(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(torch.linalg.vector_norm(a - b) / torch.linalg.vector_norm(b))


# A 20 um waist at 1 um wavelength: k w0 = 126, so the paraxial Gaussian-beam formulas that serve as
# the oracle differ from exact scalar diffraction by O(1/(k w0)^2) ~ 1e-4.
WAIST, WAVELENGTH = 20e-6, 1e-6
RAYLEIGH = math.pi * WAIST**2 / WAVELENGTH
GAUSS_GRID = Grid.centered((256, 256), 2e-6)


@pytest.mark.parametrize("z_over_zr", [0.5, 1.0, 1.9])
def test_gaussian_beam_waist_and_gouy_phase(z_over_zr: float) -> None:
    z = z_over_zr * RAYLEIGH
    u = angular_spectrum(gaussian(GAUSS_GRID, WAIST), GAUSS_GRID, WAVELENGTH, z)
    y, x = coords(GAUSS_GRID)
    intensity = u.abs() ** 2
    width = 2 * torch.sqrt((intensity * x**2).sum() / intensity.sum())  # w = 2 sigma_x for exp(-2r^2/w^2)
    expected = WAIST * math.sqrt(1 + z_over_zr**2)
    # tolerance 1e-3: 10x the paraxial-model error, far below a wrong distance or pitch (>1e-2)
    assert float(width) == pytest.approx(expected, rel=1e-3)
    centre = u[128, 128] * np.exp(-2j * math.pi * z / WAVELENGTH)  # remove the plane-wave phase k z
    assert float(np.angle(centre.numpy())) == pytest.approx(-math.atan(z_over_zr), abs=1e-3)


def test_fresnel_propagators_agree_with_gaussian_beam_on_axis_amplitude() -> None:
    z = 1.0 * RAYLEIGH
    expected = 1 / math.sqrt(2)  # |U(0, z_R)| = w0 / w(z_R)
    for u in (
        fresnel_transfer(gaussian(GAUSS_GRID, WAIST), GAUSS_GRID, WAVELENGTH, z),
        fresnel_single_fft(gaussian(GAUSS_GRID, WAIST), GAUSS_GRID, WAVELENGTH, z, output_grid=GAUSS_GRID),
    ):
        # paraxial model error ~1e-4 as above; 1e-3 catches a missing 1/(i lambda z) or dx dy factor
        assert float(u[128, 128].abs()) == pytest.approx(expected, rel=1e-3)


def test_fraunhofer_far_field_of_gaussian() -> None:
    # far field of exp(-r^2/w0^2): |U(u)| = (pi w0^2 / (lambda z)) exp(-(pi w0 u / (lambda z))^2)
    z = 50 * RAYLEIGH
    u = fraunhofer(gaussian(GAUSS_GRID, WAIST), GAUSS_GRID, WAVELENGTH, z)
    out = Grid.centered(GAUSS_GRID.shape, WAVELENGTH * z / (256 * 2e-6))
    y, x = coords(out)
    scale = math.pi * WAIST / (WAVELENGTH * z)  # 1/m
    expected = math.pi * WAIST**2 / (WAVELENGTH * z) * torch.exp(-(scale**2) * (x**2 + y**2))
    # the Gaussian is sampled at 10 px per waist, so the discrete sum equals the integral to ~1e-15
    assert float((u.abs() - expected).abs().max() / expected.max()) < 1e-9


def airy_intensity(r: np.ndarray, wavelength: float, focal: float, diameter: float) -> np.ndarray:
    v = math.pi * diameter * r / (wavelength * focal)
    v = np.where(v == 0, 1e-12, v)
    return (2 * j1(v) / v) ** 2


def circular_aperture(grid: Grid, diameter: float) -> torch.Tensor:
    y, x = coords(grid)
    return ((x**2 + y**2) <= (diameter / 2) ** 2).to(torch.complex128)


def test_focal_plane_first_airy_zero_within_one_percent() -> None:
    wavelength, focal, diameter = 0.55e-6, 5e-3, 0.4e-3
    grid = Grid.centered((512, 512), 1e-6)  # 400 px across the pupil: pixelation shifts the zero < 0.3 %
    zero = 1.22 * wavelength * focal / diameter
    line = Grid((1, 2001), (1e-9, 2 * zero / 2000))  # x from 0 to 2 zero
    u = focal_plane(circular_aperture(grid, diameter), grid, wavelength, focal, output_grid=line)
    profile = (u.abs() ** 2)[0].numpy()
    first_min = int(np.argmax(np.diff(profile) > 0))  # first index where the profile rises again
    assert line.x[first_min] == pytest.approx(zero, rel=0.01)


def test_lens_focused_by_asm_matches_airy_pattern() -> None:
    wavelength, focal, diameter = 0.5e-6, 2e-3, 0.2e-3
    grid = Grid.centered((512, 512), 0.5e-6)
    lens = unit_phasor(lens_phase(grid, wavelength, focal), torch.complex128)
    pupil = circular_aperture(grid, diameter) * lens
    # hard pupil edge: tails lost are < 1e-3
    u = angular_spectrum(pupil, grid, wavelength, focal, check=False)
    profile = (u.abs() ** 2)[256, 256:].numpy()
    r = grid.x[256:]
    expected = airy_intensity(r, wavelength, focal, diameter)
    # 2 % of the peak: the pupil is pixelated (400 px across) and the band limit drops its far tails
    assert np.max(np.abs(profile / profile[0] - expected)) < 0.02
    zero = 1.22 * wavelength * focal / diameter
    i = int(np.argmin(profile[: int(1.5 * zero / grid.pitch[1])]))
    a, b, c = profile[i - 1 : i + 2]
    refined = r[i] + 0.5 * (a - c) / (a - 2 * b + c) * grid.pitch[1]  # parabola through the minimum
    assert refined == pytest.approx(zero, rel=0.01)


def test_broadband_psf_on_one_sensor_pitch_scales_with_wavelength() -> None:
    wavelengths = torch.tensor([0.45e-6, 0.55e-6, 0.65e-6])
    focal, diameter = 5e-3, 0.4e-3
    grid = Grid.centered((512, 512), 1e-6)
    sensor = Grid((1, 1501), (1e-9, 0.02e-6))  # x from 0 to 30 um
    u = focal_plane(circular_aperture(grid, diameter), grid, wavelengths, focal, output_grid=sensor)
    assert u.shape == (3, 1, 1501)
    for k, lam in enumerate(wavelengths.tolist()):
        profile = (u[k, 0].abs() ** 2).numpy()
        first_min = int(np.argmax(np.diff(profile) > 0))
        assert sensor.x[first_min] == pytest.approx(1.22 * lam * focal / diameter, rel=0.01)


def test_energy_is_conserved_within_the_band() -> None:
    grid = Grid.centered((128, 128), 1e-6)
    generator = torch.Generator().manual_seed(0)
    noise = torch.randn(128, 128, dtype=torch.complex128, generator=generator)
    fy_1d, fx_1d = grid.frequencies()
    fy, fx = torch.tensor(fy_1d)[:, None], torch.tensor(fx_1d)[None, :]
    band = (fy**2 + fx**2) < (0.15e6) ** 2  # |f| < 0.15 cycles/um: angles < 5 deg at 0.55 um
    field = torch.fft.ifft2(torch.fft.fft2(noise) * band) * gaussian(grid, 15e-6)
    u = angular_spectrum(field, grid, 0.55e-6, 100e-6)
    # light moves <= 100 um * tan(5 deg) ~ 9 um; the 15 um envelope is exp(-36) at the window edge
    energy_in, energy_out = float((field.abs() ** 2).sum()), float((u.abs() ** 2).sum())
    assert energy_out == pytest.approx(energy_in, rel=1e-6)


def test_forward_then_backward_returns_the_field() -> None:
    grid = Grid.centered((128, 128), 1e-6)
    field = gaussian(grid, 12e-6, center=(5e-6, -8e-6)) * torch.exp(1j * torch.tensor(grid.x)[None, :] * 2e5)
    there = angular_spectrum(field, grid, 0.6e-6, 200e-6)
    back = angular_spectrum(there, grid, 0.6e-6, -200e-6)
    # everything stays in the window and in the band, so only float64 FFT rounding remains
    assert relative_l2(back, field) < 1e-9


def test_talbot_self_image() -> None:
    period, wavelength = 16e-6, 0.5e-6
    grid = Grid.centered((8, 256), (1e-6, 1e-6))  # 16 periods along x: periodic, so no padding
    y, x = coords(grid)
    field = (1 + 0.5 * torch.cos(2 * math.pi * x / period)).expand(8, 256).to(torch.complex128)
    z_talbot = 2 * period**2 / wavelength
    image = angular_spectrum(field, grid, wavelength, z_talbot, padding=1)
    half = angular_spectrum(field, grid, wavelength, z_talbot / 2, padding=1)
    intensity = (field.abs() ** 2)[0]
    # paraxial z_T differs from the exact cosine-grating Talbot distance by 0.02 %, a 1e-3 rad phase
    assert float(((image.abs() ** 2)[0] - intensity).abs().max()) < 1e-2
    shifted = torch.roll(intensity, shifts=8)  # half a period: the contrast-reversed image at z_T / 2
    assert float(((half.abs() ** 2)[0] - shifted).abs().max()) < 1e-2
    quarter = angular_spectrum(field, grid, wavelength, z_talbot / 4, padding=1)
    assert float(((quarter.abs() ** 2)[0] - intensity).abs().max()) > 0.3  # not a self-image there


def rayleigh_sommerfeld(source, pitch, points, wavelength, z):
    """Direct RS first-kind integral U(P) = (1/2pi) sum U (z/r)(1/r - ik) exp(ikr)/r dA (numpy)."""
    (ys, xs, values) = source
    k = 2 * math.pi / wavelength
    out = []
    for py, px in points:
        r = np.sqrt((py - ys) ** 2 + (px - xs) ** 2 + z**2)
        kernel = (z / r) * (1 / r - 1j * k) * np.exp(1j * k * r) / r
        out.append(np.sum(values * kernel) * pitch**2 / (2 * math.pi))
    return np.array(out)


def test_band_limited_asm_matches_direct_rayleigh_sommerfeld() -> None:
    # A 1 um waist at 633 nm diverges at ~0.2 rad: non-paraxial, where Fresnel would be off by ~1e-2.
    wavelength, waist, z = 0.633e-6, 1e-6, 10e-6
    grid = Grid.centered((128, 128), 0.25e-6)
    u = angular_spectrum(gaussian(grid, waist), grid, wavelength, z).numpy()
    # reference: the analytic source on its own finer quadrature grid (0.125 um, +-5 um: exp(-25) cut)
    q = np.arange(-40, 41) * 0.125e-6
    qy, qx = np.meshgrid(q, q, indexing="ij")
    source = (qy.ravel(), qx.ravel(), np.exp(-(qy.ravel() ** 2 + qx.ravel() ** 2) / waist**2))
    rng = np.random.default_rng(1)
    idx = [(64, j) for j in range(0, 128, 4)] + [tuple(p) for p in rng.integers(32, 96, size=(40, 2))]
    points = [(grid.y[i], grid.x[j]) for i, j in idx]
    reference = rayleigh_sommerfeld(source, 0.125e-6, points, wavelength, z)
    ours = np.array([u[i, j] for i, j in idx])
    # both are spectrally accurate for this smooth source; 1e-4 of the peak bounds the difference
    assert np.max(np.abs(ours - reference)) / np.max(np.abs(reference)) < 1e-4
