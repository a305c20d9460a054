"""Sampling checks for propagation: say, with numbers, when a simulation would alias or truncate.

Hard failures (the result would be wrong everywhere: an aliased transfer function, a target outside
the computed window) raise :class:`labflow.errors.SamplingError`; losses that leave a correct but
band-limited result warn with :class:`SamplingWarning`. Every function takes the physical quantities in
metres and radians and names them in its message.
"""

from __future__ import annotations

import math
import warnings
from typing import Literal

import numpy as np
import torch

from labflow.errors import LabflowWarning, SamplingError
from labflow.optics.grid import Grid

OnViolation = Literal["raise", "warn", "ignore"]


class SamplingWarning(LabflowWarning):
    """A simulation whose sampling loses part of the angular band or of the window, but does not alias."""


def padded_shape(grid: Grid, padding: float) -> tuple[int, int]:
    """FFT size ``ceil(padding * n)`` per axis used by the transfer-function propagators.

    Parameters
    ----------
    grid : Grid
        Input grid.
    padding : float
        Zero-padding factor per axis, >= 1 (2 gives a linear convolution over the input window).
    """
    if not padding >= 1:
        raise SamplingError(f"padding factor {padding} is below 1; use 2 for a linear convolution")
    ny, nx = (int(math.ceil(padding * n - 1e-9)) for n in grid.shape)
    return ny, nx


def fresnel_critical_distance(grid: Grid, wavelength: float, padding: float = 2.0) -> float:
    """Largest distance at which the Fresnel transfer function is sampled without aliasing, metres.

    The chirp ``exp(-i pi lambda z f^2)`` sampled at ``df = 1/(P dx)`` up to ``f = 1/(2 dx)`` stays
    below the Nyquist rate while ``z <= P dx^2 / lambda`` (P = padded size); the smaller axis wins.

    Parameters
    ----------
    grid : Grid
        Input grid (pitch in metres).
    wavelength : float
        Vacuum wavelength, metres.
    padding : float
        Zero-padding factor per axis.
    """
    shape = padded_shape(grid, padding)
    return min(p * d * d / wavelength for p, d in zip(shape, grid.pitch))


def asm_band_limit(grid: Grid, wavelength: float, distance: float,
                   padding: float = 2.0) -> tuple[float, float]:
    """Band limit ``(fy, fx)`` of the band-limited angular spectrum (Matsushima & Shimobaba 2009), cycles/m.

    ``f_limit = 1 / (lambda sqrt((2 df z)^2 + 1))`` with ``df = 1 / (P d)`` the frequency step of the
    padded FFT: beyond it the transfer function is undersampled, so it is set to zero.

    Parameters
    ----------
    grid : Grid
        Input grid (pitch in metres).
    wavelength : float
        Vacuum wavelength, metres.
    distance : float
        Propagation distance, metres (the sign is ignored).
    padding : float
        Zero-padding factor per axis.
    """
    shape = padded_shape(grid, padding)
    fy, fx = (1 / (wavelength * math.sqrt((2 * abs(distance) / (p * d)) ** 2 + 1))
              for p, d in zip(shape, grid.pitch))
    return fy, fx


def asm_critical_distance(grid: Grid, wavelength: float, padding: float = 2.0) -> float:
    """Distance beyond which the BL-ASM band limit cuts into the grid band ``1/(2 d)``, metres.

    Solves ``f_limit(z) = 1/(2 d)``: ``z_c = (P d / 2) sqrt((2 d / lambda)^2 - 1)``; infinite when the
    pitch is at most ``lambda / 2`` (the grid band already reaches the evanescent cutoff).
    """
    shape = padded_shape(grid, padding)
    distances = [p * d / 2 * math.sqrt((2 * d / wavelength) ** 2 - 1) if 2 * d > wavelength else math.inf
                 for p, d in zip(shape, grid.pitch)]
    return min(distances)


