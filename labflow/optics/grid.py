"""Sampling grids in metres and resampling between grids whose pitches have an integer ratio.

A :class:`Grid` is the geometry of a 2-D sampled quantity (a height map, a field, a sensor): its shape
``(ny, nx)``, its pitch ``(dy, dx)`` and its ``origin``.

**Origin convention (the one labflow uses everywhere):** ``origin`` is the position ``(y, x)`` of
sample ``(0, 0)``, the *centre* of pixel ``(0, 0)``. Sample ``(i, j)`` sits at
``(origin_y + i*dy, origin_x + j*dx)`` and its pixel covers half a pitch on each side. The store's
``origin`` of an array means exactly this, and its HDF5 axis coordinates ``y``/``x`` are these
sample positions, so ``Grid(shape, info.pitch, info.origin)`` of a stored array and
``Array(..., pitch=grid.pitch, origin=grid.origin)`` of a grid need no conversion either way.

Resampling by an integer ratio keeps the grid's footprint (its outer edges, :attr:`Grid.corner`)
fixed, which is what the writer, the litho model and the simulation grids of the lab share
(design 1-2 um, litho input 1 um, simulation input / r); the first sample of the finer grid
moves inwards by half the difference of the pitches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, TypeVar

import numpy as np
import torch

from labflow.errors import InputError, SamplingError
from labflow.validate import check_pitch

ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)

_RATIO_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Grid:
    """A regular 2-D sampling grid.

    Parameters
    ----------
    shape : tuple of int
        Number of samples ``(ny, nx)``.
    pitch : tuple of float
        Sample spacing ``(dy, dx)``, metres.
    origin : tuple of float
        Position ``(y, x)`` of sample ``(0, 0)``, the centre of pixel ``(0, 0)``, metres (the
        store's ``origin``; see the module). Default ``(0, 0)``.
    """

    shape: tuple[int, int]
    pitch: tuple[float, float]
    origin: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        shape = tuple(int(n) for n in self.shape)
        pitch = tuple(float(p) for p in self.pitch)
        origin = tuple(float(o) for o in self.origin)
        if len(shape) != 2 or min(shape) < 1:
            raise InputError(f"grid shape must be two positive integers (ny, nx), got {self.shape}")
        if len(pitch) != 2:
            raise InputError(f"grid pitch must be two lengths (dy, dx) in metres, got {self.pitch}")
        check_pitch(pitch, "grid pitch")
        if len(origin) != 2 or not all(math.isfinite(o) for o in origin):
            raise InputError(f"grid origin must be two finite lengths (y, x) in metres, got {self.origin}")
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "pitch", pitch)
        object.__setattr__(self, "origin", origin)

    @classmethod
    def centered(cls, shape: tuple[int, int], pitch: tuple[float, float] | float) -> Grid:
        """A grid whose sample ``(ny // 2, nx // 2)`` lies on the optical axis ``(0, 0)``.

        This is the FFT convention: the coordinate of sample ``i`` is ``(i - n // 2) * d``.

        Parameters
        ----------
        shape : tuple of int
            Number of samples ``(ny, nx)``.
        pitch : float or tuple of float
            Sample spacing ``(dy, dx)`` or one spacing for both axes, metres.
        """
        pair = _pair(pitch)
        origin = (-(shape[0] // 2) * pair[0], -(shape[1] // 2) * pair[1])
        return cls(shape, pair, origin)

    @property
    def extent(self) -> tuple[float, float]:
        """Physical size ``(Ly, Lx) = (ny*dy, nx*dx)``, metres."""
        return (self.shape[0] * self.pitch[0], self.shape[1] * self.pitch[1])

    @property
    def corner(self) -> tuple[float, float]:
        """Position ``(y, x)`` of the outer corner of pixel ``(0, 0)`` (half a pitch before
        sample ``(0, 0)``), metres: where the grid's footprint begins."""
        return (self.origin[0] - self.pitch[0] / 2, self.origin[1] - self.pitch[1] / 2)

    @property
    def y(self) -> np.ndarray:
        """Sample (pixel-centre) coordinates along y, shape ``(ny,)``, metres (float64); the same
        numbers as a stored array's HDF5 ``y`` axis."""
        return self.origin[0] + self.pitch[0] * np.arange(self.shape[0])

    @property
    def x(self) -> np.ndarray:
        """Sample (pixel-centre) coordinates along x, shape ``(nx,)``, metres (float64); the same
        numbers as a stored array's HDF5 ``x`` axis."""
        return self.origin[1] + self.pitch[1] * np.arange(self.shape[1])

    def axes(self, rows: slice, cols: slice) -> tuple[np.ndarray, np.ndarray]:
        """Sample coordinates ``(y, x)`` of a window of the grid, metres (float64).

        The same numbers as ``grid.y[rows]`` and ``grid.x[cols]`` (``rows`` and ``cols`` are slices
        with a start and a stop, step 1), made without the whole axes: for a tile of a large grid.
        """
        return (self.origin[0] + self.pitch[0] * np.arange(rows.start, rows.stop),
                self.origin[1] + self.pitch[1] * np.arange(cols.start, cols.stop))

    def center(self) -> tuple[float, float]:
        """Position ``(y, x)`` of the middle of the grid's footprint, metres."""
        (y0, x0), (ny, nx), (dy, dx) = self.origin, self.shape, self.pitch
        return (y0 + (ny - 1) * dy / 2, x0 + (nx - 1) * dx / 2)

    def frequencies(self, padded_shape: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Spatial frequencies ``(fy, fx)`` of an FFT over the grid (unshifted order), cycles/metre.

        Parameters
        ----------
        padded_shape : tuple of int, optional
            FFT size ``(py, px)`` when the grid is zero-padded; default the grid's own shape.
        """
        py, px = padded_shape or self.shape
        return np.fft.fftfreq(py, self.pitch[0]), np.fft.fftfreq(px, self.pitch[1])

    def resampled(self, pitch: tuple[float, float] | float) -> Grid:
        """The grid with the same footprint at a pitch whose ratio to this one is an integer per axis.

        Parameters
        ----------
        pitch : float or tuple of float
            New spacing ``(dy, dx)`` or one spacing for both axes, metres.

        Raises
        ------
        SamplingError
            If a ratio is not an integer (in either direction) or the footprint is not a whole
            number of new pixels.
        """
        pair = _pair(pitch)
        shape = []
        for axis, (n, old, new) in enumerate(zip(self.shape, self.pitch, pair)):
            up, down = integer_ratio(old, new, axis="yx"[axis])
            if n * up % down:
                raise SamplingError(
                    f"grid of {n} px at {old:.6g} m along {'yx'[axis]} is not a whole number of "
                    f"{new:.6g} m pixels ({n * old / new:.6g}); crop it to a multiple of {down} px first"
                )
            shape.append(n * up // down)
        corner = self.corner
        return Grid((shape[0], shape[1]), pair, (corner[0] + pair[0] / 2, corner[1] + pair[1] / 2))

    def require_shape(self, array_shape: tuple[int, ...], name: str = "array") -> None:
        """Raise :class:`InputError` unless the last two dimensions of ``array_shape`` equal its shape."""
        if tuple(array_shape[-2:]) != self.shape:
            raise InputError(
                f"{name} has spatial shape {tuple(array_shape[-2:])} but its grid is {self.shape}; "
                "pass the grid the array was sampled on"
            )


def _pair(pitch: tuple[float, float] | float) -> tuple[float, float]:
    """``(dy, dx)`` from one spacing for both axes or from the pair itself, metres."""
    if isinstance(pitch, (int, float, np.number)):
        return (float(pitch), float(pitch))
    if len(pitch) != 2:
        raise InputError(f"grid pitch must be one length or two (dy, dx) in metres, got {pitch}")
    return (float(pitch[0]), float(pitch[1]))


def integer_ratio(pitch_from: float, pitch_to: float, axis: str = "") -> tuple[int, int]:
    """Return ``(up, down)`` with ``pitch_from / pitch_to == up / down`` and one of them equal to 1.

    Parameters
    ----------
    pitch_from, pitch_to : float
        Source and destination pitch, metres.
    axis : str
        Axis name used in the error message.

    Raises
    ------
    SamplingError
        If neither ``pitch_from / pitch_to`` nor its inverse is an integer.
    """
    ratio = pitch_from / pitch_to
    for up, down in ((round(ratio), 1), (1, round(1 / ratio))):
        if up >= 1 and down >= 1 and abs(up / down - ratio) <= _RATIO_TOLERANCE * max(ratio, 1 / ratio):
            return up, down
    where = f" along {axis}" if axis else ""
    raise SamplingError(
        f"cannot resample{where} from pitch {pitch_from:.6g} m to {pitch_to:.6g} m: the ratio "
        f"{ratio:.6g} is not an integer either way; choose pitches with an integer ratio "
        "(e.g. 2 um -> 1 um -> 250 nm)"
    )


def resample(
    values: ArrayT,
    source: Grid,
    target: Grid,
    mode: Literal["nearest", "area"] = "area",
) -> ArrayT:
    """Resample the last two dimensions of ``values`` from ``source`` to ``target``.

    Upsampling by an integer ratio ``r`` repeats each value over the ``r x r`` fine pixels it covers
    (``nearest`` and ``area`` agree there: a fine pixel lies inside one coarse pixel). Downsampling by
    ``r`` takes the mean over each ``r x r`` block (``area``, conserves the integral) or the sample at
    offset ``r // 2`` inside each block (``nearest``). The axes are treated independently.

    Parameters
    ----------
    values : numpy.ndarray or torch.Tensor
        Array of shape ``(..., ny, nx)`` sampled on ``source``; any unit (kept).
    source, target : Grid
        Grids of ``values`` and of the result; they must share their footprint (corner and extent).
    mode : {"area", "nearest"}
        Downsampling rule; see above.

    Returns
    -------
    numpy.ndarray or torch.Tensor
        Array of shape ``(..., *target.shape)``, same type as ``values``. Differentiable for tensors.

    Raises
    ------
    SamplingError
        If a pitch ratio is not an integer.
    InputError
        If the grids do not share their footprint, or ``values`` does not match ``source``.
    """
    if mode not in ("nearest", "area"):
        raise InputError(f"resample mode must be 'nearest' or 'area', got {mode!r}")
    source.require_shape(values.shape, "values")
    expected = source.resampled(target.pitch)
    if expected.shape != target.shape or not np.allclose(
        expected.origin, target.origin, rtol=0, atol=1e-6 * min(target.pitch)
    ):
        raise InputError(
            f"target grid {target.shape} px at {target.pitch} m, origin {target.origin} m does not "
            f"cover the source footprint (expected {expected.shape} px, origin {expected.origin} m); "
            "use source.resampled(pitch)"
        )
    out = values
    for axis in (-2, -1):
        up, down = integer_ratio(source.pitch[axis], target.pitch[axis], axis="yx"[axis])
        if up > 1:
            out = _repeat(out, up, axis)
        elif down > 1:
            out = _block_reduce(out, down, axis, mode)
    return out


def _repeat(values: ArrayT, factor: int, axis: int) -> ArrayT:
    if isinstance(values, torch.Tensor):
        return values.repeat_interleave(factor, dim=axis)
    return np.repeat(values, factor, axis=axis)


def _block_reduce(values: ArrayT, factor: int, axis: int, mode: str) -> ArrayT:
    n = values.shape[axis]
    shape = (*values.shape[:axis], n // factor, factor) if axis == -1 else (
        *values.shape[:-2], n // factor, factor, values.shape[-1]
    )
    blocks = values.reshape(shape)
    block_axis = -1 if axis == -1 else -2
    if mode == "area":
        return blocks.mean(block_axis) if isinstance(values, torch.Tensor) else blocks.mean(axis=block_axis)
    index = factor // 2
    return blocks[..., index] if axis == -1 else blocks[..., index, :]
