"""The sharded FFT and BL-ASM on a CUDA device (NCCL): the same numbers as on the CPU."""

from __future__ import annotations

import pytest
import torch

from labflow.distributed.launch import run_ranks


def cuda_rank(rank: int, world: int) -> dict[str, float]:
    """On CUDA device ``rank``: sharded FFT and BL-ASM against torch.fft and labflow.optics there."""
    from labflow.distributed import fft, propagation
    from labflow.distributed.layout import SlabLayout
    from labflow.optics import propagation as single
    from labflow.optics.grid import Grid

    grid = Grid.centered((67, 45), 1e-6)
    layout = SlabLayout.balanced(grid, world, rank)
    x = torch.randn(grid.shape, dtype=torch.complex128, generator=torch.Generator().manual_seed(0)).cuda()
    cols = fft.spectrum_columns(layout, (134, 90))
    spec = fft.fft2(layout.slab(x), layout, (134, 90))
    ref = single.angular_spectrum(x, grid, 550e-9, 20e-6, cache=None)
    got = propagation.angular_spectrum(layout.slab(x), layout, 550e-9, 20e-6)
    assert spec.is_cuda and got.is_cuda
    return {"fft": float((spec - torch.fft.fft2(x, s=(134, 90))[..., cols]).abs().max()),
            "asm": float((got - layout.slab(ref)).abs().max() / ref.abs().max())}


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_sharded_fields_on_cuda_with_nccl():
    world = min(2, torch.cuda.device_count())
    for result in run_ranks(cuda_rank, world, backend="nccl", timeout_s=120):
        assert result["fft"] < 1e-9 and result["asm"] < 1e-12
