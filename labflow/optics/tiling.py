"""Apply a per-tile function over a 2-D array larger than memory, with halos and exact seams.

Input and output are *array-likes* with numpy slicing: ``numpy.ndarray``, ``numpy.memmap``, an h5py
dataset (chunked for speed: choose ``tile`` as a multiple of the chunk shape). Each tile reads its core
plus a ``halo`` of neighbouring pixels (padded beyond the array edge by ``boundary``), the function runs
on that block, and only the core of the result is written. A function whose output at a pixel depends
only on input within ``halo`` pixels (a convolution kernel of radius <= halo, a litho model with that
receptive field, a band-limited propagation whose spread fits the halo) therefore gives the same result
tiled as untiled.

Memory: at most ``max_in_flight`` tiles are alive at once (read, in the function, or awaiting write),
so peak memory is about ``max_in_flight * (block_in + block_out)`` bytes, with ``block`` =
``(tile + 2 halo)^2`` pixels, independent of the array size. Reads and writes happen in the calling
thread (h5py objects are never shared between threads); only the function runs in the executor.

``boundary="inside"`` pads nothing: at the array edge the read window is shifted inward instead, so
every block has one shape and the function sees the array's true edge. A function that handles its
own edge (a convolutional litho model with its zero padding) then gives exactly its untiled result.
:func:`tile_forward` runs a torch function over the same tiles keeping the autograd graph, each tile's
activations recomputed in the backward pass (``torch.utils.checkpoint``), so gradients reach a layout
larger than the activations' memory.
"""

from __future__ import annotations

import functools
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Iterator, Literal, Protocol

import numpy as np

from labflow.errors import InputError

if TYPE_CHECKING:
    import torch

Boundary = Literal["constant", "edge", "symmetric", "reflect", "inside"]
BOUNDARIES = ("constant", "edge", "symmetric", "reflect", "inside")


class ArrayLike2D(Protocol):
    """A 2-D array readable (and, for outputs, writable) with ``[slice, slice]``."""

    shape: tuple[int, ...]
    dtype: Any

    def __getitem__(self, key: tuple[slice, slice]) -> np.ndarray: ...


@dataclass(frozen=True)
class Tile:
    """One tile of a tiling.

    Attributes
    ----------
    index : tuple of int
        ``(row, column)`` of the tile in the tiling.
    core : tuple of slice
        The source pixels this tile owns (and writes, times ``scale``).
    read : tuple of slice
        The source pixels read: the core plus the halo, clipped to the array.
    pad : tuple of tuple of int
        ``((before_y, after_y), (before_x, after_x))`` pixels added beyond the array edge so that every
        block is ``core + 2 halo`` in size.
    """

    index: tuple[int, int]
    core: tuple[slice, slice]
    read: tuple[slice, slice]
    pad: tuple[tuple[int, int], tuple[int, int]]

    @property
    def core_shape(self) -> tuple[int, int]:
        """Shape of the core, pixels."""
        return (self.core[0].stop - self.core[0].start, self.core[1].stop - self.core[1].start)

    @property
    def inner(self) -> tuple[slice, slice]:
        """Where the core lies within the block (``read`` plus ``pad``), pixels."""
        return tuple(slice(c.start - r.start + p[0], c.stop - r.start + p[0])  # type: ignore[return-value]
                     for c, r, p in zip(self.core, self.read, self.pad))


def tiles(shape: tuple[int, int], tile: tuple[int, int] | int, halo: tuple[int, int] | int = 0,
          inside: bool = False) -> list[Tile]:
    """The list of :func:`iter_tiles`' tiles (same parameters)."""
    return list(iter_tiles(shape, tile, halo, inside))


def iter_tiles(shape: tuple[int, int], tile: tuple[int, int] | int, halo: tuple[int, int] | int = 0,
               inside: bool = False) -> Iterator[Tile]:
    """Cut an array of ``shape`` into row-major tiles of at most ``tile`` pixels with a ``halo``.

    Tiles are made one at a time, so a tiling of any size costs no memory of its own.

    Parameters
    ----------
    shape : tuple of int
        Array shape ``(ny, nx)``, pixels.
    tile : int or tuple of int
        Core size ``(ty, tx)``, pixels.
    halo : int or tuple of int
        Halo width ``(hy, hx)`` read on each side, pixels.
    inside : bool
        Keep every read window inside the array: ``min(n, tile + 2 halo)`` long, shifted inward at
        the edges (so it holds at least ``halo`` pixels beyond the core wherever the array has them),
        with no padding. Otherwise windows are clipped to the array and ``pad`` makes up the rest.
    """
    tile = _pair(tile, "tile", minimum=1)
    halo = _pair(halo, "halo", minimum=0)
    return _tiles(shape, tile, halo, inside)


