"""The collectives of sharded fields, each an autograd function whose backward is its adjoint.

* :func:`rows_to_columns` / :func:`columns_to_rows`: the all-to-all transpose between row slabs
  ``(..., rows_i, M)`` and column slabs ``(..., N, cols_j)`` (a permutation: each is the other's adjoint);
* :func:`halo_rows`: a slab extended by ``h`` rows on each side from its neighbours (adjoint: the
  halo's gradient is sent back to and added into the rows it came from);
* :func:`sum_replicated` (sum over ranks, the result on every rank; backward: identity) and
  :func:`replicate` (a tensor every rank holds alike; backward: the gradients summed over ranks).

Complex tensors travel as their real and imaginary parts (Gloo has no complex type); uneven slabs go
through one ``all_to_all_single`` with split sizes, on Gloo and NCCL alike. With one rank nothing is
sent. Every rank must make the same calls in the same order, as for any collective.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
import torch.distributed as dist

from labflow.distributed.layout import SlabLayout


def _all_to_all(chunks: Sequence[torch.Tensor], shapes: Sequence[tuple[int, ...]],
                layout: SlabLayout) -> list[torch.Tensor]:
    """Send ``chunks[j]`` to rank ``j``; return what each rank ``i`` sent here, of shape ``shapes[i]``."""
    if layout.world == 1:
        return [chunks[0]]
    complex_ = chunks[layout.rank].is_complex()
    flat = [(torch.view_as_real(c.contiguous()) if complex_ else c.contiguous()).reshape(-1) for c in chunks]
    send = torch.cat(flat)
    per = 2 if complex_ else 1
    out_sizes = [per * _numel(s) for s in shapes]
    recv = send.new_empty(sum(out_sizes))
    dist.all_to_all_single(recv, send, out_sizes, [f.numel() for f in flat], group=layout.group)
    parts = []
    for piece, shape in zip(recv.split(out_sizes), shapes):
        parts.append(torch.view_as_complex(piece.view(*shape, 2)) if complex_ else piece.view(shape))
    return parts


def _numel(shape: tuple[int, ...]) -> int:
    n = 1
    for s in shape:
        n *= s
    return n


def rows_to_columns_(x: torch.Tensor, layout: SlabLayout, col_counts: Sequence[int]) -> torch.Tensor:
    """Row slab ``(..., rows_i, M)`` → column slab ``(..., N, col_counts[rank])`` (no autograd)."""
    lead = tuple(x.shape[:-2])
    chunks = torch.split(x, list(col_counts), dim=-1)
    shapes = [lead + (c, col_counts[layout.rank]) for c in layout.counts]
    return torch.cat(_all_to_all(chunks, shapes, layout), dim=-2)


def columns_to_rows_(y: torch.Tensor, layout: SlabLayout, col_counts: Sequence[int]) -> torch.Tensor:
    """Column slab ``(..., N, col_counts[rank])`` → row slab ``(..., rows_i, M)`` (no autograd)."""
    lead = tuple(y.shape[:-2])
    chunks = torch.split(y, list(layout.counts), dim=-2)
    shapes = [lead + (layout.counts[layout.rank], c) for c in col_counts]
    return torch.cat(_all_to_all(chunks, shapes, layout), dim=-1)


class _RowsToColumns(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, layout: SlabLayout, col_counts: tuple[int, ...]) -> torch.Tensor:
        ctx.layout, ctx.col_counts = layout, col_counts
        return rows_to_columns_(x, layout, col_counts)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        return columns_to_rows_(grad, ctx.layout, ctx.col_counts), None, None


class _ColumnsToRows(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, y: torch.Tensor, layout: SlabLayout, col_counts: tuple[int, ...]) -> torch.Tensor:
        ctx.layout, ctx.col_counts = layout, col_counts
        return columns_to_rows_(y, layout, col_counts)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        return rows_to_columns_(grad, ctx.layout, ctx.col_counts), None, None


def rows_to_columns(x: torch.Tensor, layout: SlabLayout, col_counts: Sequence[int]) -> torch.Tensor:
    """Differentiable transpose of a row slab ``(..., rows_i, M)`` to a column slab ``(..., N, cols_j)``.

    ``col_counts`` (summing to ``M``) says how many columns each rank receives; rank ``j`` gets the
    ``j``-th block of columns of every rank's rows, stacked in rank order.
    """
    return _RowsToColumns.apply(x, layout, tuple(col_counts))


def columns_to_rows(y: torch.Tensor, layout: SlabLayout, col_counts: Sequence[int]) -> torch.Tensor:
    """Differentiable inverse (and adjoint) of :func:`rows_to_columns`."""
    return _ColumnsToRows.apply(y, layout, tuple(col_counts))


def halo_range(layout: SlabLayout, halo: int, rank: int | None = None) -> tuple[int, int]:
    """Rows ``[start, stop)`` of the whole grid that a rank's slab plus ``halo`` rows each side covers."""
    r = layout.rank if rank is None else rank
    start = layout.starts[r]
    return max(0, start - halo), min(layout.grid.shape[0], start + layout.counts[r] + halo)


