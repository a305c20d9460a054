"""Batching, dtypes, caching and input errors of the propagators."""

from __future__ import annotations

import pytest
import torch

from labflow.errors import InputError
from labflow.optics import (
    Grid,
    TransferCache,
    angular_spectrum,
    fraunhofer,
    fresnel_output_grid,
    fresnel_single_fft,
)

GRID = Grid.centered((32, 32), 1e-6)
# float64: float32 would shift k z by ~1e-5 rad
LAMBDAS = torch.tensor([0.45e-6, 0.55e-6, 0.65e-6], dtype=torch.float64)


def field(*batch: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(0)
    y, x = torch.tensor(GRID.y)[:, None], torch.tensor(GRID.x)[None, :]
    envelope = torch.exp(-(x**2 + y**2) / (6e-6) ** 2)
    noise = torch.randn(*batch, 32, 32, generator=generator, dtype=torch.float64)
    return (envelope * noise).to(torch.complex64)


def test_batch_over_wavelengths_equals_one_call_per_wavelength() -> None:
    u = field()
    batched = angular_spectrum(u, GRID, LAMBDAS, 40e-6)
    assert batched.shape == (3, 32, 32) and batched.dtype == torch.complex64
    for k, lam in enumerate(LAMBDAS.tolist()):
        assert torch.allclose(batched[k], angular_spectrum(u, GRID, lam, 40e-6), atol=1e-6)


def test_wavelength_by_distance_outer_batch() -> None:
    z = torch.tensor([10e-6, 20e-6])
    out = angular_spectrum(field(), GRID, LAMBDAS[:, None], z)
    assert out.shape == (3, 2, 32, 32)
    assert torch.allclose(out[2, 1], angular_spectrum(field(), GRID, 0.65e-6, 20e-6), atol=1e-6)


def test_per_wavelength_fields_propagate_each_at_its_wavelength() -> None:
    u = field(3)
    out = angular_spectrum(u, GRID, LAMBDAS, 30e-6)
    assert out.shape == (3, 32, 32)
    assert torch.allclose(out[1], angular_spectrum(u[1], GRID, 0.55e-6, 30e-6), atol=1e-6)


def test_complex128_in_complex128_out_and_real_fields_promoted() -> None:
    assert angular_spectrum(field().to(torch.complex128), GRID, 0.5e-6, 1e-5).dtype == torch.complex128
    assert angular_spectrum(torch.ones(32, 32), GRID, 0.5e-6, 1e-5).dtype == torch.complex64


def test_transfer_cache_hits_and_is_bounded() -> None:
    cache = TransferCache(max_bytes=3 * 33 * 33 * 8, max_entries=8)  # three 64^2 quadrants (33^2)
    u = field()
    first = angular_spectrum(u, GRID, 0.5e-6, 1e-5, cache=cache)
    second = angular_spectrum(u, GRID, 0.5e-6, 1e-5, cache=cache)
    assert cache.hits == 1 and cache.misses == 1 and torch.equal(first, second)
    for z in (2e-5, 3e-5, 4e-5):
        angular_spectrum(u, GRID, 0.5e-6, z, cache=cache)
    assert len(cache) == 3 and cache.nbytes <= cache.max_bytes  # the oldest entry was evicted
    angular_spectrum(u, GRID, 0.5e-6, 1e-5, cache=cache)
    assert cache.misses == 5


def test_gradient_flows_to_the_field_through_the_cached_path() -> None:
    u = field().requires_grad_()
    angular_spectrum(u, GRID, LAMBDAS, 2e-5).abs().pow(2).sum().backward()
    assert u.grad is not None and float(u.grad.abs().max()) > 0


def test_fft_fresnel_needs_one_lambda_z_or_an_output_grid() -> None:
    out = fresnel_single_fft(field(), GRID, 0.5e-6, 1e-3)
    assert out.shape == (32, 32)
    assert fresnel_output_grid(GRID, 0.5e-6, 1e-3).pitch == pytest.approx((0.5e-6 * 1e-3 / 32e-6,) * 2)
    with pytest.raises(InputError, match="output_grid"):
        fraunhofer(field(), GRID, LAMBDAS, 1e-3)
    sensor = Grid.centered((16, 20), 3e-6)
    assert fraunhofer(field(), GRID, LAMBDAS, 1e-3, output_grid=sensor).shape == (3, 16, 20)


def test_fft_and_matrix_dft_paths_agree() -> None:
    u = field()
    grid_out = fresnel_output_grid(GRID, 0.5e-6, 2e-3)
    via_fft = fresnel_single_fft(u, GRID, 0.5e-6, 2e-3)
    via_dft = fresnel_single_fft(u, GRID, 0.5e-6, 2e-3, output_grid=grid_out)
    assert torch.allclose(via_fft, via_dft, atol=1e-5 * float(via_fft.abs().max()))


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: angular_spectrum(torch.ones(30, 32), GRID, 0.5e-6, 1e-5), "spatial shape"),
        (lambda: angular_spectrum(torch.ones(32, 32), GRID, 500.0, 1e-5), "metres"),
        (lambda: angular_spectrum(torch.ones(32, 32), GRID, LAMBDAS, torch.ones(2) * 1e-5), "broadcast"),
        (lambda: fraunhofer(torch.ones(32, 32), GRID, 0.5e-6, -1e-3), "distances > 0"),
    ],
)
def test_input_errors(call, message: str) -> None:
    with pytest.raises(InputError, match=message):
        call()


@pytest.mark.parametrize("shape, padding", [((15, 22), 1.0), ((15, 22), 1.5), ((16, 9), 2.0)])
def test_asm_equals_the_textbook_transfer_function_on_odd_and_even_fft_sizes(shape, padding) -> None:
    # the full FFT-ordered H = exp(i 2 pi z sqrt(1/lambda^2 - f^2)), band-limited, built from fftfreq
    grid, lam, z = Grid.centered(shape, (0.7e-6, 1.1e-6)), 0.5e-6, 40e-6
    generator = torch.Generator().manual_seed(1)
    u = torch.randn(2, *shape, dtype=torch.complex128, generator=generator)
    size = [int(-(-padding * n // 1)) for n in shape]
    fy, fx = (torch.fft.fftfreq(p, d, dtype=torch.float64) for p, d in zip(size, grid.pitch))
    f2 = fy[:, None] ** 2 + fx[None, :] ** 2
    limit = [1 / (lam * ((2 * z / (p * d)) ** 2 + 1) ** 0.5) for p, d in zip(size, grid.pitch)]
    keep = (f2 < lam**-2) & (fy.abs()[:, None] < limit[0]) & (fx.abs()[None, :] < limit[1])
    h = torch.exp(2j * torch.pi * z * torch.sqrt((lam**-2 - f2).clamp(min=0))) * keep
    expected = torch.fft.ifft2(torch.fft.fft2(u, s=size) * h)[..., : shape[0], : shape[1]]
    got = angular_spectrum(u, grid, lam, z, padding=padding, check=False, cache=None)
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-12)