def check_transfer_sampling(
    grid: Grid,
    wavelength: torch.Tensor | float,
    distance: torch.Tensor | float,
    method: Literal["asm", "fresnel"],
    padding: float = 2.0,
    *,
    on_violation: OnViolation | None = None,
) -> None:
    """Check a transfer-function propagation for every (wavelength, distance) pair.

    For ``"fresnel"`` a distance beyond :func:`fresnel_critical_distance` aliases the transfer function
    and raises by default. For ``"asm"`` a distance beyond :func:`asm_critical_distance` keeps a correct
    result but drops the outer part of the grid band, and warns by default.

    Parameters
    ----------
    grid : Grid
        Input grid.
    wavelength, distance : torch.Tensor or float
        Vacuum wavelengths and propagation distances, metres (broadcast together).
    method : {"asm", "fresnel"}
        Propagator being checked.
    padding : float
        Zero-padding factor per axis.
    on_violation : {"raise", "warn", "ignore"}, optional
        Override the default reaction.
    """
    lam, z = (np.asarray(torch.as_tensor(v).detach().cpu(), dtype=np.float64) for v in (wavelength, distance))
    lam, z = np.broadcast_arrays(lam, z)
    for lam_i, z_i in {(float(a), abs(float(b))) for a, b in zip(lam.ravel(), z.ravel())}:
        if method == "fresnel":
            z_c = fresnel_critical_distance(grid, lam_i, padding)
            if z_i > z_c:
                _react(on_violation or "raise",
                       f"Fresnel transfer function aliases at z = {z_i:.6g} m for lambda = {lam_i:.6g} m: "
                       f"beyond z_c = P dx^2/lambda = {z_c:.6g} m (pitch {grid.pitch} m, padded "
                       f"{padded_shape(grid, padding)} px); use the single-FFT Fresnel or more padding")
        else:
            z_c = asm_critical_distance(grid, lam_i, padding)
            if z_i > z_c:
                f_y, f_x = asm_band_limit(grid, lam_i, z_i, padding)
                kept = min(f_y * 2 * grid.pitch[0], f_x * 2 * grid.pitch[1])
                _react(on_violation or "warn",
                       f"band-limited ASM keeps {kept:.1%} of the grid band at z = {z_i:.6g} m, "
                       f"lambda = {lam_i:.6g} m (critical distance {z_c:.6g} m, pitch {grid.pitch} m, padded "
                       f"{padded_shape(grid, padding)} px); pad more or use a Fresnel/Fraunhofer propagator")


def check_band_limit_loss(
    power: torch.Tensor,
    grid: Grid,
    wavelength: torch.Tensor | float,
    distance: torch.Tensor | float,
    padding: float = 2.0,
    tolerance: float = 1e-4,
    *,
    on_violation: OnViolation = "warn",
) -> None:
    """Check how much of a field's angular-spectrum energy the BL-ASM band limit removes.

    Only distances beyond :func:`asm_critical_distance` can remove anything inside the grid band, so
    the others cost nothing.

    Parameters
    ----------
    power : torch.Tensor
        ``|FFT(field)|^2`` on the padded grid in FFT order, shape ``padded_shape(grid, padding)``
        (sum over any batch first); any unit.
    grid : Grid
        Input grid (pitch in metres).
    wavelength, distance : torch.Tensor or float
        Vacuum wavelengths and distances, metres (broadcast together).
    padding : float
        Zero-padding factor per axis.
    tolerance : float
        Largest acceptable removed fraction of the spectral energy.
    on_violation : {"warn", "raise", "ignore"}
        Reaction to a violation.
    """
    shape = padded_shape(grid, padding)
    lam, z = (np.asarray(torch.as_tensor(v).detach().cpu(), dtype=np.float64) for v in (wavelength, distance))
    lam, z = np.broadcast_arrays(lam, z)
    distinct = {(float(a), abs(float(b))) for a, b in zip(lam.ravel(), z.ravel())}
    pairs = [(a, b) for a, b in distinct if b > asm_critical_distance(grid, a, padding)]
    if not pairs:
        return
    power = power.detach().to(torch.float64)
    total = float(power.sum())
    fy = torch.fft.fftfreq(shape[0], grid.pitch[0], dtype=torch.float64, device=power.device).abs()
    fx = torch.fft.fftfreq(shape[1], grid.pitch[1], dtype=torch.float64, device=power.device).abs()
    for lam_i, z_i in sorted(pairs):
        limit_y, limit_x = asm_band_limit(grid, lam_i, z_i, padding)
        kept = float((fy < limit_y).to(power.dtype) @ power @ (fx < limit_x).to(power.dtype))
        lost = 1 - kept / total if total > 0 else 0.0
        if lost > tolerance:
            _react(on_violation,
                   f"band-limited ASM drops {lost:.3%} of the field's spectral energy at z = {z_i:.6g} m, "
                   f"lambda = {lam_i:.6g} m (band limit {limit_x:.6g} cycles/m along x, critical distance "
                   f"{asm_critical_distance(grid, lam_i, padding):.6g} m, padded {shape} px); "
                   "pad more or use a Fresnel/Fraunhofer propagator")