def _overlap(a: tuple[int, int], b: tuple[int, int]) -> tuple[int, int]:
    lo, hi = max(a[0], b[0]), min(a[1], b[1])
    return lo, max(lo, hi)


def _owned(layout: SlabLayout, rank: int) -> tuple[int, int]:
    return layout.starts[rank], layout.starts[rank] + layout.counts[rank]


class _Halo(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, layout: SlabLayout, halo: int) -> torch.Tensor:
        ctx.layout, ctx.halo = layout, halo
        me, lead, width = layout.rank, tuple(x.shape[:-2]), x.shape[-1]
        mine = _owned(layout, me)
        sends, shapes = [], []
        for j in range(layout.world):
            lo, hi = _overlap(mine, halo_range(layout, halo, j)) if j != me else (mine[0], mine[0])
            sends.append(x[..., lo - mine[0]:hi - mine[0], :])
            lo, hi = _overlap(_owned(layout, j), halo_range(layout, halo)) if j != me else (0, 0)
            shapes.append(lead + (hi - lo, width))
        parts = _all_to_all(sends, shapes, layout) if layout.world > 1 else [x[..., :0, :]]
        parts[me] = x
        return torch.cat(parts, dim=-2)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        layout, halo = ctx.layout, ctx.halo
        me, lead, width = layout.rank, tuple(grad.shape[:-2]), grad.shape[-1]
        mine, ext = _owned(layout, me), halo_range(layout, halo)
        sends, shapes, own = [], [], grad[..., mine[0] - ext[0]:mine[1] - ext[0], :]
        for j in range(layout.world):
            lo, hi = _overlap(_owned(layout, j), ext) if j != me else (0, 0)
            sends.append(grad[..., lo - ext[0]:hi - ext[0], :])
            lo, hi = _overlap(mine, halo_range(layout, halo, j)) if j != me else (0, 0)
            shapes.append(lead + (hi - lo, width))
        if layout.world == 1:
            return own, None, None
        result = own.clone()
        for j, piece in enumerate(_all_to_all(sends, shapes, layout)):
            if j != me and piece.shape[-2]:
                lo, _ = _overlap(mine, halo_range(layout, halo, j))
                result[..., lo - mine[0]:lo - mine[0] + piece.shape[-2], :] += piece
        return result, None, None


def halo_rows(x: torch.Tensor, layout: SlabLayout, halo: int) -> torch.Tensor:
    """This rank's slab ``(..., rows_i, W)`` extended by up to ``halo`` rows of the neighbours' each side.

    The result holds the grid's rows :func:`halo_range` (fewer at the grid's first and last rows, where
    there is nothing beyond); slabs thinner than ``halo`` take rows from further ranks too.
    Differentiable: the gradient of a halo row is added to the rank that owns the row.
    """
    if halo < 0:
        raise ValueError(f"halo must be >= 0 rows, got {halo}")
    return _Halo.apply(x, layout, int(halo))


class _SumReplicated(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, layout: SlabLayout) -> torch.Tensor:
        out = x.clone()
        if layout.world > 1:
            buf = torch.view_as_real(out) if out.is_complex() else out
            dist.all_reduce(buf, group=layout.group)
        return out

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        return grad, None


class _Replicate(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, layout: SlabLayout) -> torch.Tensor:
        ctx.layout = layout
        return x.clone()

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        return _SumReplicated.forward(None, grad, ctx.layout), None


def sum_replicated(x: torch.Tensor, layout: SlabLayout) -> torch.Tensor:
    """The sum over ranks of each rank's ``x``, on every rank.

    A loss that every rank computes alike from the result gets, on each rank, the gradient of its own
    ``x``: the backward pass is the identity (no second reduction).
    """
    return _SumReplicated.apply(x, layout)


def replicate(x: torch.Tensor, layout: SlabLayout) -> torch.Tensor:
    """``x`` unchanged, for a tensor every rank holds alike (e.g. shared parameters or a whole test input).

    Each rank's gradient of ``x`` covers only what its slab uses; the backward pass sums them over
    ranks, so every rank gets the gradient of the whole computation.
    """
    return _Replicate.apply(x, layout)
