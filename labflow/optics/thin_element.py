"""Thin-element optics: height -> phase -> complex transmission, and the NIL height polarity.

A surface relief of height ``h`` in a material of index ``n(lambda)`` surrounded by a medium of index
``n_ambient`` delays a normally incident plane wave by

    phi(lambda) = 2 pi (n(lambda) - n_ambient) h / lambda        (radians; n_ambient = 1 in air)

relative to the same wave passing through ambient medium only. Phases are computed in float64:
``2 pi (n-1) h / lambda`` reaches hundreds of radians for a 30 um relief and float32 would lose
~1e-4 rad per radian of argument.

Wavelength batches lead: a ``(W,)`` wavelength tensor and an ``(ny, nx)`` height give ``(W, ny, nx)``.
"""

from __future__ import annotations

import math
from enum import Enum

import torch

from labflow.errors import InputError
from labflow.optics.grid import Grid
from labflow.optics.materials import Material

TWO_PI = 2 * math.pi


class Polarity(str, Enum):
    """Which surface a depth map describes.

    ``MASTER``: the grayscale-written resist master, whose layout is the *depth removed* ``d`` from the
    resist surface; its relief height measured from its deepest point is ``max_depth - d``.
    ``REPLICA``: the single-step NIL replica moulded from that master: a pit of depth ``d`` in the
    master fills with polymer and becomes a bump of height ``d`` on the replica.
    """

    MASTER = "master"
    REPLICA = "replica"


def relief_height(depth: torch.Tensor, polarity: Polarity | str,
                  max_depth: float | None = None) -> torch.Tensor:
    """Relief height of the master or of its NIL replica from the master's written depth.

    Parameters
    ----------
    depth : torch.Tensor
        Depth removed from the resist surface of the master, metres (>= 0).
    polarity : Polarity or {"master", "replica"}
        Which surface to return.
    max_depth : float, optional
        Reference depth for the master's height, metres (e.g. the resist thickness); default
        ``depth.max()``. Ignored for the replica.

    Returns
    -------
    torch.Tensor
        Height above the lowest point of the chosen surface's reference plane, metres:
        ``max_depth - depth`` for the master, ``depth`` for the replica.
    """
    polarity = Polarity(polarity)
    if polarity is Polarity.REPLICA:
        return depth
    reference = depth.max() if max_depth is None else max_depth
    if max_depth is not None and bool((depth > max_depth).any()):
        raise InputError(f"depth reaches {float(depth.max()):.6g} m, beyond max_depth {max_depth:.6g} m")
    return reference - depth


def master_depth(height: torch.Tensor, polarity: Polarity | str,
                 max_depth: float | None = None) -> torch.Tensor:
    """Depth to write into the master so that the chosen surface has relief ``height``.

    The inverse of :func:`relief_height`.

    Parameters
    ----------
    height : torch.Tensor
        Wanted relief height of the master or the replica, metres (>= 0).
    polarity : Polarity or {"master", "replica"}
        Which surface ``height`` describes.
    max_depth : float, optional
        Master reference depth, metres; default ``height.max()``. Ignored for the replica.

    Returns
    -------
    torch.Tensor
        Depth removed from the resist surface, metres.
    """
    return relief_height(height, polarity, max_depth)


def phase_from_height(
    height: torch.Tensor, wavelength: torch.Tensor | float, material: Material, n_ambient: float = 1.0
) -> torch.Tensor:
    """Unwrapped phase delay ``2 pi (n(lambda) - n_ambient) h / lambda`` (float64).

    Parameters
    ----------
    height : torch.Tensor
        Relief height, metres, shape ``(..., ny, nx)``.
    wavelength : torch.Tensor or float
        Vacuum wavelengths, metres, scalar or shape ``(W,)``.
    material : Cauchy or Sellmeier
        Dispersion of the relief material.
    n_ambient : float
        Index of the surrounding (immersion) medium; 1.0 for air.

    Returns
    -------
    torch.Tensor
        Phase, radians, float64, shape ``height.shape`` or ``(W, *height.shape)``.
    """
    lam = _wavelengths(wavelength, height.device)
    scale = TWO_PI * (material.n(lam) - n_ambient) / lam
    return scale.reshape(lam.shape + (1,) * height.ndim) * height.to(torch.float64)


