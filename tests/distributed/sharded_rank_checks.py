"""What every rank of the sharded-field tests computes; the test module asserts on the returned numbers.

Each check compares a sharded result on this rank's rows with the single-process one on the whole
(tiny) grid, which every rank can afford here, and returns the relative error.
"""

from __future__ import annotations

import os
import warnings

import torch
import torch.distributed as dist

from labflow.design.imaging import sensor_matrix
from labflow.distributed import fft, propagation
from labflow.distributed.exchange import replicate, sum_replicated
from labflow.distributed.layout import SlabLayout, split_rows
from labflow.distributed.litho import output_layout, predict_slab
from labflow.errors import LabflowError
from labflow.litho.neural import NeuralLitho
from labflow.litho.physical import PhysicalLitho
from labflow.optics import propagation as single
from labflow.optics.grid import Grid

GRID = Grid.centered((7, 5), 2e-6)  # 7 rows: no P of 2, 3, 4 divides them; padded 14 x 10
LAMS = torch.tensor([450e-9, 550e-9, 650e-9], dtype=torch.float64)


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    """Relative error ``|a - b| / |b|`` (Frobenius)."""
    a, b = a.detach(), b.detach()
    return float((a - b).abs().pow(2).sum().sqrt() / b.abs().pow(2).sum().sqrt())


def gather_rows(slab: torch.Tensor, layout: SlabLayout) -> torch.Tensor:
    """The whole field on every rank (differentiable): each slab in its rows, zeros elsewhere, summed."""
    ny, rows = layout.grid.shape[0], layout.rows
    before = slab.new_zeros(slab.shape[:-2] + (rows.start, slab.shape[-1]))
    after = slab.new_zeros(slab.shape[:-2] + (ny - rows.stop, slab.shape[-1]))
    return sum_replicated(torch.cat([before, slab, after], dim=-2), layout)


def gather_columns(spectrum: torch.Tensor, layout: SlabLayout, padded: tuple[int, int]) -> torch.Tensor:
    """The whole padded spectrum on every rank (differentiable), from each rank's column slab."""
    cols = fft.spectrum_columns(layout, padded)
    before = spectrum.new_zeros(spectrum.shape[:-1] + (cols.start,))
    after = spectrum.new_zeros(spectrum.shape[:-1] + (padded[1] - cols.stop,))
    return sum_replicated(torch.cat([before, spectrum, after], dim=-1), layout)


def _field(dtype: torch.dtype, lead: tuple[int, ...] = ()) -> torch.Tensor:
    g = torch.Generator().manual_seed(3)
    return torch.randn(lead + GRID.shape, dtype=dtype, generator=g)


def _message(fn) -> str:
    try:
        fn()
    except LabflowError as exc:
        return str(exc)
    return ""


def checks(layout: SlabLayout) -> dict[str, float | bool | str]:
    """Every comparison on ``layout`` (a split of :data:`GRID`); errors are relative."""
    out: dict[str, float | bool | str] = {}
    padded = (14, 10)
    cols = fft.spectrum_columns(layout, padded)
    for name, dtype in (("c64", torch.complex64), ("c128", torch.complex128)):
        x = _field(dtype, (2,))
        s = fft.fft2(layout.slab(x), layout, padded)
        out[f"fft_{name}"] = rel(s, torch.fft.fft2(x, s=padded)[..., cols])
        out[f"ifft_{name}"] = rel(fft.ifft2(s, layout, padded), layout.slab(x))
        t = _field(dtype)
        ref = single.angular_spectrum(t, GRID, LAMS, 60e-6, cache=None)
        out[f"asm3_{name}"] = rel(propagation.angular_spectrum(layout.slab(t), layout, LAMS, 60e-6),
                                  layout.slab(ref))
        ref1 = single.angular_spectrum(t, GRID, 550e-9, -50e-6, padding=1.5, cache=None)
        out[f"asm1_{name}"] = rel(propagation.angular_spectrum(layout.slab(t), layout, 550e-9, -50e-6,
                                                               padding=1.5), layout.slab(ref1))
        far, far_layout = propagation.focal_plane(layout.slab(t), layout, 550e-9, 5e-3)
        out[f"focal_{name}"] = rel(far, far_layout.slab(single.focal_plane(t, GRID, 550e-9, 5e-3)))
        power = single.angular_spectrum(t, GRID, 550e-9, 60e-6, cache=None).abs() ** 2
        s_y = sensor_matrix(GRID.y, GRID.pitch[0], 5e-6, 3)
        s_x = sensor_matrix(GRID.x, GRID.pitch[1], 5e-6, 3)
        out[f"sensor_{name}"] = rel(propagation.sensor_integrate(layout.slab(power), layout, s_y, s_x),
                                    s_y.to(power.dtype) @ power @ s_x.to(power.dtype).T)
    out.update(_litho_checks(layout))
    out.update(_messages(layout))
    out.update(_gradchecks(layout))
    return out


