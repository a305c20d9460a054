"""Wanted depth → gray levels, and what each level writes: linear levels or a measured contrast curve.

A layout holds integer gray levels 0..L-1. The depth a level writes into the resist master is
``level × level_height`` for a writer with linear levels, or the measured contrast curve's
``forward(level)`` (:class:`~labflow.litho.contrast_curve.ContrastCurve`); that direction is
:func:`labflow.litho.written.written_depth`. Here :func:`quantise_linear` and
:func:`quantise_through` map a wanted depth to the nearest level and say the error left; a map
larger than memory is quantised the same way in two passes over its tiles: :func:`deepest`, then
:func:`quantise_tiles` with the :class:`LevelMap` that :func:`linear_level_map` or
:func:`curve_level_map` make of that depth (the in-memory functions use the same two, whole);
:func:`level_table` describes every level of a curve; :func:`mean_per_level` averages a map (e.g.
the design depth) over the pixels of each level. Depths are metres throughout.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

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


@dataclass(frozen=True)
class LevelMap:
    """Wanted depth → gray level, for one map: ``levels`` L and either linear levels of
    ``level_height`` metres or a measured ``curve``. Made by :func:`linear_level_map` or
    :func:`curve_level_map` from the map's deepest depth, which is all its range checks need; then
    applied to the whole map or to each of its tiles alike. ``where`` names the map in messages."""

    levels: int
    level_height: float | None
    curve: ContrastCurve | None = None
    where: str = "design"

    def __call__(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The uint16 levels of wanted depths (m) and the written − wanted error (m, float64).

        Raises
        ------
        InputError
            For a depth that is not finite, or (linear levels) one below the first level's half
            step: no gray level writes it, and uint16 would wrap it to the deepest one.
        """
        depth = np.asarray(depth, np.float64)
        if not np.isfinite(depth).all():
            raise InputError(f"{self.where} holds NaN or infinite depths; a writer needs a finite "
                             f"depth at every pixel")
        if self.curve is not None:
            gray, error = self.curve.inverse(depth)
        elif self.level_height is not None:
            gray = np.rint(depth / self.level_height)
            if gray.size and gray.min() < 0:
                raise InputError(f"{self.where} reaches {depth.min():.4g} m, below the resist surface "
                                 f"(depth 0); a depth map is >= 0: check its sign or offset it")
            error = gray * self.level_height - depth
        else:
            raise InputError("a level map needs a level height or a contrast curve; make it with "
                             "linear_level_map or curve_level_map")
        return gray.astype(np.uint16), error


@dataclass
class ErrorTally:
    """Sum of squares, largest magnitude and count of errors added tile by tile (m)."""

    squares: float = 0.0
    largest: float = 0.0
    count: int = 0

    def add(self, error: np.ndarray) -> None:
        """Add one tile's errors."""
        if error.size:
            self.squares += float(np.sum(np.square(error)))
            self.largest = max(self.largest, float(np.abs(error).max()))
            self.count += error.size

    @property
    def rms(self) -> float:
        """RMS of all errors added, m (NaN for none)."""
        return math.sqrt(self.squares / self.count) if self.count else math.nan


def linear_level_map(top: float, levels: int, level_height: float = 0.0, where: str = "design") -> LevelMap:
    """Linear levels for a map whose largest wanted depth is ``top`` (m); see :func:`quantise_linear`.

    Raises
    ------
    InputError
        For fewer than 2 levels, a flat map with no level height, or a map deeper than the top level.
    """
    if levels < 2:
        raise InputError(f"layout.from-design: levels = {levels}; a writer needs at least 2")
    top = float(top)
    if not math.isfinite(top):
        raise InputError(f"{where} holds NaN or infinite depths; a writer needs a finite depth at "
                         f"every pixel")
    step = level_height or top / (levels - 1)
    if step <= 0:
        raise InputError(f"{where} is flat (max height {top} m); nothing to write")
    need = np.rint(top / step)  # rint is monotonic: the deepest pixel's level is the map's largest
    if need > levels - 1:
        raise InputError(f"{where} needs {int(need) + 1} levels of {step:.4g} m; the writer has "
                         f"{levels}: raise level_height_m or levels")
    return LevelMap(levels, step, where=where)


def curve_level_map(top: float, curve: ContrastCurve, where: str = "design",
                    curve_name: str = "the contrast curve") -> LevelMap:
    """The levels of a measured curve for a map whose largest wanted depth is ``top`` (m).

    Raises
    ------
    InputError
        If the map is deeper than the deepest invertible level writes.
    """
    reach = float(curve.forward(curve.invertible_levels[-1]))
    if not math.isfinite(top):
        raise InputError(f"{where} holds NaN or infinite depths; a writer needs a finite depth at "
                         f"every pixel")
    if top > reach * (1 + 1e-6):
        raise InputError(f"{where} needs {top * 1e6:.4f} µm of depth but {curve_name} reaches "
                         f"{reach * 1e6:.4f} µm; scale the design or calibrate deeper")
    return LevelMap(curve.n_levels, None, curve, where)


def _quantised(depth: np.ndarray, level_map: LevelMap) -> Quantised:
    gray, error = level_map(depth)
    tally = ErrorTally()
    tally.add(error)
    return Quantised(gray, level_map.levels, level_map.level_height, tally.rms, tally.largest)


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
    return _quantised(depth, linear_level_map(float(np.max(depth)), levels, level_height, where))


def quantise_through(depth: np.ndarray, curve: ContrastCurve, where: str = "design",
                     curve_name: str = "the contrast curve") -> Quantised:
    """The nearest invertible level of a measured contrast curve for each wanted depth.

    Raises
    ------
    InputError
        If the map is deeper than the deepest invertible level writes.
    """
    return _quantised(depth, curve_level_map(float(np.max(depth)), curve, where, curve_name))


@dataclass(frozen=True)
class QuantisedTiles:
    """What :func:`quantise_tiles` wrote: ``levels``, ``level_height`` (m, None through a curve),
    and the ``rms_error`` and ``max_error`` (m) over the whole map, as :class:`Quantised` has them."""

    levels: int
    level_height: float | None
    rms_error: float
    max_error: float


def deepest(tiles: Iterable[np.ndarray], where: str = "design") -> float:
    """The largest wanted depth (m) over a map's tiles: the first pass of a streamed quantisation.

    Raises
    ------
    InputError
        If the tiles hold no sample.
    """
    top = -math.inf
    for t in tiles:
        if np.size(t):
            top = max(top, float(np.max(t)))
    if top == -math.inf:
        raise InputError(f"{where} has no samples; nothing to write")
    return top


def quantise_tiles(level_map: LevelMap, tiles: Iterable[tuple[Any, np.ndarray]], out: Any) -> QuantisedTiles:
    """Write the levels of each ``(index, depth)`` tile into ``out[index]`` and tally the error.

    The second pass of a streamed quantisation (the first, :func:`deepest`, gives the figure that
    :func:`linear_level_map` or :func:`curve_level_map` make ``level_map`` from): memory is one
    tile's, and ``out`` (e.g. a record's :meth:`~labflow.store.writer.RecordWriter.create_array`
    sink) receives the same levels the whole map would get, the errors the same to float rounding.
    """
    tally = ErrorTally()
    for index, depth in tiles:
        gray, error = level_map(depth)
        out[index] = gray
        tally.add(error)
    return QuantisedTiles(level_map.levels, level_map.level_height, tally.rms, tally.largest)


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