def check_padding(
    grid: Grid, wavelength: float, distance: float, padding: float = 2.0, *,
    on_violation: OnViolation = "warn",
) -> None:
    """Check that light at the grid's steepest angle stays inside the padded window.

    The steepest angle the grid represents has ``sin(theta) = min(lambda / (2 d), 1)``; after a distance
    ``z`` it has moved ``z tan(theta)`` sideways, which must not exceed the pad margin ``(P - n) d``
    (else it wraps around in a transfer-function propagator, or is dropped by the band limit).

    Parameters
    ----------
    grid : Grid
        Input grid.
    wavelength : float
        Shortest vacuum wavelength, metres.
    distance : float
        Propagation distance, metres.
    padding : float
        Zero-padding factor per axis.
    on_violation : {"warn", "raise", "ignore"}
        Reaction to a violation.
    """
    for axis, (n, p, d) in enumerate(zip(grid.shape, padded_shape(grid, padding), grid.pitch)):
        sin_theta = min(wavelength / (2 * d), 1.0)
        spread = abs(distance) * sin_theta / math.sqrt(max(1 - sin_theta**2, 1e-12))
        margin = (p - n) * d
        if spread > margin:
            needed = 1 + spread / (n * d)
            _react(on_violation,
                   f"light at the grid's steepest angle ({math.degrees(math.asin(sin_theta)):.3g} deg) moves "
                   f"{spread:.6g} m along {'yx'[axis]} over z = {distance:.6g} m, beyond the pad margin "
                   f"{margin:.6g} m (padding {padding}); use padding >= {needed:.3g} or a coarser angle")


def check_phase_gradient(
    phase: torch.Tensor | np.ndarray, grid: Grid, *, on_violation: OnViolation = "raise"
) -> float:
    """Check ``|d phi| <= pi`` between neighbouring pixels of an unwrapped DOE phase.

    Pass the *unwrapped* design phase at the shortest wavelength (the largest gradient); a steeper
    phase cannot be represented on the grid and aliases into wrong diffraction orders.

    Parameters
    ----------
    phase : torch.Tensor or numpy.ndarray
        Unwrapped phase, radians, shape ``(..., ny, nx)``.
    grid : Grid
        Grid of the phase (pitch in metres).
    on_violation : {"raise", "warn", "ignore"}
        Reaction to a violation.

    Returns
    -------
    float
        The largest neighbour phase step, radians.
    """
    phi = np.asarray(torch.as_tensor(phase).detach().cpu(), dtype=np.float64)
    grid.require_shape(phi.shape, "phase")
    worst, where = 0.0, ("x", 0.0)
    for axis, name, d in ((-2, "y", grid.pitch[0]), (-1, "x", grid.pitch[1])):
        if phi.shape[axis] > 1:
            step = float(np.abs(np.diff(phi, axis=axis)).max())
            if step > worst:
                worst, where = step, (name, d)
    if worst > math.pi:
        name, d = where
        _react(on_violation,
               f"DOE phase changes by {worst:.4g} rad between neighbouring pixels along {name} "
               f"(limit pi at pitch {d:.6g} m); sample at <= {d * math.pi / worst:.6g} m or lower the NA")
    return worst


def check_output_window(
    output_grid: Grid,
    target_center: tuple[float, float],
    target_size: tuple[float, float],
    *,
    on_violation: OnViolation = "raise",
) -> None:
    """Check that a target region (e.g. a sensor ROI or a hologram image) lies inside the output window.

    Parameters
    ----------
    output_grid : Grid
        Grid of the propagated field, metres.
    target_center : tuple of float
        Centre ``(y, x)`` of the target, metres.
    target_size : tuple of float
        Size ``(height, width)`` of the target, metres.
    on_violation : {"raise", "warn", "ignore"}
        Reaction to a violation.
    """
    lo = output_grid.corner
    hi = tuple(o + e for o, e in zip(lo, output_grid.extent))
    for axis in range(2):
        t_lo = target_center[axis] - target_size[axis] / 2
        t_hi = target_center[axis] + target_size[axis] / 2
        if t_lo < lo[axis] - 1e-12 or t_hi > hi[axis] + 1e-12:
            _react(on_violation,
                   f"target spans {t_lo:.6g} to {t_hi:.6g} m along {'yx'[axis]} but the output window spans "
                   f"{lo[axis]:.6g} to {hi[axis]:.6g} m; enlarge or move the output grid")