def _tiles(shape: tuple[int, int], tile: tuple[int, int], halo: tuple[int, int],
           inside: bool) -> Iterator[Tile]:
    for row, y0 in enumerate(range(0, shape[0], tile[0])):
        for col, x0 in enumerate(range(0, shape[1], tile[1])):
            core, read, pad = [], [], []
            for start, size, n, h in ((y0, tile[0], shape[0], halo[0]), (x0, tile[1], shape[1], halo[1])):
                stop = min(start + size, n)
                if inside:
                    lo = min(max(start - h, 0), n - min(n, size + 2 * h))
                    hi = lo + min(n, size + 2 * h)
                else:
                    lo, hi = max(start - h, 0), min(stop + h, n)
                core.append(slice(start, stop))
                read.append(slice(lo, hi))
                pad.append((0, 0) if inside else (h - (start - lo), h - (hi - stop)))
            yield Tile((row, col), (core[0], core[1]), (read[0], read[1]), (pad[0], pad[1]))


def tile_map(
    func: Callable[[np.ndarray, Tile], np.ndarray],
    source: ArrayLike2D,
    out: ArrayLike2D | None = None,
    tile: tuple[int, int] | int = 1024,
    halo: tuple[int, int] | int = 0,
    scale: int = 1,
    boundary: Boundary = "constant",
    executor: Any = None,
    max_in_flight: int | None = None,
) -> ArrayLike2D:
    """Apply ``func`` tile by tile from ``source`` into ``out``.

    Parameters
    ----------
    func : callable
        ``func(block, tile) -> result``. ``block`` is a numpy array of the tile's core plus halo
        (``tile.core_shape + 2 * halo``; with ``"inside"``, the shifted window); ``result`` is either
        that shape times ``scale`` (cropped to ``tile.inner``) or the core shape times ``scale``.
        Must be picklable for process executors.
    source : array-like
        2-D input (numpy array, memmap, h5py dataset, ...), any unit.
    out : array-like, optional
        2-D output of shape ``source.shape * scale``, writable with ``out[ys, xs] = result``; default a
        new numpy array of the first result's dtype.
    tile : int or tuple of int
        Core size, source pixels.
    halo : int or tuple of int
        Halo width on each side, source pixels.
    scale : int
        Output pixels per source pixel per axis (e.g. 4 for a litho model that upsamples 1 um -> 250 nm).
    boundary : {"constant", "edge", "symmetric", "reflect", "inside"}
        ``numpy.pad`` mode for the halo beyond the array edge (``"constant"`` pads zeros), or
        ``"inside"``: no padding, windows shifted inward (see the module notes).
    executor : optional
        Anything with ``submit(fn, *args)`` returning futures with ``.result()``
        (``concurrent.futures`` executors, a ``dask.distributed.Client``) or with ``map(fn, iterable)``;
        ``None`` runs in the calling thread.
    max_in_flight : int, optional
        Most tiles alive at once; default 1 without an executor, else 4.

    Returns
    -------
    array-like
        ``out``.
    """
    if len(source.shape) != 2:
        raise InputError(f"tile_map takes a 2-D source, got shape {tuple(source.shape)}")
    if boundary not in BOUNDARIES:
        raise InputError(f"boundary must be one of {', '.join(BOUNDARIES)}; got {boundary!r}")
    if int(scale) != scale or scale < 1:
        raise InputError(f"scale must be a positive integer, got {scale}")
    out_shape = (source.shape[0] * scale, source.shape[1] * scale)
    if out is not None and tuple(out.shape) != out_shape:
        raise InputError(f"output has shape {tuple(out.shape)} but source {tuple(source.shape)} x scale "
                         f"{scale} needs {out_shape}")
    halo = _pair(halo, "halo", minimum=0)
    in_flight = max_in_flight or (1 if executor is None else 4)
    run = functools.partial(_run_tile, func, scale)
    grid = iter_tiles(source.shape, tile, halo, inside=boundary == "inside")
    jobs = ((t, _read_block(source, t, boundary)) for t in grid)
    target: Any = out  # made on the first result when not given: its dtype is the function's
    for tile_, result in _execute(run, jobs, executor, in_flight):
        if target is None:
            target = np.zeros(out_shape, dtype=result.dtype)
        ys, xs = tile_.core
        target[ys.start * scale:ys.stop * scale, xs.start * scale:xs.stop * scale] = result
    return target


