"""Propagators on row-sharded fields: BL-ASM, Fraunhofer / focal plane, sensor-pixel integration.

They follow :mod:`labflow.optics.propagation` (same conventions, batching over wavelengths and
distances, transfer functions built by its :func:`~labflow.optics.propagation.transfer_at`, inputs
validated and sampling checked by the same functions, so the same inputs are refused with the same
messages) on slabs of a :class:`~labflow.distributed.layout.SlabLayout`: the padded spectrum is
split into column slabs (:mod:`labflow.distributed.fft`) and no rank holds a whole field.
"""

from __future__ import annotations

import itertools
import math

import torch

from labflow.distributed.exchange import columns_to_rows, sum_replicated
from labflow.distributed.fft import fft2, ifft2, spectrum_columns
from labflow.distributed.layout import SlabLayout, split_counts
from labflow.errors import InputError
from labflow.optics.propagation import _batch, _phasor, fresnel_output_grid, transfer_at
from labflow.optics.sampling import asm_band_limit, asm_critical_distance, check_band_limit_loss, padded_shape

TWO_PI = 2 * math.pi


def _complex(slab: torch.Tensor) -> torch.Tensor:
    return slab if slab.is_complex() else slab.to(torch.complex128 if slab.dtype == torch.float64
                                                  else torch.complex64)


def _frequency_moduli(n: int, pitch: float, device: torch.device) -> torch.Tensor:
    """``|f|`` of each FFT-ordered index of a length-``n`` axis, cycles/m (float64), as the quadrant's."""
    i = torch.arange(n, device=device)
    return torch.minimum(i, n - i).to(torch.float64) / (n * pitch)


def angular_spectrum(
    slab: torch.Tensor,
    layout: SlabLayout,
    wavelength: torch.Tensor | float,
    distance: torch.Tensor | float,
    padding: float = 2.0,
    band_limit: bool = True,
    check: bool = True,
) -> torch.Tensor:
    """Sharded :func:`labflow.optics.propagation.angular_spectrum` (band-limited, zero-padded per slab).

    Parameters
    ----------
    slab : torch.Tensor
        This rank's rows ``(..., rows_i, nx)`` of the complex field on ``layout.grid``.
    layout : SlabLayout
        Row split of the field's grid (pitch in metres); the output has the same split.
    wavelength, distance : torch.Tensor or float
        Vacuum wavelengths and distances, metres, batched as in the single-process propagator.
    padding : float
        Zero padding per axis (2: a linear convolution); padded per slab, never whole.
    band_limit : bool
        Apply the Matsushima-Shimobaba band limit.
    check : bool
        Warn, with the single-process message, when the band limit removes more than 1e-4 of the
        field's spectral energy (:func:`~labflow.optics.sampling.check_band_limit_loss`).

    Returns
    -------
    torch.Tensor
        This rank's rows of the propagated field, ``broadcast(slab.shape[:-2], B) + (rows_i, nx)``.
    """
    layout.require_slab(slab)
    field = _complex(slab)
    lam, z = _batch(wavelength, distance, field.device)
    grid = layout.grid
    shape = padded_shape(grid, padding)
    real = torch.float64 if field.dtype == torch.complex128 else torch.float32
    columns = spectrum_columns(layout, shape)
    fy = _frequency_moduli(shape[0], grid.pitch[0], field.device)
    fx = _frequency_moduli(shape[1], grid.pitch[1], field.device)[columns]
    if check and band_limit and z.abs().max() > asm_critical_distance(grid, float(lam.max()), padding):
        _check_band_limit(field, layout, shape, lam, z, padding)
    lam_b, z_b = torch.broadcast_tensors(lam, z)
    batch = lam_b.shape
    out_batch = torch.broadcast_shapes(field.shape[:-2], batch)
    source = field.expand(out_batch + field.shape[-2:])
    out = field.new_empty(out_batch + field.shape[-2:])
    lead = (slice(None),) * (len(out_batch) - len(batch))
    shared_field = all(f == 1 for f, b in zip(reversed(field.shape[:-2]), reversed(batch)) if b > 1)
    shared: torch.Tensor | None = None
    for index, lam_i, z_i in zip(itertools.product(*map(range, batch)), lam_b.reshape(-1), z_b.reshape(-1)):
        item = lead + tuple(i if b > 1 else slice(None) for i, b in zip(index, batch))
        if shared_field:
            shared = fft2(source[item], layout, shape) if shared is None else shared
            spectrum = shared
        else:
            spectrum = fft2(source[item], layout, shape)
        transfer = transfer_at("asm", grid, shape, fy, fx, lam_i, z_i, band_limit, real)
        out[item] = ifft2(spectrum * transfer, layout, shape)
    return out