def _litho_checks(layout: SlabLayout) -> dict[str, float]:
    out = {}
    lay = layout  # the layout grid's rows are the litho input rows
    torch.manual_seed(0)
    models = {"neural": NeuralLitho(f0=3, fi=3, n_blocks=2, r=2),
              "physical": PhysicalLitho(sigma=1.5e-6, pitch=1e-6, r=2)}
    for name, model in models.items():
        for dtype in (torch.float32, torch.float64):
            model = model.to(dtype)
            x = torch.rand(GRID.shape, dtype=dtype, generator=torch.Generator().manual_seed(5)) * 1e-6
            whole = model(x[None, None])[0, 0]
            got = predict_slab(model, lay.slab(x), lay, tile=4)
            fine = Grid.centered(whole.shape, 1e-6)
            out[f"litho_{name}_{str(dtype)[-7:]}"] = rel(got, output_layout(model, lay, fine).slab(whole))
    return out


def _messages(layout: SlabLayout) -> dict[str, bool | str]:
    t, slab = _field(torch.complex64), layout.slab(_field(torch.complex64))
    out: dict[str, bool | str] = {}
    for key, a, b in (
        ("msg_wavelength", lambda: single.angular_spectrum(t, GRID, 550.0, 1e-3),
         lambda: propagation.angular_spectrum(slab, layout, 550.0, 1e-3)),
        ("msg_padding", lambda: single.angular_spectrum(t, GRID, 550e-9, 1e-3, padding=0.5),
         lambda: propagation.angular_spectrum(slab, layout, 550e-9, 1e-3, padding=0.5)),
        ("msg_distance", lambda: single.fraunhofer(t, GRID, 550e-9, -1e-3),
         lambda: propagation.fraunhofer(slab, layout, 550e-9, -1e-3)),
    ):
        ma, mb = _message(a), _message(b)
        out[key] = bool(ma) and ma == mb
    # far beyond the critical distance the band limit drops most of a white spectrum: the same warning
    with warnings.catch_warnings(record=True) as ref_w:
        warnings.simplefilter("always")
        single.angular_spectrum(t, GRID, LAMS, 0.05, cache=None)
    with warnings.catch_warnings(record=True) as got_w:
        warnings.simplefilter("always")
        propagation.angular_spectrum(slab, layout, LAMS, 0.05)
    ref_text, got_text = [str(w.message) for w in ref_w], [str(w.message) for w in got_w]
    out["msg_band_limit"] = bool(ref_text) and ref_text == got_text
    out["msg_band_limit_text"] = got_text[0] if got_text else ""
    out["msg_ranks"] = _message(lambda: split_rows(3, 4))
    return out


def _gradchecks(layout: SlabLayout) -> dict[str, bool | str]:
    small = Grid.centered((5, 3), 2e-6)
    lay = SlabLayout.balanced(small, layout.world, layout.rank, layout.group)
    x = torch.randn(small.shape, dtype=torch.complex128, generator=torch.Generator().manual_seed(1),
                    requires_grad=True)
    spectrum = torch.randn((7, 6), dtype=torch.complex128, generator=torch.Generator().manual_seed(4),
                           requires_grad=True)
    model = NeuralLitho(f0=2, fi=2, n_blocks=1, r=2).double()
    heights = torch.rand(small.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(2),
                         requires_grad=True)
    fine, pad = Grid.centered((10, 6), 1e-6), (7, 6)
    cases = {
        "grad_fft": (lambda v: gather_columns(fft.fft2(lay.slab(replicate(v, lay)), lay, pad), lay, pad), x),
        "grad_ifft": (lambda v: gather_rows(fft.ifft2(replicate(v, lay)[:, fft.spectrum_columns(lay, pad)],
                                                      lay, pad, norm="ortho"), lay), spectrum),
        "grad_asm": (lambda v: gather_rows(propagation.angular_spectrum(lay.slab(replicate(v, lay)), lay,
                                                                        LAMS[:2], 20e-6), lay), x),
        "grad_litho": (lambda v: gather_rows(predict_slab(model, lay.slab(replicate(v, lay)), lay, tile=4),
                                             output_layout(model, lay, fine)), heights),
    }
    out: dict[str, bool | str] = {}
    for key, (fn, value) in cases.items():
        try:
            out[key] = torch.autograd.gradcheck(fn, (value,), atol=1e-8, rtol=1e-6, fast_mode=True)
        except Exception as exc:  # the failure's text is the test's message
            out[key] = str(exc).splitlines()[0]
    return out


def subgroup_checks(rank: int, world: int) -> dict[int, dict]:
    """On ``world`` ranks: :func:`checks` for every P = 2 .. world on the first P ranks."""
    results = {}
    for p in range(2, world + 1):
        group = dist.new_group(list(range(p)))  # every rank takes part in creating every group
        if rank < p:
            results[p] = checks(SlabLayout.balanced(GRID, p, rank, group))
        dist.barrier()
    return results


def die_or_reduce(rank: int, world: int) -> float:
    """Rank 1 dies at once; the others wait in an all-reduce it never joins."""
    if rank == 1:
        os._exit(1)
    t = torch.ones(3)
    dist.all_reduce(t)
    return float(t.sum())