def single_fft_window(grid: Grid, wavelength: float, distance: float) -> tuple[float, float]:
    """Alias period ``(lambda z / dy, lambda z / dx)`` of a single-FFT Fresnel or Fraunhofer output, metres.

    The input is sampled at pitch ``d``, so its discrete Fourier sum repeats every ``lambda z / d`` in
    the output plane: only samples with ``|u| <= lambda z / (2 d)`` show the field, the rest its ghosts.
    """
    return abs(wavelength * distance) / grid.pitch[0], abs(wavelength * distance) / grid.pitch[1]


def check_single_fft_sampling(
    grid: Grid,
    wavelength: torch.Tensor | float,
    distance: torch.Tensor | float,
    output_grid: Grid,
    support: tuple[float, float] | None = None,
    *,
    on_violation: OnViolation = "raise",
) -> None:
    """Check a single-FFT (or matrix-DFT) Fresnel, Fraunhofer or focal-plane step for aliasing.

    Two conditions, for every (wavelength, distance) pair:

    * every output sample lies inside the alias window ``|u| <= lambda z / (2 d)`` per axis
      (:func:`single_fft_window`, checked with :func:`check_output_window`); beyond it the output shows
      full-amplitude ghosts of the field;
    * with ``support`` (the Fresnel input chirp ``exp(i pi x^2 / (lambda z))``), the chirp's local
      frequency ``|x| / (lambda z)`` stays below the Nyquist rate ``1 / (2 d)`` wherever the field is
      non-zero: ``z >= 2 d |x|max / lambda``.

    Parameters
    ----------
    grid : Grid
        Input grid, metres.
    wavelength, distance : torch.Tensor or float
        Vacuum wavelengths and distances, metres (broadcast together).
    output_grid : Grid
        Output sampling, metres.
    support : tuple of float, optional
        Largest ``(|y|, |x|)`` of the input field's non-zero samples, metres; ``None`` for Fraunhofer and
        the focal plane, which have no input chirp.
    on_violation : {"raise", "warn", "ignore"}
        Reaction to a violation.
    """
    lam, z = (np.asarray(torch.as_tensor(v).detach().cpu(), dtype=np.float64) for v in (wavelength, distance))
    lam, z = np.broadcast_arrays(lam, z)
    first = (output_grid.y[0], output_grid.x[0])
    last = (output_grid.y[-1], output_grid.x[-1])
    centre = tuple((a + b) / 2 for a, b in zip(first, last))
    size = tuple(b - a for a, b in zip(first, last))
    for lam_i, z_i in sorted({(float(a), abs(float(b))) for a, b in zip(lam.ravel(), z.ravel())}):
        period = single_fft_window(grid, lam_i, z_i)
        window = Grid((1, 1), period)  # one pixel of the alias period, centred on the axis
        try:
            check_output_window(window, centre, size)
            inside = True
        except SamplingError:
            inside = False
        if not inside:
            axis = max(range(2), key=lambda a: max(abs(first[a]), abs(last[a])) / period[a])
            _react(on_violation,
                   f"single-FFT output aliases at lambda = {lam_i:.6g} m, z = {z_i:.6g} m: the input "
                   f"pitch {grid.pitch[axis]:.6g} m repeats the field every lambda z / d = "
                   f"{period[axis]:.6g} m along {'yx'[axis]}, but the output grid has samples from "
                   f"{first[axis]:.6g} to {last[axis]:.6g} m, beyond +-{period[axis] / 2:.6g} m, where it "
                   f"shows ghosts; narrow the output grid or sample the input finer")
        if support is None:
            continue
        for axis in range(2):
            z_min = 2 * grid.pitch[axis] * support[axis] / lam_i
            if z_i < z_min * (1 - 1e-9):
                _react(on_violation,
                       f"single-FFT Fresnel input chirp aliases at z = {z_i:.6g} m, lambda = {lam_i:.6g} m: "
                       f"the field reaches |{'yx'[axis]}| = {support[axis]:.6g} m, where "
                       f"exp(i pi x^2 / (lambda z)) changes by more than pi per {grid.pitch[axis]:.6g} m "
                       f"pixel (allowed up to lambda z / (2 d) = {lam_i * z_i / (2 * grid.pitch[axis]):.6g} "
                       f"m); use z >= {z_min:.6g} m, a finer pitch, or the transfer-function Fresnel / "
                       f"angular spectrum at this distance")
                break


def _react(on_violation: OnViolation, message: str) -> None:
    if on_violation not in ("raise", "warn", "ignore"):
        raise ValueError(f"on_violation must be 'raise', 'warn' or 'ignore', got {on_violation!r}")
    if on_violation == "raise":
        raise SamplingError(message)
    if on_violation == "warn":
        warnings.warn(message, SamplingWarning, stacklevel=3)
