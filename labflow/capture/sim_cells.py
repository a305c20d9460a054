"""Simulated channel PSFs of a simulation larger than memory, for :func:`labflow.capture.compare.compare`.

A channel's energy and centroid come from one pass over the intensity in tiles; its cells are read
only where the sensor window falls (:class:`labflow.capture.compare.Cells`), a block at a time with a
margin, so that the few placements :func:`labflow.capture.compare.align_to` tries read the
simulation once or twice. The values are those of :func:`labflow.capture.compare.channel_psfs` on
the whole intensity, to rounding.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence

import numpy as np

from labflow.capture.compare import BANDS_M, Cells, band_members, channel_mean

Index = tuple[slice, ...]


def streamed_cells(tiles: Iterable[tuple[Index, np.ndarray]], region: Callable[[Index], np.ndarray],
                   shape: tuple[int, ...], wavelengths_m: Sequence[float],
                   bands_m: Mapping[str, tuple[float, float]] = BANDS_M) -> dict[str, Cells]:
    """The :class:`Cells` of each camera channel of a simulated intensity read in pieces.

    Parameters
    ----------
    tiles
        ``(index, block)`` over the whole intensity, each block ``(L, rows, cols)`` (or
        ``(rows, cols)`` for one wavelength) with all wavelengths.
    region
        ``region(index)`` → the intensity block at ``index`` (an index over all axes).
    shape
        The intensity's shape, ``(L, h, w)`` or ``(h, w)``.
    wavelengths_m, bands_m
        As for :func:`labflow.capture.compare.channel_psfs`.
    """
    flat = len(shape) == 2
    members = band_members(1 if flat else shape[0], wavelengths_m, bands_m)
    sums = {name: np.zeros(3) for name in members}  # energy, sum of y * energy, sum of x * energy
    for index, block in tiles:
        stack = block[None] if block.ndim == 2 else block
        rows, cols = index[-2:]
        y = np.arange(rows.start, rows.start + stack.shape[-2], dtype=np.float64)
        x = np.arange(cols.start, cols.start + stack.shape[-1], dtype=np.float64)
        for name, inside in members.items():
            energy = channel_mean(stack, inside)
            sums[name] += (energy.sum(), y @ energy.sum(axis=1), energy.sum(axis=0) @ x)
    plane = (shape[-2], shape[-1])
    out = {}
    for name, (total, sy, sx) in sums.items():
        centre = (float(sy / total), float(sx / total)) if total > 0 else (float("nan"),) * 2
        out[name] = Cells(plane, float(total), centre, _BlockCache(region, members[name], flat, plane).read)
    return out


class _BlockCache:
    """One channel's cells by region, read from the intensity a block (with a margin) at a time."""

    def __init__(self, region: Callable[[Index], np.ndarray], inside: np.ndarray, flat: bool,
                 plane: tuple[int, int]):
        self.region, self.inside, self.flat, self.plane = region, inside, flat, plane
        self.box: tuple[slice, slice] = (slice(0, 0), slice(0, 0))
        self.cells = np.zeros((0, 0))

    def read(self, rows: slice, cols: slice) -> np.ndarray:
        if not all(b.start <= s.start and s.stop <= b.stop for s, b in zip((rows, cols), self.box)):
            self.box = (self._grown(rows, self.plane[0]), self._grown(cols, self.plane[1]))
            block = self.region(self.box if self.flat else (slice(None), *self.box))
            self.cells = channel_mean(block[None] if self.flat else block, self.inside)
        r0, c0 = self.box[0].start, self.box[1].start
        return self.cells[rows.start - r0:rows.stop - r0, cols.start - c0:cols.stop - c0]

    @staticmethod
    def _grown(span: slice, n: int) -> slice:
        """``span`` with half its length more on each side (at least 8 cells), within ``0 .. n``."""
        margin = max(8, (span.stop - span.start) // 2)
        return slice(max(0, span.start - margin), min(n, span.stop + margin))