def _check_band_limit(field: torch.Tensor, layout: SlabLayout, shape: tuple[int, int], lam: torch.Tensor,
                      z: torch.Tensor, padding: float) -> None:
    """:func:`check_band_limit_loss` on the sharded field's spectral power, exactly, in little memory.

    The check sums the power inside the rectangle ``|fy| < limit_y, |fx| < limit_x`` of each
    (wavelength, distance). Frequencies on the same side of every limit count alike, so the power is
    summed per such class (at most ``(pairs + 1)^2`` classes, all-reduced over ranks) and handed to the
    check as a sparse ``shape`` tensor holding each class's sum at one frequency of that class.
    """
    grid = layout.grid
    lam_b, z_b = torch.broadcast_tensors(lam.cpu(), z.cpu())
    pairs = sorted({(float(a), abs(float(b))) for a, b in zip(lam_b.reshape(-1), z_b.reshape(-1))})
    limits = [asm_band_limit(grid, a, b, padding) for a, b in pairs]
    classes = []
    for axis, n in enumerate(shape):
        f = torch.fft.fftfreq(n, grid.pitch[axis], dtype=torch.float64).abs()
        bounds = torch.tensor([lim[axis] for lim in limits], dtype=torch.float64)
        classes.append((f[:, None] >= bounds[None, :]).sum(1))
    n_cls = len(pairs) + 1
    with torch.no_grad():
        spectrum = fft2(field.detach(), layout, shape)
        power = (spectrum.abs() ** 2).reshape(-1, *spectrum.shape[-2:]).sum(0).to(torch.float64).cpu()
    cy, cx = classes[0], classes[1][spectrum_columns(layout, shape)]
    sums = torch.zeros(n_cls * n_cls, dtype=torch.float64)
    sums.index_add_(0, (cy[:, None] * n_cls + cx[None, :]).reshape(-1), power.reshape(-1))
    sums = sum_replicated(sums.to(field.device), layout).cpu().view(n_cls, n_cls)
    first = [torch.full((n_cls,), -1, dtype=torch.long) for _ in shape]
    for axis in range(2):
        for k in range(n_cls):
            hit = torch.nonzero(classes[axis] == k)
            if len(hit):
                first[axis][k] = int(hit[0])
    keep = (first[0][:, None] >= 0) & (first[1][None, :] >= 0) & (sums != 0)
    ky, kx = torch.nonzero(keep, as_tuple=True)
    indices = torch.stack([first[0][ky], first[1][kx]])
    surrogate = torch.sparse_coo_tensor(indices, sums[ky, kx], shape, dtype=torch.float64,
                                        check_invariants=True)
    check_band_limit_loss(surrogate, grid, lam, z, padding)


