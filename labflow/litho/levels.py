"""Wanted depth → gray levels, and what each level writes: linear levels or a measured contrast curve.

A layout holds integer gray levels 0..L-1. The depth a level writes into the resist master is
``level × level_height`` for a writer with linear levels, or the measured contrast curve's
``forward(level)`` (:class:`~labflow.litho.contrast_curve.ContrastCurve`); that direction is
:func:`labflow.litho.written.written_depth`. Here :func:`quantise_linear` and
:func:`quantise_through` map a wanted depth to the nearest level and say the error left;
:func:`level_table` describes every level of a curve; :func:`mean_per_level` averages a map (e.g.
the design depth) over the pixels of each level. Depths are metres throughout.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from labflow.errors import InputError
from labflow.litho.contrast_curve import ContrastCurve


@dataclass(frozen=True)
class Quantised:
    """Gray levels that write a wanted depth map, and the error they leave.

    ``gray``: uint16 levels; ``levels``: the writer's level count L; ``level_height``: metres per
    level for linear levels, None through a curve; ``rms_error``, ``max_error``: RMS and largest
    absolute written − wanted depth over the map, metres.
    """

    gray: np.ndarray
    levels: int
    level_height: float | None
    rms_error: float
    max_error: float


def _quantised(gray: np.ndarray, error: np.ndarray, levels: int, level_height: float | None) -> Quantised:
    return Quantised(np.asarray(gray).astype(np.uint16), levels, level_height,
                     float(np.sqrt(np.mean(np.square(error)))), float(np.abs(error).max()))


def quantise_linear(depth: np.ndarray, levels: int, level_height: float = 0.0,
                    where: str = "design") -> Quantised:
    """The nearest of ``levels`` linear levels for each wanted depth (round half to even).

    Parameters
    ----------
    depth : numpy.ndarray
        Wanted depth, metres (>= 0).
    levels : int
        Gray levels of the writer, >= 2.
    level_height : float
        Depth of one level, metres; 0: the map's largest depth over ``levels - 1``, so the deepest
        pixel gets the top level.
    where : str
        What the map is, for messages.

    Raises
    ------
    InputError
        For fewer than 2 levels, a flat map with no level height, or a map deeper than the top level.
    """
    if levels < 2:
        raise InputError(f"layout.from-design: levels = {levels}; a writer needs at least 2")
    top = float(np.max(depth))
    step = level_height or top / (levels - 1)
    if step <= 0:
        raise InputError(f"{where} is flat (max height {top} m); nothing to write")
    gray = np.rint(np.asarray(depth, np.float64) / step)
    if gray.max() > levels - 1:
        raise InputError(f"{where} needs {int(gray.max()) + 1} levels of {step:.4g} m; the writer has "
                         f"{levels}: raise level_height_m or levels")
    return _quantised(gray, gray * step - depth, levels, step)


def quantise_through(depth: np.ndarray, curve: ContrastCurve, where: str = "design",
                     curve_name: str = "the contrast curve") -> Quantised:
    """The nearest invertible level of a measured contrast curve for each wanted depth.

    Raises
    ------
    InputError
        If the map is deeper than the deepest invertible level writes.
    """
    deepest = float(curve.forward(curve.invertible_levels[-1]))
    if np.max(depth) > deepest * (1 + 1e-6):
        raise InputError(f"{where} needs {np.max(depth) * 1e6:.4f} µm of depth but {curve_name} reaches "
                         f"{deepest * 1e6:.4f} µm; scale the design or calibrate deeper")
    gray, error = curve.inverse(depth)
    return _quantised(gray, error, curve.n_levels, None)


@dataclass(frozen=True)
class LevelTable:
    """Every level of a contrast curve: ``depth`` (m) it writes, whether it is ``calibrated`` (inside
    the measured gray range; the others hold the depth of the nearer end, an extrapolation), and
    ``quantisation_error`` (m): half the depth step from level g to g + 1, the largest error left
    when a depth between the two is written with the nearer level (0 for the last level)."""

    depth: np.ndarray
    calibrated: np.ndarray
    quantisation_error: np.ndarray


def level_table(curve: ContrastCurve) -> LevelTable:
    """The :class:`LevelTable` of all ``curve.n_levels`` levels."""
    levels = np.arange(curve.n_levels)
    depth = np.asarray(curve.forward(levels), np.float64)
    lo, hi = curve.gray_range
    return LevelTable(depth, (levels >= lo) & (levels <= hi), np.diff(depth, append=depth[-1]) / 2)


def mean_per_level(tiles: Iterable[tuple[np.ndarray, np.ndarray]], levels: int) -> np.ndarray:
    """The mean of a map over the pixels of each gray level, from (gray, value) tile pairs.

    Parameters
    ----------
    tiles : iterable of (numpy.ndarray, numpy.ndarray)
        Matching tiles of the integer gray levels (0..levels-1) and of the map (any unit), so a
        layout larger than memory is averaged tile by tile.
    levels : int
        Number of gray levels L.

    Returns
    -------
    numpy.ndarray
        (L,) float64 means, NaN for a level no pixel has.
    """
    sums, counts = np.zeros(levels), np.zeros(levels)
    for gray, value in tiles:
        if gray.shape != value.shape:
            raise InputError(f"gray tile {gray.shape} and value tile {value.shape} differ in shape")
        sums += np.bincount(gray.ravel(), np.asarray(value, np.float64).ravel(), levels)
        counts += np.bincount(gray.ravel(), minlength=levels)
    with np.errstate(invalid="ignore", divide="ignore"):
        return sums / counts