def height_from_phase(
    phase: torch.Tensor, wavelength: float, material: Material, n_ambient: float = 1.0
) -> torch.Tensor:
    """Relief height that gives ``phase`` at one design wavelength (inverse of :func:`phase_from_height`).

    Parameters
    ----------
    phase : torch.Tensor
        Phase delay, radians (wrap it first with :func:`wrap_phase` for a 2 pi-height DOE).
    wavelength : float
        Design vacuum wavelength, metres.
    material : Cauchy or Sellmeier
        Dispersion of the relief material.
    n_ambient : float
        Index of the surrounding medium.

    Returns
    -------
    torch.Tensor
        Height, metres, float64.
    """
    contrast = float(material.n(float(wavelength))) - n_ambient
    if contrast == 0:
        raise InputError(f"{material.name} has the ambient index {n_ambient} at {wavelength:.6g} m; "
                         "no height gives a phase")
    return phase.to(torch.float64) * float(wavelength) / (TWO_PI * contrast)


def wave_height(wavelength: float, material: Material, n_ambient: float = 1.0) -> float:
    """Relief height whose phase delay is one wave (2π) at ``wavelength``: ``λ / (n(λ) − n_ambient)``, metres.

    The full height range of a wrapped (kinoform) DOE designed for that wavelength.
    """
    one_wave = torch.tensor(TWO_PI, dtype=torch.float64)
    return float(height_from_phase(one_wave, wavelength, material, n_ambient))


def wrap_phase(phase: torch.Tensor) -> torch.Tensor:
    """Phase wrapped into ``[0, 2 pi)`` radians (differentiable almost everywhere)."""
    return torch.remainder(phase, TWO_PI)


def transmission(
    height: torch.Tensor,
    wavelength: torch.Tensor | float,
    material: Material,
    n_ambient: float = 1.0,
    dtype: torch.dtype = torch.complex64,
) -> torch.Tensor:
    """Complex transmission ``exp(i phi)`` of a thin relief.

    The phase is formed and wrapped in float64 before the cast, so a complex64 result is accurate to
    float32 rounding of a number in ``[0, 2 pi)`` whatever the relief height.

    Parameters
    ----------
    height : torch.Tensor
        Relief height, metres, shape ``(..., ny, nx)``.
    wavelength : torch.Tensor or float
        Vacuum wavelengths, metres, scalar or ``(W,)``.
    material : Cauchy or Sellmeier
        Dispersion of the relief material.
    n_ambient : float
        Index of the surrounding medium.
    dtype : torch.dtype
        ``torch.complex64`` (default) or ``torch.complex128``.

    Returns
    -------
    torch.Tensor
        Unit-modulus transmission, shape as :func:`phase_from_height`.
    """
    return unit_phasor(phase_from_height(height, wavelength, material, n_ambient), dtype)


def lens_phase(grid: Grid, wavelength: torch.Tensor | float, focal_length: float,
               window: tuple[slice, slice] | None = None) -> torch.Tensor:
    """Paraxial phase ``-pi r^2 / (lambda f)`` of an ideal thin lens on ``grid`` (float64, radians).

    With labflow's ``exp(+i k z)`` propagation convention a positive ``focal_length`` (metres) focuses.
    Returns shape ``grid.shape`` or ``(W, *grid.shape)`` for ``(W,)`` wavelengths (metres); with a
    ``window`` of ``(rows, cols)`` slices, the phase of those samples only (the same numbers as
    the whole grid's there: :meth:`Grid.axes`).
    """
    lam = _wavelengths(wavelength, torch.device("cpu"))
    ys, xs = (grid.y, grid.x) if window is None else grid.axes(*window)
    y = torch.as_tensor(ys, dtype=torch.float64)[:, None]
    x = torch.as_tensor(xs, dtype=torch.float64)[None, :]
    r2 = y**2 + x**2
    return -math.pi * r2 / (lam.reshape(lam.shape + (1, 1)) * focal_length)


def unit_phasor(phase: torch.Tensor, dtype: torch.dtype = torch.complex64) -> torch.Tensor:
    """``exp(i phase)`` computed from the float64 phase wrapped into ``[0, 2 pi)``, cast to ``dtype``."""
    real = torch.float32 if dtype == torch.complex64 else torch.float64
    wrapped = torch.remainder(phase.to(torch.float64), TWO_PI).to(real)
    return torch.polar(torch.ones_like(wrapped), wrapped)


def _wavelengths(wavelength: torch.Tensor | float, device: torch.device) -> torch.Tensor:
    lam = torch.as_tensor(wavelength, dtype=torch.float64, device=device)
    if lam.ndim > 1 or bool((lam <= 0).any()) or bool((lam > 1e-3).any()):
        raise InputError(
            "wavelength must be a scalar or 1-D, in metres between 0 and 1 mm; "
            f"got shape {tuple(lam.shape)}, "
            f"values {lam.min().item():.6g} to {lam.max().item():.6g}"
        )
    return lam
