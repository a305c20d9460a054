"""torch.autograd.gradcheck (float64 / complex128) on every differentiable optics operator."""

from __future__ import annotations

import pytest
import torch
from torch.autograd import gradcheck

from labflow.optics import (
    ORMOCOMP,
    Grid,
    angular_spectrum,
    focal_plane,
    fraunhofer,
    fresnel_single_fft,
    fresnel_transfer,
    phase_from_height,
    resample,
    transmission,
)

GRID = Grid.centered((8, 6), 1e-6)
LAMBDAS = torch.tensor([0.5e-6, 0.6e-6], dtype=torch.float64)
ORMOCOMP_LAMBDAS = torch.tensor([0.6e-6, 0.7e-6], dtype=torch.float64)  # inside its 589..1550 nm
OUT = Grid.centered((5, 7), 20e-6)


def random_field(shape: tuple[int, ...] = (8, 6)) -> torch.Tensor:
    generator = torch.Generator().manual_seed(3)
    return torch.randn(*shape, dtype=torch.complex128, generator=generator).requires_grad_()


@pytest.mark.parametrize(
    "operator",
    [
        lambda u: angular_spectrum(u, GRID, LAMBDAS, 10e-6, cache=None),
        lambda u: angular_spectrum(u, GRID, 0.5e-6, torch.tensor([-5e-6, 5e-6], dtype=torch.float64),
                                   padding=1),
        lambda u: fresnel_transfer(u, GRID, LAMBDAS, 5e-6),
        lambda u: fresnel_single_fft(u, GRID, 0.5e-6, 1e-3),
        lambda u: fresnel_single_fft(u, GRID, LAMBDAS, 1e-3, output_grid=OUT),
        lambda u: fraunhofer(u, GRID, LAMBDAS, 1e-3, output_grid=OUT),
        lambda u: focal_plane(u, GRID, 0.5e-6, 1e-3),
    ],
    ids=["asm", "asm-periodic-fwd-bwd", "fresnel-tf", "fresnel-fft", "fresnel-mdft", "fraunhofer-mdft",
         "focal-fft"],
)
def test_propagators_gradcheck_on_field(operator) -> None:
    assert gradcheck(operator, (random_field(),), eps=1e-6, atol=1e-7)


def test_asm_gradcheck_on_distance() -> None:
    field = random_field().detach()
    z = torch.tensor(20e-6, dtype=torch.float64, requires_grad=True)
    # scale z to O(1) so the finite-difference step 1e-6 is relative
    assert gradcheck(lambda s: angular_spectrum(field, GRID, 0.5e-6, s * 1e-5), (z / 1e-5,),
                     eps=1e-6, atol=1e-6)


def test_thin_element_gradcheck_on_height() -> None:
    generator = torch.Generator().manual_seed(5)
    height = (torch.rand(8, 6, dtype=torch.float64, generator=generator) * 1e-6).requires_grad_()
    assert gradcheck(lambda h: phase_from_height(h * 1e-6, ORMOCOMP_LAMBDAS, ORMOCOMP), (height / 1e-6,))
    assert gradcheck(lambda h: transmission(h * 1e-6, ORMOCOMP_LAMBDAS, ORMOCOMP, dtype=torch.complex128),
                     (height / 1e-6,))


@pytest.mark.parametrize("mode", ["area", "nearest"])
@pytest.mark.parametrize("pitch", [0.5e-6, 2e-6])
def test_resample_gradcheck(mode: str, pitch: float) -> None:
    values = torch.randn(2, 8, 6, dtype=torch.float64, requires_grad=True)
    assert gradcheck(lambda v: resample(v, GRID, GRID.resampled(pitch), mode), (values,))
