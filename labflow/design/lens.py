"""A diffractive (Fresnel) lens: the paraxial lens phase wrapped to one wave, as a relief height."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from labflow.optics.grid import Grid
from labflow.optics.materials import Material
from labflow.optics.sampling import check_phase_gradient
from labflow.optics.thin_element import height_from_phase, lens_phase, wrap_phase


@dataclass(frozen=True)
class FresnelLens:
    """A Fresnel lens design: its ``grid`` (footprint centred on the axis), ``height`` (m, float64, 0
    outside the aperture) and wrapped ``phase`` (rad in ``[0, 2π)``, 0 outside) at the design wavelength."""

    grid: Grid
    height: torch.Tensor
    phase: torch.Tensor


def fresnel_lens(pitch: float, diameter: float, wavelength: float, focal_length: float, material: Material,
                 window: float = 0.0) -> FresnelLens:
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

    Raises
    ------
    SamplingError
        If the outer zones are narrower than the pitch can sample (``check_phase_gradient``).
    """
    n = math.ceil(max(window, diameter) / pitch * (1 - 1e-9))  # 200 µm / 1 µm is 200.00000000000003
    grid = Grid((n, n), (pitch, pitch), origin=((1 - n) * pitch / 2,) * 2)  # centred footprint
    phase = lens_phase(grid, wavelength, focal_length)
    check_phase_gradient(phase, grid)
    r2 = torch.as_tensor(grid.y[:, None] ** 2 + grid.x[None, :] ** 2)
    wrapped = torch.where(r2 <= (diameter / 2) ** 2, wrap_phase(phase), torch.zeros_like(phase))
    return FresnelLens(grid, height_from_phase(wrapped, wavelength, material), wrapped)
