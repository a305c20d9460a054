"""BL-ASM at one wavelength allocates only the padded spectrum and its inverse transform."""

from __future__ import annotations

import torch
from torch.profiler import ProfilerActivity, profile

from labflow.optics import Grid, angular_spectrum


def padded_buffers(call, padded_bytes: int) -> int:
    """How many buffers of exactly ``padded_bytes`` ``call`` allocates (counted at their release)."""
    call()  # warm: transfer function cached, FFT plan made
    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        call()
    return sum(1 for e in prof.events() if e.name == "[memory]" and abs(e.cpu_memory_usage) == padded_bytes)


def test_one_wavelength_makes_no_copy_of_the_padded_spectrum() -> None:
    grid = Grid.centered((256, 256), 1e-6)
    field = torch.randn(256, 256, dtype=torch.complex64, generator=torch.Generator().manual_seed(0))
    padded = 512 * 512 * 8  # complex64 at 2x padding per axis
    # fft2 (the spectrum, filtered in place) and ifft2 (its transform, cropped to the output): two;
    # a clone of the shared spectrum made a third
    assert padded_buffers(lambda: angular_spectrum(field, grid, 0.5e-6, 1e-4, check=False), padded) == 2
    # several wavelengths of one field still transform it once and copy the spectrum per wavelength
    lam = torch.tensor([0.5e-6, 0.6e-6, 0.7e-6], dtype=torch.float64)
    assert padded_buffers(lambda: angular_spectrum(field, grid, lam, 1e-4, check=False), padded) == 1 + 2 + 3


def test_the_in_place_quadrant_multiply_equals_the_unfolded_transfer_function() -> None:
    from labflow.optics.propagation import _multiply_by_quadrant_, _unfold

    generator = torch.Generator().manual_seed(1)
    for shape in ((8, 8), (9, 7), (10, 13)):
        quadrant = torch.randn(shape[0] // 2 + 1, shape[1] // 2 + 1, dtype=torch.complex128,
                               generator=generator)
        for strip in (1, 2, None):  # strips of rows, or the default (one strip unless single-threaded)
            spectrum = torch.randn(*shape, dtype=torch.complex128, generator=generator)
            expected = spectrum * _unfold(quadrant, shape)
            _multiply_by_quadrant_(spectrum, quadrant, shape, strip)
            assert torch.allclose(spectrum, expected, rtol=1e-14, atol=0)  # the same products, rounded alike
