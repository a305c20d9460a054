"""The PSF of a layout too large for memory: transmission strips → streamed BL-ASM → intensity strips.

The pieces :mod:`labflow.recipes.simulate_psf` wires to records: the replica's transmission by row
strips (:func:`transmission_strips`), the streamed propagation writing raw intensity
(:func:`propagate_strips`), the per-wavelength normalisation by strips (:func:`normalised_strips`)
and the scratch arrays the propagation works in (:func:`scratch_arrays`): in memory when small, else
datasets of a scratch HDF5 file.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from labflow.errors import StoreError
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
                     wavelengths: torch.Tensor, distance_m: float, strip_bytes: int) -> np.ndarray:
    """Propagate transmission strips by streamed BL-ASM, writing ``|U|²`` (float32) into ``raw``.

    Returns
    -------
    numpy.ndarray
        (C,) the total raw intensity of each wavelength over the window (float64).
    """
    sums = np.zeros(len(wavelengths))

    def sink(ys: slice, u: torch.Tensor) -> None:
        block = u.abs().square().numpy()
        sums[:] += block.sum(axis=(-2, -1), dtype=np.float64)
        raw[:, ys, :] = block

    angular_spectrum_streamed(strips, sink, spectrum, grid, wavelengths, distance_m, strip_bytes=strip_bytes)
    return sums


def normalised_strips(raw: Any, sums: np.ndarray, rows: int) -> Iterator[tuple[slice, np.ndarray]]:
    """``raw`` ``(C, ny, nx)`` divided by each wavelength's sum, by strips of ``rows`` rows (float32)."""
    scale = sums[:, None, None].astype(np.float32)
    for y0 in range(0, raw.shape[1], rows):
        ys = slice(y0, min(y0 + rows, raw.shape[1]))
        yield ys, raw[:, ys, :] / scale


@contextmanager
def scratch_arrays(scratch_path: Callable[[], Path], spectrum_shape: tuple[int, int, int],
                   intensity_shape: tuple[int, int, int], budget: int, chunk: tuple[int, ...]
                   ) -> Iterator[tuple[Any, Any]]:
    """The padded spectrum (complex64) and raw intensity (float32) arrays of a streamed PSF.

    In memory when both fit in half of ``budget`` bytes; else datasets (the spectrum chunked
    ``(1, *chunk)``) of a scratch HDF5 file at ``scratch_path()``, removed on exit.

    Raises
    ------
    StoreError
        When the scratch file would not fit on its disk (HDF5 cannot recover from a full disk).
    """
    need = 8 * math.prod(spectrum_shape) + 4 * math.prod(intensity_shape)
    if need <= budget // 2:
        yield np.zeros(spectrum_shape, np.complex64), np.zeros(intensity_shape, np.float32)
        return
    import h5py

    path = scratch_path()
    free = shutil.disk_usage(path.parent).free
    if need + need // 100 + (1 << 20) > free:
        raise StoreError(f"simulate.psf needs {need / 1e9:.3g} GB of scratch in {path.parent} for a "
                         f"{intensity_shape[1]} x {intensity_shape[2]} px layout at {intensity_shape[0]} "
                         f"wavelength(s); {free / 1e9:.3g} GB are free; free space and retry")
    try:
        with h5py.File(path, "w") as f:
            yield (f.create_dataset("spectrum", spectrum_shape, np.complex64, chunks=(1, *chunk)),
                   f.create_dataset("intensity", intensity_shape, np.float32,
                                    chunks=(1, chunk[0], min(intensity_shape[2], 1024))))
    finally:
        path.unlink(missing_ok=True)