def _run_tile(func: Callable, scale: int, block: np.ndarray, tile_: Tile) -> np.ndarray:
    result = np.asarray(func(block, tile_))
    core = tile_.core_shape
    if result.shape == (block.shape[0] * scale, block.shape[1] * scale):
        return result[_scaled(tile_.inner[0], scale), _scaled(tile_.inner[1], scale)]
    if result.shape == (core[0] * scale, core[1] * scale):
        return result
    raise InputError(
        f"tile {tile_.index}: function returned shape {result.shape} for a block of {block.shape} "
        f"(core {core}, scale {scale}); return the block or the core shape times scale"
    )


def _scaled(s: slice, scale: int) -> slice:
    return slice(s.start * scale, s.stop * scale)


def tile_forward(
    func: Callable[[torch.Tensor], torch.Tensor],
    x: torch.Tensor,
    tile: tuple[int, int] | int,
    halo: tuple[int, int] | int,
    scale: int = 1,
    use_checkpoint: bool = True,
) -> torch.Tensor:
    """Differentiable tiled ``func(x)``: the same values and gradients as untiled, tiles as in ``"inside"``.

    Parameters
    ----------
    func : callable
        ``(..., h, w) -> (..., scale h, scale w)`` torch function (e.g. a litho model) whose output at a
        pixel depends on input within ``halo`` pixels, or on the array edge within that distance.
    x : torch.Tensor
        ``(..., H, W)`` input (may require grad), any unit.
    tile, halo : int or tuple of int
        Core size and context on each side, input pixels.
    scale : int
        Output pixels per input pixel per axis.
    use_checkpoint : bool
        Recompute each tile's activations during backward instead of storing them, so the graph holds
        only the tile inputs and the assembled output.

    Returns
    -------
    torch.Tensor
        ``(..., scale H, scale W)``.
    """
    import torch
    from torch.utils.checkpoint import checkpoint

    def run(block: torch.Tensor, inner: tuple[slice, slice]) -> torch.Tensor:
        return func(block)[..., _scaled(inner[0], scale), _scaled(inner[1], scale)]

    grid = tiles(tuple(x.shape[-2:]), tile, halo, inside=True)  # type: ignore[arg-type]
    columns = max(t.index[1] for t in grid) + 1
    parts = [checkpoint(run, x[..., t.read[0], t.read[1]], t.inner, use_reentrant=False) if use_checkpoint
             else run(x[..., t.read[0], t.read[1]], t.inner) for t in grid]
    return torch.cat([torch.cat(parts[i:i + columns], dim=-1) for i in range(0, len(parts), columns)], dim=-2)


def _read_block(source: ArrayLike2D, tile_: Tile, boundary: Boundary) -> np.ndarray:
    block = np.asarray(source[tile_.read])
    if boundary != "inside" and any(p for pair in tile_.pad for p in pair):
        block = np.pad(block, tile_.pad, mode=boundary)
    return block


def _execute(
    run: Callable, jobs: Iterator[tuple[Tile, np.ndarray]], executor: Any, in_flight: int
) -> Iterator[tuple[Tile, np.ndarray]]:
    """Yield ``(tile, result)`` in tile order with at most ``in_flight`` tiles alive."""
    if executor is None:
        for tile_, block in jobs:
            yield tile_, run(block, tile_)
    elif hasattr(executor, "submit"):
        pending: deque = deque()
        for tile_, block in jobs:
            pending.append((tile_, executor.submit(run, block, tile_)))
            del block
            if len(pending) >= in_flight:
                done_tile, future = pending.popleft()
                yield done_tile, future.result()
        while pending:
            done_tile, future = pending.popleft()
            yield done_tile, future.result()
    elif hasattr(executor, "map"):
        batch: list = []
        for job in jobs:
            batch.append(job)
            if len(batch) >= in_flight:
                yield from _map_batch(executor, run, batch)
                batch = []
        yield from _map_batch(executor, run, batch)
    else:
        raise InputError(f"executor {type(executor).__name__} has neither submit() nor map()")


def _map_batch(executor: Any, run: Callable, batch: list) -> Iterator[tuple[Tile, np.ndarray]]:
    if batch:
        tiles_, blocks = zip(*batch)
        yield from zip(tiles_, executor.map(run, blocks, tiles_))


def _pair(value: tuple[int, int] | int, name: str, minimum: int) -> tuple[int, int]:
    pair: tuple[Any, ...] = (value, value) if np.isscalar(value) else tuple(value)  # type: ignore[arg-type]
    if len(pair) != 2 or any(int(v) != v or v < minimum for v in pair):
        raise InputError(f"{name} must be one or two integers >= {minimum}, got {value!r}")
    return (int(pair[0]), int(pair[1]))
