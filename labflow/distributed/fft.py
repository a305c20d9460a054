"""Slab-decomposed 2-D FFT of a row-sharded field, and its inverse, with autograd.

Forward: an FFT along each local row (zero-padded to ``Px`` columns), one all-to-all transpose to
column slabs, an FFT along each local column (zero-padded to ``Py`` rows). The spectrum stays in
column slabs ``(..., Py, cols_j)``: rank ``j`` holds the ``j``-th block of :func:`spectrum_columns`,
all frequencies along y. The inverse undoes the three steps and crops the padding, so the zero-padded
whole field never exists, on any rank: each holds ``Py`` x ``Px / P`` of the padded spectrum.

Both are linear, so each one's backward is the other's forward with the adjoint normalisation
(``"backward"`` ↔ ``"forward"``, ``"ortho"`` unchanged): the gradient passes through the same exchange
in the other direction and no rank ever holds the whole field or its gradient.
"""

from __future__ import annotations

from typing import Any

import torch

from labflow.distributed.exchange import columns_to_rows_, rows_to_columns_
from labflow.distributed.layout import SlabLayout, split_counts
from labflow.errors import InputError

_ADJOINT_NORM = {"backward": "forward", "forward": "backward", "ortho": "ortho"}


def spectrum_columns(layout: SlabLayout, padded: tuple[int, int]) -> slice:
    """The columns (frequency indices along x, FFT order) of the padded spectrum this rank holds."""
    counts = split_counts(padded[1], layout.world)
    start = sum(counts[:layout.rank])
    return slice(start, start + counts[layout.rank])


def _forward(x: torch.Tensor, layout: SlabLayout, padded: tuple[int, int], norm: str) -> torch.Tensor:
    rows_fft = torch.fft.fft(x, n=padded[1], dim=-1, norm=norm)
    columns = rows_to_columns_(rows_fft, layout, split_counts(padded[1], layout.world))
    return torch.fft.fft(columns, n=padded[0], dim=-2, norm=norm)


def _inverse(y: torch.Tensor, layout: SlabLayout, padded: tuple[int, int], norm: str) -> torch.Tensor:
    ny, nx = layout.grid.shape
    columns = torch.fft.ifft(y, dim=-2, norm=norm)[..., :ny, :]
    rows = columns_to_rows_(columns, layout, split_counts(padded[1], layout.world))
    return torch.fft.ifft(rows, dim=-1, norm=norm)[..., :nx]


class SlabFFT2(torch.autograd.Function):
    """Row slab ``(..., rows_i, nx)`` → column slab ``(..., Py, cols_j)`` of the padded 2-D FFT."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, layout: SlabLayout, padded: tuple[int, int],  # noqa: D102
                norm: str) -> torch.Tensor:
        ctx.layout, ctx.padded, ctx.norm = layout, padded, norm
        return _forward(x, layout, padded, norm)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None, None, None]:  # noqa: D102
        return _inverse(grad, ctx.layout, ctx.padded, _ADJOINT_NORM[ctx.norm]), None, None, None


class SlabIFFT2(torch.autograd.Function):
    """Column slab of a ``(Py, Px)`` spectrum → row slab ``(..., rows_i, nx)`` of its inverse FFT, cropped."""

    @staticmethod
    def forward(ctx: Any, y: torch.Tensor, layout: SlabLayout, padded: tuple[int, int],  # noqa: D102
                norm: str) -> torch.Tensor:
        ctx.layout, ctx.padded, ctx.norm = layout, padded, norm
        return _inverse(y, layout, padded, norm)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None, None, None]:  # noqa: D102
        return _forward(grad, ctx.layout, ctx.padded, _ADJOINT_NORM[ctx.norm]), None, None, None


def _padded(layout: SlabLayout, padded: tuple[int, int] | None) -> tuple[int, int]:
    ny, nx = layout.grid.shape
    py, px = padded or (ny, nx)
    if py < ny or px < nx:
        raise InputError(f"the FFT size {(py, px)} is smaller than the {(ny, nx)} grid; it may only pad")
    return int(py), int(px)


def fft2(slab: torch.Tensor, layout: SlabLayout, padded: tuple[int, int] | None = None,
         norm: str = "backward") -> torch.Tensor:
    """Sharded ``torch.fft.fft2(field, s=padded, norm=norm)``.

    Parameters
    ----------
    slab : torch.Tensor
        This rank's rows ``(..., rows_i, nx)`` of the field (real input is promoted to complex).
    layout : SlabLayout
        The row split of the field's grid.
    padded : tuple of int, optional
        FFT size ``(Py, Px)`` >= the grid's shape, zero-padded after the last row and column;
        default: the grid's shape.
    norm : {"backward", "forward", "ortho"}
        As for :func:`torch.fft.fft2`.

    Returns
    -------
    torch.Tensor
        ``(..., Py, cols_j)``: the columns :func:`spectrum_columns` of the whole field's spectrum.
    """
    layout.require_slab(slab)
    if norm not in _ADJOINT_NORM:
        raise InputError(f"norm must be one of {sorted(_ADJOINT_NORM)}, got {norm!r}")
    if not slab.is_complex():
        slab = slab.to(torch.complex128 if slab.dtype == torch.float64 else torch.complex64)
    return SlabFFT2.apply(slab, layout, _padded(layout, padded), norm)


def ifft2(spectrum: torch.Tensor, layout: SlabLayout, padded: tuple[int, int] | None = None,
          norm: str = "backward") -> torch.Tensor:
    """Sharded ``torch.fft.ifft2(spectrum, norm=norm)[..., :ny, :nx]``: the inverse of :func:`fft2`.

    Parameters
    ----------
    spectrum : torch.Tensor
        This rank's columns ``(..., Py, cols_j)`` of a ``(Py, Px)`` spectrum, as :func:`fft2` returns.
    layout : SlabLayout
        The row split of the output grid (the spectrum's unpadded size).
    padded : tuple of int, optional
        ``(Py, Px)``; default: the grid's shape.
    norm : {"backward", "forward", "ortho"}
        As for :func:`torch.fft.ifft2`.

    Returns
    -------
    torch.Tensor
        ``(..., rows_i, nx)``: this rank's rows of the inverse transform, the padding cropped.
    """
    size = _padded(layout, padded)
    columns = spectrum_columns(layout, size)
    if tuple(spectrum.shape[-2:]) != (size[0], columns.stop - columns.start):
        raise InputError(f"spectrum of rank {layout.rank} has shape {tuple(spectrum.shape)}; its columns of "
                         f"the {size} spectrum are {(size[0], columns.stop - columns.start)}")
    if norm not in _ADJOINT_NORM:
        raise InputError(f"norm must be one of {sorted(_ADJOINT_NORM)}, got {norm!r}")
    return SlabIFFT2.apply(spectrum, layout, size, norm)
