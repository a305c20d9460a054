"""The PSF of a layout too large for memory: transmission strips → streamed BL-ASM → intensity strips.

The pieces :mod:`labflow.recipes.simulate_psf` wires to records: the replica's transmission by row
strips (:func:`transmission_strips`), the streamed propagation writing raw intensity
(:func:`propagate_strips`) and the per-wavelength normalisation by strips (:func:`normalised_strips`).
The arrays the propagation works in come from :func:`labflow.store.scratch.scratch_arrays`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np
import torch

from labflow.optics.grid import Grid
from labflow.optics.streaming import angular_spectrum_streamed
from labflow.optics.thin_element import transmission


def transmission_strips(gray_strips: Iterable[tuple[slice, np.ndarray]],
                        depth_of: Callable[[np.ndarray], np.ndarray], grid: Grid, wavelengths: torch.Tensor,
                        material: Any, aperture_diameter_m: float = 0.0
                        ) -> Iterator[tuple[slice, torch.Tensor]]:
    """The replica's transmission ``(C, rows, nx)`` strip by strip (its height is the master's depth).

    Parameters
    ----------
    gray_strips : iterable of (row slice, gray levels)
        Full-width row strips of the layout.
    depth_of : callable
        Gray levels → written depth, metres (:func:`labflow.litho.written.written_depth`).
    grid : Grid
        The layout's grid (sample coordinates for the aperture).
    wavelengths : torch.Tensor
        (C,) wavelengths, metres.
    material
        The replica's material (``n(λ)``).
    aperture_diameter_m : float
        A circular aperture centred on the optical axis, metres; 0 leaves the whole layout open.
    """
    for ys, gray in gray_strips:
        u = transmission(torch.as_tensor(depth_of(gray)), wavelengths, material)
        if aperture_diameter_m:
            r2 = grid.y[ys, None] ** 2 + grid.x[None, :] ** 2
            u = u * torch.as_tensor(r2 <= (aperture_diameter_m / 2) ** 2)
        yield ys, u


def propagate_strips(strips: Iterable[tuple[slice, torch.Tensor]], spectrum: Any, raw: Any, grid: Grid,
                     wavelengths: torch.Tensor, distance_m: float, strip_bytes: int,
                     progress: Callable[[str, float], None] | None = None) -> np.ndarray:
    """Propagate transmission strips by streamed BL-ASM, writing ``|U|²`` (float32) into ``raw``.

    ``progress(message, fraction done)`` is told after each strip read (the first half) and each
    strip of intensity written (the second half).

    Returns
    -------
    numpy.ndarray
        (C,) the total raw intensity of each wavelength over the window (float64).
    """
    sums = np.zeros(len(wavelengths))
    rows = grid.shape[0]
    tell = progress or (lambda message, fraction: None)

    def read() -> Iterator[tuple[slice, torch.Tensor]]:
        for ys, u in strips:
            yield ys, u
            tell(f"transmission rows {ys.stop}/{rows}", 0.5 * ys.stop / rows)

    def sink(ys: slice, u: torch.Tensor) -> None:
        block = u.abs().square().numpy()
        sums[:] += block.sum(axis=(-2, -1), dtype=np.float64)
        raw[:, ys, :] = block
        tell(f"propagated rows {ys.stop}/{rows}", 0.5 + 0.5 * ys.stop / rows)

    angular_spectrum_streamed(read(), sink, spectrum, grid, wavelengths, distance_m, strip_bytes=strip_bytes)
    return sums


def normalised_strips(raw: Any, sums: np.ndarray, rows: int) -> Iterator[tuple[slice, np.ndarray]]:
    """``raw`` ``(C, ny, nx)`` divided by each wavelength's sum, by strips of ``rows`` rows (float32)."""
    scale = sums[:, None, None].astype(np.float32)
    for y0 in range(0, raw.shape[1], rows):
        ys = slice(y0, min(y0 + rows, raw.shape[1]))
        yield ys, raw[:, ys, :] / scale
