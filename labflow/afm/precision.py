"""The precision a measured channel is stored at: float32 where the file's own precision fits it.

Rule, from the values themselves (the readers scale every format to SI float64 first): a channel
is stored as float32 when

* every finite value is exactly a float32 (float32 data that the reader did not rescale), or
* the distinct values lie on one uniform grid of step ``s`` (integer counts times a scale, as
  almost every instrument stores them) spanning at most 2**24 steps, and float32's spacing at the
  largest magnitude is below ``s`` -- so rounding to float32 (at most half that spacing) keeps
  every level the file holds apart and in order;

and float32 does not overflow or flush a value below its normal range. Otherwise it is float64:
32-bit counts that use their resolution (Nanosurf ``.nid`` Z at ~1 fm per count), float64 data
whose values are not float32's, and float32 data a reader rescaled (a conservative choice: it
costs space, never precision).
"""

from __future__ import annotations

import numpy as np

_F32_MAX, _F32_TINY = float(np.finfo(np.float32).max), float(np.finfo(np.float32).tiny)
_LEVELS = 2**24  # float32's significand: the levels it resolves across a binade


def needs_float64(values: np.ndarray) -> bool:
    """Whether storing ``values`` as float32 could lose precision the file has (see module).

    Parameters
    ----------
    values
        A channel's values in SI units (any shape, float or integer dtype; NaN ignored).
    """
    finite = np.unique(values[np.isfinite(values)])  # sorted, distinct
    if finite.size == 0:
        return False
    magnitude = np.abs(finite)
    largest = float(magnitude.max())
    if largest > _F32_MAX or np.any((magnitude > 0) & (magnitude < _F32_TINY)):
        return True
    if np.array_equal(finite.astype(np.float32), finite):
        return False
    if finite.size == 1:
        return True
    step = float(np.diff(finite).min())
    levels = (finite - finite[0]) / step
    on_grid = np.abs(levels - np.rint(levels)).max() <= 1e-3
    return not (on_grid and levels[-1] <= _LEVELS and float(np.spacing(np.float32(largest))) < step)


def storage_precision(values: np.ndarray) -> np.ndarray:
    """``values`` as float32 where :func:`needs_float64` allows it, else as float64.

    Parameters
    ----------
    values
        A channel's values in SI units.

    Returns
    -------
    numpy.ndarray
        float32 (the nearest float32 of each value) or float64, same shape.
    """
    return np.asarray(values, dtype=np.float64 if needs_float64(values) else np.float32)
