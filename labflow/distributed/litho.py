"""A litho model on row slabs: each rank predicts its slab from its rows plus a halo from its neighbours.

The model's output at a pixel depends on the input within half its receptive field
(:attr:`~labflow.litho.base.LithoModel.receptive_field`), so a slab extended by that many rows of
the neighbours' layout predicts its own rows exactly as the untiled model does: at the grid's first
and last rows the extended slab ends where the whole layout ends, and the model pads there as it
would untiled; the rows next to a seam are computed from the real rows beyond it. The extended slab
goes through :meth:`~labflow.litho.base.LithoModel.forward_tiled`, tiles with checkpointed
activations, so the graph holds the inputs and the output and the activations of one tile at a time.
"""

from __future__ import annotations

import torch

from labflow.distributed.exchange import halo_range, halo_rows
from labflow.distributed.layout import SlabLayout
from labflow.errors import InputError
from labflow.litho.base import LithoModel
from labflow.optics.grid import Grid


def litho_halo(model: LithoModel) -> int:
    """Rows of context each side that one output row needs: half the receptive field, input pixels."""
    return int(model.receptive_field) // 2


def output_layout(model: LithoModel, layout: SlabLayout, grid: Grid) -> SlabLayout:
    """The row split of the model's output on ``grid`` (``scale`` times finer than ``layout.grid``)."""
    scale = int(model.scale)
    expected = (scale * layout.grid.shape[0], scale * layout.grid.shape[1])
    if grid.shape != expected:
        raise InputError(f"a scale-{scale} litho model maps the {layout.grid.shape} layout to {expected} "
                         f"samples, not {grid.shape}")
    return layout.scaled(scale, grid)


def predict_slab(model: LithoModel, slab: torch.Tensor, layout: SlabLayout, tile: int = 256,
                 use_checkpoint: bool = True) -> torch.Tensor:
    """This rank's rows of ``model(layout)``, equal to the untiled prediction at every seam.

    Parameters
    ----------
    model : LithoModel
        Any litho model (neural, physical, nearest, conventional); every rank holds the same one.
    slab : torch.Tensor
        This rank's rows ``(rows_i, W)`` of the layout heights, metres (may require grad).
    layout : SlabLayout
        Row split of the layout's grid.
    tile : int
        Core tile side of the checkpointed tiles inside the slab, input pixels.
    use_checkpoint : bool
        Recompute each tile's activations in the backward pass instead of storing them.

    Returns
    -------
    torch.Tensor
        ``(scale·rows_i, scale·W)`` predicted heights, metres: the rows ``scale·rows`` of the whole
        prediction (see :func:`output_layout`).
    """
    layout.require_slab(slab, "layout slab")
    if slab.ndim != 2:
        raise InputError(f"a layout slab is (rows, columns); got shape {tuple(slab.shape)}")
    halo = litho_halo(model)
    start, _ = halo_range(layout, halo)
    extended = halo_rows(slab, layout, halo)
    out = model.forward_tiled(extended[None, None], tile=tile, use_checkpoint=use_checkpoint)[0, 0]
    scale, first = int(model.scale), layout.rows.start - start
    return out[scale * first:scale * (first + layout.counts[layout.rank])]