def fraunhofer(
    slab: torch.Tensor,
    layout: SlabLayout,
    wavelength: torch.Tensor | float,
    distance: torch.Tensor | float,
) -> tuple[torch.Tensor, SlabLayout]:
    """Sharded :func:`labflow.optics.propagation.fraunhofer` on its FFT output grid.

    Parameters
    ----------
    slab : torch.Tensor
        This rank's rows ``(..., rows_i, nx)`` of the field on ``layout.grid``.
    layout : SlabLayout
        Row split of the input grid (metres).
    wavelength, distance : torch.Tensor or float
        Metres; ``lambda z`` must be one value over the batch (it sets the output pitch).

    Returns
    -------
    (torch.Tensor, SlabLayout)
        This rank's rows of the far field, ``broadcast(slab.shape[:-2], B) + (rows_i, nx)``, and the
        layout of the output grid (:func:`~labflow.optics.propagation.fresnel_output_grid`, the
        same row split).
    """
    layout.require_slab(slab)
    field = _complex(slab)
    lam, z = _batch(wavelength, distance, field.device)
    if bool((z <= 0).any()):
        raise InputError(f"single-FFT Fresnel/Fraunhofer needs distances > 0 m, got {z.min().item():.6g} m")
    real = torch.float64 if field.dtype == torch.complex128 else torch.float32
    lam_b, z_b = torch.broadcast_tensors(lam, z)
    lz = lam_b * z_b
    if lz.numel() and not torch.allclose(lz, lz.reshape(-1)[0], rtol=1e-12, atol=0):
        raise InputError(f"lambda*z varies over the batch ({lz.min().item():.6g} to {lz.max().item():.6g} "
                         "m^2), so the FFT output pitch would too; propagate each lambda*z on its own")
    grid = layout.grid
    out_layout = SlabLayout(fresnel_output_grid(grid, float(lam_b.reshape(-1)[0]), float(z_b.reshape(-1)[0])),
                            layout.counts, layout.rank, layout.group)
    lz_ = lz[..., None, None]
    device = field.device
    y_out = out_layout.y().to(device)
    x_out = torch.as_tensor(out_layout.grid.x, dtype=torch.float64, device=device)
    y0, x0 = float(grid.y[0]), float(grid.x[0])
    columns = fft2(field, layout)  # (..., ny, cols_j): every frequency along y, so the y shift is local
    shifted = columns_to_rows(torch.fft.fftshift(columns, dim=-2), layout, split_counts(grid.shape[1],
                                                                                         layout.world))
    spectrum = torch.fft.fftshift(shifted, dim=-1)
    shift = _phasor(-TWO_PI * (y0 * y_out[:, None] + x0 * x_out[None, :]) / lz_, real)
    piston = TWO_PI * z_b / lam_b
    chirp = math.pi * (y_out[:, None] ** 2 + x_out[None, :] ** 2) / lz_ + piston[..., None, None]
    prefactor = grid.pitch[0] * grid.pitch[1] / lz_
    return spectrum * shift * _phasor(chirp - math.pi / 2, real) * prefactor.to(real), out_layout


def focal_plane(
    slab: torch.Tensor,
    layout: SlabLayout,
    wavelength: torch.Tensor | float,
    focal_length: torch.Tensor | float,
) -> tuple[torch.Tensor, SlabLayout]:
    """Sharded :func:`labflow.optics.propagation.focal_plane`: Fraunhofer at ``z = f`` (metres)."""
    return fraunhofer(slab, layout, wavelength, focal_length)


def sensor_integrate(power: torch.Tensor, layout: SlabLayout, s_y: torch.Tensor,
                     s_x: torch.Tensor) -> torch.Tensor:
    """``S_y P S_xᵀ`` of a row-sharded power map, summed over ranks: the power on each sensor pixel.

    Parameters
    ----------
    power : torch.Tensor
        This rank's rows ``(..., rows_i, nx)`` of a power map on ``layout.grid`` (any unit).
    layout : SlabLayout
        Its row split.
    s_y, s_x : torch.Tensor
        ``(m, ny)`` and ``(m, nx)`` fractions of each simulation pixel in each sensor pixel, e.g.
        :func:`labflow.design.imaging.sensor_matrix` of the grid's ``y`` and ``x``.

    Returns
    -------
    torch.Tensor
        ``(..., m, m)`` on every rank (see :func:`~labflow.distributed.exchange.sum_replicated`).
    """
    layout.require_slab(power, "power slab")
    ny, nx = layout.grid.shape
    if s_y.shape[-1] != ny or s_x.shape[-1] != nx:
        raise InputError(f"sensor matrices of shapes {tuple(s_y.shape)} and {tuple(s_x.shape)} do not fit "
                         f"the {layout.grid.shape} grid")
    part = s_y[:, layout.rows].to(power.dtype) @ power @ s_x.to(power.dtype).T
    return sum_replicated(part, layout)

