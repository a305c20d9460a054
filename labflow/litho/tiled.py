"""Running a litho model over layouts too large for memory: tiles with a receptive-field halo.

Each tile is cut from the layout with a halo of ``receptive_field // 2`` input pixels (at the
layout edge the model's own padding applies, as it would untiled), run through the model and
cropped back to its core, so the result equals the untiled one. Memory holds one tile of
activations at a time: :func:`predict_tiled` streams between array-likes (numpy, memmap, HDF5
datasets); :func:`forward_tiled` keeps the graph, recomputing each tile's activations in the
backward pass (``torch.utils.checkpoint``) so gradients reach the layout at scale.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from torch.utils.checkpoint import checkpoint

from labflow.errors import InputError
from labflow.litho.base import LithoModel


def windows(size: int, tile: int, halo: int) -> Iterator[tuple[slice, slice, slice]]:
    """Tiles along one axis, every read window the same length.

    Each window is ``min(size, tile + 2·halo)`` long and holds its core plus at least ``halo``
    pixels on every side that is not the end of the axis; near an end the window is shifted
    inward rather than shortened, so every tile has one shape (one set of kernels and buffers,
    flat memory).

    Parameters
    ----------
    size : int
        Axis length, input pixels.
    tile : int
        Core length of each tile, input pixels.
    halo : int
        Context needed on each side of a core, input pixels.

    Yields
    ------
    (slice, slice, slice)
        The core in the layout, the window read from the layout, and the core within the window
        (all in input pixels).
    """
    if tile < 1:
        raise InputError(f"tile size must be >= 1 input pixel; got {tile}")
    length = min(size, tile + 2 * halo)
    for start in range(0, size, tile):
        stop = min(start + tile, size)
        lo = min(max(0, start - halo), size - length)
        yield slice(start, stop), slice(lo, lo + length), slice(start - lo, stop - lo)


def _scaled(s: slice, scale: int) -> slice:
    return slice(s.start * scale, s.stop * scale)


def predict_tiled(model: LithoModel, layout: Any, tile: int = 256, out: Any = None) -> Any:
    """Predict heights over a 2-D layout tile by tile, without gradients.

    Parameters
    ----------
    model : LithoModel
        Any registered litho model.
    layout : array_like
        (H, W) layout heights, metres; anything sliceable into numpy (numpy array, memmap, h5py
        dataset), read one tile window at a time.
    tile : int
        Core tile side, input pixels.
    out : array_like, optional
        Writable (s·H, s·W) destination (s = ``model.scale``), e.g. a chunked h5py dataset;
        a float32 numpy array is allocated if omitted.

    Returns
    -------
    array_like
        ``out``, filled with predicted heights in metres.
    """
    if len(layout.shape) != 2:
        raise InputError(f"tiled prediction takes a 2-D (H, W) layout; got shape {tuple(layout.shape)}")
    s, halo = model.scale, model.receptive_field // 2
    height, width = layout.shape
    out = np.empty((s * height, s * width), np.float32) if out is None else out
    if tuple(out.shape) != (s * height, s * width):
        raise InputError(
            f"tiled output has shape {tuple(out.shape)}; model scale {s} needs {(s * height, s * width)}"
        )
    with torch.no_grad():
        for core_y, read_y, crop_y in windows(height, tile, halo):
            for core_x, read_x, crop_x in windows(width, tile, halo):
                x = torch.as_tensor(np.asarray(layout[read_y, read_x], np.float32))[None, None]
                y = model(x)[0, 0, _scaled(crop_y, s), _scaled(crop_x, s)]
                out[_scaled(core_y, s), _scaled(core_x, s)] = y.numpy()
    return out


def forward_tiled(
    model: LithoModel, layout: torch.Tensor, tile: int = 256, use_checkpoint: bool = True
) -> torch.Tensor:
    """Differentiable tiled forward pass: the same result and gradients as ``model(layout)``.

    Parameters
    ----------
    model : LithoModel
        Any registered litho model.
    layout : torch.Tensor
        (B, 1, H, W) layout heights, metres (may require grad).
    tile : int
        Core tile side, input pixels.
    use_checkpoint : bool
        Recompute each tile's activations during backward instead of storing them, so the graph
        holds only the tile inputs and the assembled output.

    Returns
    -------
    torch.Tensor
        (B, 1, s·H, s·W) predicted heights, metres.
    """
    s, halo = model.scale, model.receptive_field // 2
    height, width = layout.shape[-2:]

    def run(x: torch.Tensor, crop_y: slice, crop_x: slice) -> torch.Tensor:
        return model(x)[..., _scaled(crop_y, s), _scaled(crop_x, s)]

    rows = []
    for _, read_y, crop_y in windows(height, tile, halo):
        row = []
        for _, read_x, crop_x in windows(width, tile, halo):
            x = layout[..., read_y, read_x]
            row.append(
                checkpoint(run, x, crop_y, crop_x, use_reentrant=False)
                if use_checkpoint
                else run(x, crop_y, crop_x)
            )
        rows.append(torch.cat(row, dim=-1))
    return torch.cat(rows, dim=-2)
