"""A diffractive (Fresnel) lens: the paraxial lens phase wrapped to one wave, as a relief height.

The lens is an analytic function of position, so any window of it is computed from that window's
own sample coordinates (:meth:`FresnelLensSpec.window`): :func:`fresnel_lens` makes the whole grid
that way, and :meth:`FresnelLensSpec.tiles` makes a lens larger than memory tile by tile, the same
numbers as the whole grid's. Memory per tile is about seven float64 planes of the tile.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import torch

from labflow.errors import InputError
from labflow.optics.grid import Grid
from labflow.optics.materials import Material
from labflow.optics.sampling import check_phase_gradient
from labflow.optics.thin_element import height_from_phase, lens_phase, wrap_phase
from labflow.optics.tiling import iter_tiles

MAX_SAMPLES = 2**63 - 1  # numpy, torch and HDF5 index an array's samples with 64-bit integers


def lens_side(pitch: float, diameter: float, window: float = 0.0) -> int:
    """Samples per side of a lens's square design window: ``max(window, diameter)`` over ``pitch`` (m)."""
    return math.ceil(max(window, diameter) / pitch * (1 - 1e-9))  # 200 µm / 1 µm is 200.00000000000003


TILE_PLANES = 7
"""float64 planes of one tile that :meth:`FresnelLensSpec.window_of` holds at its peak: the unwrapped
phase, the squared radius, the wrapped phase, the zeros outside the aperture, the masked phase and the
height, and one temporary."""


def tile_memory_bytes(pitch: float, diameter: float, window: float, tile: int) -> int:
    """Peak memory of :meth:`FresnelLensSpec.tiles` in tiles of ``tile`` samples, bytes: ``TILE_PLANES``
    float64 planes of one tile, whose side is ``tile`` or the lens's :func:`lens_side` if smaller.

    Parameters
    ----------
    pitch, diameter, window : float
        Those of :class:`FresnelLensSpec`, metres.
    tile : int
        Tile side, samples.
    """
    side = min(tile, lens_side(pitch, diameter, window))
    return TILE_PLANES * 8 * side * side


@dataclass(frozen=True)
class FresnelLens:
    """A Fresnel lens design: its ``grid`` (footprint centred on the axis), ``height`` (m, float64, 0
    outside the aperture) and wrapped ``phase`` (rad in ``[0, 2π)``, 0 outside) at the design wavelength."""

    grid: Grid
    height: torch.Tensor
    phase: torch.Tensor


@dataclass(frozen=True)
class FresnelLensSpec:
    """The wrapped paraxial lens ``−π r² / (λ f)`` inside a circular aperture, as a relief height.

    Parameters
    ----------
    pitch : float
        Design pixel pitch, metres.
    diameter : float
        Aperture diameter, metres; the relief is 0 outside it.
    wavelength : float
        Design vacuum wavelength, metres.
    focal_length : float
        Focal length at the design wavelength, metres (> 0 focuses).
    material : Cauchy or Sellmeier
        Relief material; one wave of phase is ``λ / (n(λ) − 1)`` of height.
    window : float
        Side of the square design window, metres; 0 (or less than ``diameter``): the diameter.
    """

    pitch: float
    diameter: float
    wavelength: float
    focal_length: float
    material: Material
    window: float = 0.0

    @property
    def side(self) -> int:
        """Samples per side of the square design window (:func:`lens_side`)."""
        return lens_side(self.pitch, self.diameter, self.window)

    @property
    def grid(self) -> Grid:
        """The design grid: ``side`` x ``side`` samples centred on the optical axis.

        Raises
        ------
        InputError
            For more samples than 64-bit indexing addresses.
        """
        n = self.side
        if n * n > MAX_SAMPLES:
            size = max(self.window, self.diameter)
            raise InputError(f"a Fresnel lens window of {n} x {n} samples ({size:g} m at {self.pitch:g} m) "
                             f"has more samples than 64-bit indexing addresses; choose a coarser pitch or "
                             f"a smaller window")
        return Grid((n, n), (self.pitch, self.pitch), origin=((1 - n) * self.pitch / 2,) * 2)

    def check_sampling(self) -> float:
        """Refuse outer zones narrower than the pitch can sample; returns the largest phase step, rad.

        The unwrapped phase ``−π (y² + x²) / (λ f)`` changes between neighbours along x by
        ``π d |x_j + x_{j+1}| / (λ f)``, whatever y: largest at the window's edge. So the check of
        :func:`~labflow.optics.sampling.check_phase_gradient` on the whole grid is that on its
        first and last two rows and columns, which is what this checks (in bounded memory).

        Raises
        ------
        SamplingError
            If a neighbour step exceeds π.
        """
        grid = self.grid
        n, k = grid.shape[0], min(grid.shape[0], 2)
        corner = Grid((k, k), grid.pitch)
        phases = (lens_phase(grid, self.wavelength, self.focal_length, (end, end))
                  for end in (slice(0, k), slice(n - k, n)))
        return max(check_phase_gradient(phase, corner) for phase in phases)

    def window_of(self, rows: slice, cols: slice) -> tuple[torch.Tensor, torch.Tensor]:
        """Height (m) and wrapped phase (rad) of the samples ``[rows, cols]`` of :attr:`grid` (float64).

        Every sample is computed from its own coordinates, so a window holds exactly the numbers of
        the whole grid there.
        """
        grid = self.grid
        phase = lens_phase(grid, self.wavelength, self.focal_length, (rows, cols))
        y, x = grid.axes(rows, cols)
        r2 = torch.as_tensor(y[:, None] ** 2 + x[None, :] ** 2)
        wrapped = torch.where(r2 <= (self.diameter / 2) ** 2, wrap_phase(phase), torch.zeros_like(phase))
        return height_from_phase(wrapped, self.wavelength, self.material), wrapped

    def tiles(self, tile: int) -> Iterator[tuple[tuple[slice, slice], torch.Tensor, torch.Tensor]]:
        """``(window, height, phase)`` over :attr:`grid` in row-major tiles of at most ``tile`` x ``tile``
        samples (:func:`~labflow.optics.tiling.iter_tiles`); memory is one tile's, whatever the grid."""
        for t in iter_tiles(self.grid.shape, tile):
            yield (t.core, *self.window_of(*t.core))


def fresnel_lens(pitch: float, diameter: float, wavelength: float, focal_length: float, material: Material,
                 window: float = 0.0) -> FresnelLens:
    """The whole :class:`FresnelLensSpec` lens in memory (about six float64 planes of the grid).

    Parameters are those of :class:`FresnelLensSpec` (metres).

    Raises
    ------
    SamplingError
        If the outer zones are narrower than the pitch can sample (``check_phase_gradient``).
    """
    spec = FresnelLensSpec(pitch, diameter, wavelength, focal_length, material, window)
    spec.check_sampling()
    n = spec.side
    height, phase = spec.window_of(slice(0, n), slice(0, n))
    return FresnelLens(spec.grid, height, phase)
