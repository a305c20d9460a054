"""Scratch arrays of a streamed computation: in memory when small, else datasets of a scratch HDF5 file."""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from labflow.errors import StoreError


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
            spectrum = f.create_dataset("spectrum", spectrum_shape, np.complex64, chunks=(1, *chunk))
            spectrum.attrs["units"] = "1"
            intensity = f.create_dataset("intensity", intensity_shape, np.float32,
                                         chunks=(1, chunk[0], min(intensity_shape[2], 1024)))
            intensity.attrs["units"] = "1"
            yield spectrum, intensity
    finally:
        path.unlink(missing_ok=True)
