"""Broadband imaging lens design (supplement B.3, C.2): one DOE lens whose fabricated surface images well
over C spectral channels.

    design heights (design pitch) → :class:`~labflow.design.forward.DesignForward`'s fabrication
    (writer levels, litho model, NIL polarity) → transmission through the material's n(λ) inside the
    aperture → BL-ASM to the focal plane at each wavelength → power per simulation pixel, as a fraction
    of the power through the aperture → channels (wavelengths weighted by a spectral response) →
    integrated over each sensor pixel → PSF stack ``(C, m, m)``, the B.3 loss against a target PSF.

Baselines: :func:`fresnel_heights`, the Fresnel DOE ``φ = π (x² + y²) / (λ0 f)`` of C.2 wrapped to one
2π height at λ0 (the supplement writes the phase with its sign convention; in labflow's ``exp(+ikz)``
convention a converging lens is ``−π r² / (λ f)``, the same lens), and the conventional design: the same
optimisation through the nearest-upsample model instead of the litho model. Lengths are metres.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from labflow.design.adam import Checkpoint, adam_heights
from labflow.design.forward import DesignForward, LithoStage, quantise
from labflow.design.losses import EPS, BroadbandLoss, broadband_loss
from labflow.errors import InputError, SamplingError
from labflow.optics.grid import Grid
from labflow.optics.materials import Material
from labflow.optics.propagation import angular_spectrum
from labflow.optics.sampling import check_phase_gradient
from labflow.optics.thin_element import Polarity, height_from_phase, lens_phase, transmission, wrap_phase

Aperture = Literal["circular", "square"]


@dataclass(frozen=True)
class Spectrum:
    """Spectral channels: C channels, each a weighted sum of W wavelengths.

    Parameters
    ----------
    wavelengths : tuple of float
        W vacuum wavelengths, metres.
    weights : tuple of tuple of float
        (C, W) response of channel c at wavelength w (e.g. a camera's R, G, B spectral responses),
        >= 0; each row is normalised to sum 1, so a channel's PSF is the response-weighted mean.
    names : tuple of str
        C channel names.
    """

    wavelengths: tuple[float, ...]
    weights: tuple[tuple[float, ...], ...]
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        lam, w = np.asarray(self.wavelengths, float), np.asarray(self.weights, float)
        if lam.ndim != 1 or not lam.size or not np.all(np.isfinite(lam) & (lam > 0)):
            raise InputError(f"wavelengths must be positive lengths in metres; got {self.wavelengths}")
        if w.shape != (len(self.names), lam.size):
            raise InputError(f"channel weights must be (channels, wavelengths) = ({len(self.names)}, "
                             f"{lam.size}); got shape {w.shape}")
        if not np.all(np.isfinite(w) & (w >= 0)) or not np.all(w.sum(axis=1) > 0):
            bad = [n for n, row in zip(self.names, w) if not row.sum() > 0 or not np.all(row >= 0)]
            raise InputError(f"channel weights must be finite and >= 0 with a positive sum; channels "
                             f"{bad or list(self.names)} are not")

    @classmethod
    def band(cls, wavelengths: Sequence[float]) -> Spectrum:
        """One channel per wavelength (metres), named by its wavelength in nm."""
        lam = tuple(float(x) for x in wavelengths)
        eye = tuple(tuple(float(i == j) for j in range(len(lam))) for i in range(len(lam)))
        return cls(lam, eye, tuple(f"{x * 1e9:.0f}nm" for x in lam))

    @classmethod
    def even(cls, lo: float, hi: float, count: int) -> Spectrum:
        """``count`` channels at wavelengths evenly spaced from ``lo`` to ``hi`` metres (e.g. 450–650 nm)."""
        if count < 1 or not 0 < lo <= hi or (count == 1 and lo != hi):
            raise InputError(f"a band needs count >= 1 and 0 < lo <= hi (lo = hi for one channel); got "
                             f"{count} channels over {lo}..{hi} m")
        return cls.band(np.linspace(lo, hi, count).tolist())

    def matrix(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """(C, W) weights, each row summing to 1."""
        w = torch.as_tensor(self.weights, dtype=dtype)
        return w / w.sum(dim=1, keepdim=True)


@dataclass(frozen=True)
class Lens:
    """The lens asked for: focal length and clear aperture (metres), circular or square."""

    focal_length: float
    aperture: float
    shape: Aperture = "circular"

    def __post_init__(self) -> None:
        if not (self.focal_length > 0 and self.aperture > 0) or self.shape not in ("circular", "square"):
            raise InputError(f"a lens needs focal length and aperture > 0 m and shape circular or square; "
                             f"got f = {self.focal_length} m, D = {self.aperture} m, {self.shape!r}")


def check_lens_sampling(lens: Lens, grid: Grid, wavelength: float) -> float:
    """Refuse a lens whose zones alias on ``grid`` (the design grid) at ``wavelength`` (the shortest).

    The unwrapped lens phase ``−π r² / (λ f)`` inside the aperture must change by at most π between
    neighbouring pixels (:func:`~labflow.optics.sampling.check_phase_gradient`); at the rim that
    needs ``D <= λ f / d``, i.e. ``f >= D d / λ``.

    Returns
    -------
    float
        The largest neighbour phase step, radians.

    Raises
    ------
    SamplingError
        Naming the largest aperture and the shortest focal length that would work at this pitch.
    """
    y = torch.as_tensor(grid.y, dtype=torch.float64)[:, None]
    x = torch.as_tensor(grid.x, dtype=torch.float64)[None, :]
    half = lens.aperture / 2
    r2 = ((y**2 + x**2).clamp(max=half**2) if lens.shape == "circular"
          else y.clamp(-half, half) ** 2 + x.clamp(-half, half) ** 2)
    d = max(grid.pitch)
    try:
        return check_phase_gradient(-math.pi * r2 / (wavelength * lens.focal_length), grid)
    except SamplingError as e:
        raise SamplingError(
            f"the zones of a lens of f = {lens.focal_length * 1e3:.4g} mm and D = "
            f"{lens.aperture * 1e3:.4g} mm alias at the {d * 1e6:.4g} µm design pitch at "
            f"{wavelength * 1e9:.4g} nm ({e}); at this pitch use "
            f"an aperture D <= {wavelength * lens.focal_length / d * 1e3:.4g} mm or a focal length "
            f"f >= {lens.aperture * d / wavelength * 1e3:.4g} mm") from None


def sensor_matrix(grid_coords: np.ndarray, pitch: float, sensor_pitch: float, pixels: int) -> torch.Tensor:
    """(m, n) fraction of each simulation pixel that falls in each sensor pixel, along one axis.

    Sensor pixel ``j`` spans ``(j − m // 2 ± 1/2) · sensor_pitch``, centred on the optical axis; a
    simulation pixel at ``x_i`` spans ``x_i ± pitch / 2``. The power of a simulation pixel is taken
    uniform over its area, so ``S_y P S_xᵀ`` integrates a power map ``P`` over the sensor pixels exactly
    for any ratio of the two pitches.
    """
    centre = (np.arange(pixels) - pixels // 2) * sensor_pitch
    lo = np.maximum(centre[:, None] - sensor_pitch / 2, grid_coords[None, :] - pitch / 2)
    hi = np.minimum(centre[:, None] + sensor_pitch / 2, grid_coords[None, :] + pitch / 2)
    return torch.as_tensor(np.clip(hi - lo, 0, None) / pitch)


class ImagingForward:
    """Design heights → per-channel PSF on the sensor's pixels, through fabrication and dispersion.

    Parameters
    ----------
    litho : LithoStage
        The litho model the heights are fabricated through (conventional: the design grid itself).
    design_pitch : float
        Writer pitch of the design, metres (an integer multiple of the litho model's input pitch).
    material : Material
        Dispersion of the optic's material (a wavelength outside its valid range warns).
    spectrum : Spectrum
        The channels and their wavelengths.
    lens : Lens
        Focal length (the propagation distance to the sensor) and aperture; the design is the
        smallest square of design pixels that holds the aperture.
    sensor_pitch : float
        Sensor pixel pitch, metres.
    sensor_px : int
        Side of the PSF window on the sensor, pixels (odd, so that one pixel sits on the axis).
    levels : torch.Tensor, optional
        Writer level depths, metres; ``None``: continuous heights.
    polarity : {"replica", "master"}
        Which surface is the optic.
    tile : int
        Tile of the litho inference, litho-input pixels.
    padding : float
        BL-ASM zero padding per axis (2: a linear convolution).
    """

    def __init__(self, litho: LithoStage, design_pitch: float, material: Material, spectrum: Spectrum,
                 lens: Lens, sensor_pitch: float, sensor_px: int, *, levels: torch.Tensor | None = None,
                 polarity: Polarity | str = Polarity.REPLICA, tile: int = 256, padding: float = 2.0) -> None:
        self.forward = DesignForward(litho, design_pitch, material, spectrum.wavelengths, lens.focal_length,
                                     levels=levels, polarity=polarity, propagation="asm", tile=tile)
        self.spectrum, self.lens, self.padding = spectrum, lens, float(padding)
        n = max(1, math.ceil(lens.aperture / design_pitch - 1e-9))
        self.design_shape = (n, n)
        self.grid = self.forward.simulation_grid(self.design_shape)
        # the design pixels in the simulation frame: both grids share their footprint (outer corner)
        corner = self.grid.corner
        self.design_grid = Grid(self.design_shape, (design_pitch, design_pitch),
                                (corner[0] + design_pitch / 2, corner[1] + design_pitch / 2))
        check_lens_sampling(lens, self.design_grid, min(spectrum.wavelengths))
        if sensor_px < 3 or sensor_px % 2 == 0 or not sensor_pitch > 0:
            raise InputError(f"the sensor window must be an odd number >= 3 of pixels of a positive pitch; "
                             f"got {sensor_px} px of {sensor_pitch} m")
        window = sensor_px * sensor_pitch
        if window > min(self.grid.extent) * (1 + 1e-9):
            raise InputError(f"the {sensor_px} px sensor window ({window * 1e6:.4g} µm) is wider than the "
                             f"{self.grid.extent[0] * 1e6:.4g} µm simulation grid of a "
                             f"{lens.aperture * 1e3:.4g} mm aperture; use at most "
                             f"{int(min(self.grid.extent) / sensor_pitch) // 2 * 2 - 1} px")
        self.sensor_pitch, self.sensor_px = float(sensor_pitch), int(sensor_px)
        d = self.grid.pitch[0]
        coords = np.asarray(self.grid.y, float)
        s = sensor_matrix(coords, d, sensor_pitch, sensor_px)
        used = torch.nonzero(s.sum(dim=0) > 0)[:, 0]
        self._rows = (int(used[0]), int(used[-1]) + 1)
        self._s = s[:, self._rows[0]:self._rows[1]]
        if not bool(self.aperture_pixels > 0):
            raise InputError(f"the {lens.aperture:.4g} m aperture holds no simulation pixel")

    def aperture_rows(self, rows: slice) -> torch.Tensor:
        """The aperture mask's simulation rows ``rows``: bool ``(rows, nx)``, 1 byte per pixel."""
        # float32 is ample for a stop (1e-7 relative) and halves the full-grid temporary
        y = torch.as_tensor(self.grid.y[rows], dtype=torch.float32)[:, None]
        x = torch.as_tensor(self.grid.x, dtype=torch.float32)[None, :]
        half = self.lens.aperture / 2
        return ((y**2 + x**2 <= half**2) if self.lens.shape == "circular"
                else (y.abs() <= half) & (x.abs() <= half))

    @functools.cached_property
    def mask(self) -> torch.Tensor:
        """The whole aperture mask (:meth:`aperture_rows` of every row), made when first asked for."""
        return self.aperture_rows(slice(None))

    @functools.cached_property
    def aperture_pixels(self) -> torch.Tensor:
        """Simulation pixels inside the aperture (a 0-d int64 tensor), counted in bands of rows so
        that no whole mask is made: the PSF's normalisation."""
        n = self.grid.shape[0]
        return sum((self.aperture_rows(slice(r, r + 1024)).sum() for r in range(0, n, 1024)),
                   torch.zeros((), dtype=torch.int64))

    @property
    def channels(self) -> int:
        """C, the number of spectral channels."""
        return len(self.spectrum.names)

    @property
    def sensor_rows(self) -> tuple[int, int]:
        """Simulation rows (and columns) ``[a, b)`` that reach the sensor window."""
        return self._rows

    @property
    def sensor_weights(self) -> torch.Tensor:
        """``(m, b − a)`` fraction of each simulation pixel of :attr:`sensor_rows` in each sensor pixel."""
        return self._s

    def psf(self, heights: torch.Tensor) -> torch.Tensor:
        """The PSF stack on the sensor: fraction of the aperture's power in each sensor pixel.

        Parameters
        ----------
        heights : torch.Tensor
            (H, W) design heights, metres, ``H, W = design_shape``.

        Returns
        -------
        torch.Tensor
            (C, m, m) per channel; float32 (float64 for float64 heights). The sum over the window
            is the fraction of the power through the aperture that lands on it.
        """
        if tuple(heights.shape) != self.design_shape:
            raise InputError(f"design heights of shape {tuple(heights.shape)} do not fit a "
                             f"{self.lens.aperture * 1e3:.4g} mm aperture at the "
                             f"{self.forward.design_pitch:.4g} m design pitch; expected {self.design_shape}")
        relief = self.forward.fabricate(heights)
        real = relief.dtype
        cdtype = torch.complex128 if real == torch.float64 else torch.complex64
        if self.mask.device != relief.device:  # moved once, not every step
            self.mask, self._s = self.mask.to(relief.device), self._s.to(relief.device)
        outside = ~self.mask
        s = self._s.to(real)
        a, b = self._rows
        lam = self.forward.wavelengths.to(relief.device)
        per_wavelength = []
        for w in range(len(lam)):  # one field at a time: memory is one padded spectrum, not W of them
            t = transmission(relief, lam[w], self.forward.material, dtype=cdtype).masked_fill(outside, 0)
            # no band-limit warning: light beyond the band limit travels more than the grid's width
            # sideways over f, so it lands outside the sensor window (which lies inside the grid)
            # and counts as lost, as it would be on the sensor
            u = angular_spectrum(t, self.grid, lam[w], self.lens.focal_length, padding=self.padding,
                                 check=False)
            power = u[..., a:b, a:b].abs() ** 2
            per_wavelength.append(s @ power @ s.T)
        stack = torch.stack(per_wavelength) / self.mask.sum().to(real)
        return torch.einsum("cw,whx->chx", self.spectrum.matrix(real).to(relief.device), stack)

    def loss(self, heights: torch.Tensor, target: torch.Tensor, eps: float = EPS) -> BroadbandLoss:
        """B.3's terms of the design's PSF stack against ``target`` (C, m, m)."""
        psf = self.psf(heights)
        return broadband_loss(psf, target.to(psf.device, psf.dtype), eps=eps)

    def fresnel_heights(self, wavelength: float = 550e-9, max_height: float | None = None) -> torch.Tensor:
        """The Fresnel DOE baseline on the design grid (see :func:`fresnel_heights`), clipped to
        ``[0, max_height]`` metres where given (a height range below one 2π height at ``wavelength``)."""
        heights = fresnel_heights(self.design_grid, self.lens.focal_length, wavelength, self.forward.material,
                                  self.forward.polarity)
        return heights if max_height is None else heights.clamp(0, max_height)

    def two_pi_height(self, wavelength: float) -> float:
        """Height of one 2π phase at ``wavelength``, metres."""
        return float(height_from_phase(torch.tensor(2 * math.pi), wavelength, self.forward.material))


def fresnel_heights(grid: Grid, focal_length: float, wavelength: float, material: Material,
                    polarity: Polarity | str = Polarity.REPLICA) -> torch.Tensor:
    """C.2's Fresnel DOE: the lens phase at ``wavelength`` (λ0) wrapped to one 2π height of the material.

    Parameters
    ----------
    grid : Grid
        Design grid (pixel centres, metres, relative to the optical axis).
    focal_length, wavelength : float
        f and λ0, metres.
    material : Material
        The optic's material: one 2π height is ``λ0 / (n(λ0) − 1)``.
    polarity : {"replica", "master"}
        For the master the depth is the 2π height minus the lens height, so that its relief
        (the depth's negative) carries the converging phase.

    Returns
    -------
    torch.Tensor
        (H, W) depths to write, metres, float32, in ``[0, 2π height)``.
    """
    height = height_from_phase(wrap_phase(lens_phase(grid, wavelength, focal_length)), wavelength, material)
    if Polarity(polarity) is Polarity.MASTER:
        height = float(height_from_phase(torch.tensor(2 * math.pi), wavelength, material)) - height
    return height.to(torch.float32)


def target_psf(channels: int, pixels: int, sigma_px: float = 0.0) -> torch.Tensor:
    """The target of B.3's ``L_psf``: the same centred spot for every channel, each summing to 1.

    ``sigma_px = 0`` puts all of it on the axis pixel; otherwise a Gaussian of that standard
    deviation (sensor pixels). Returns (C, m, m) float64.
    """
    if pixels < 3 or pixels % 2 == 0 or channels < 1 or sigma_px < 0:
        raise InputError(f"a target PSF needs >= 1 channel, an odd side >= 3 px and sigma >= 0; got "
                         f"{channels}, {pixels} px, sigma {sigma_px}")
    r = torch.arange(pixels, dtype=torch.float64) - pixels // 2
    if sigma_px == 0:
        spot = torch.zeros(pixels, pixels, dtype=torch.float64)
        spot[pixels // 2, pixels // 2] = 1
    else:
        g = torch.exp(-(r**2) / (2 * sigma_px**2))
        spot = g[:, None] * g[None, :]
    return (spot / spot.sum()).expand(channels, pixels, pixels).clone()


# ------------------------------------------------------------------------------------------ design


@dataclass(frozen=True)
class ImagingDesign:
    """The result of :func:`design_imaging`: heights (metres), loss per step, final B.3 terms."""

    heights: torch.Tensor
    losses: list[float]
    final: dict[str, float]


def design_imaging(
    forward: ImagingForward,
    target: torch.Tensor,
    start: torch.Tensor | Checkpoint,
    *,
    steps: int,
    lr: float = 0.01,
    max_height: float,
    eps: float = EPS,
    checkpoint_every: int = 0,
    on_checkpoint: Callable[[Checkpoint], None] | None = None,
    progress: Callable[[int, float], None] | None = None,
    loss: Callable[[torch.Tensor], BroadbandLoss] | None = None,
) -> ImagingDesign:
    """Adam on the design heights to minimise B.3's ``L_total`` of the fabricated lens's PSF stack.

    Parameters
    ----------
    forward : ImagingForward
        The lens, spectrum, sensor and the litho model designed through.
    target : torch.Tensor
        (C, m, m) target PSF (:func:`target_psf`).
    start : torch.Tensor or Checkpoint
        (H, W) starting heights, metres (e.g. :meth:`ImagingForward.fresnel_heights`), or a checkpoint.
    steps, lr, max_height, checkpoint_every, on_checkpoint, progress
        As :func:`labflow.design.adam.adam_heights` (``progress(step, loss)``).
    eps : float
        B.3's ε.
    loss : callable, optional
        ``loss(heights) -> BroadbandLoss`` in place of ``forward.loss(heights, target, eps)``: a sharded
        design's (:meth:`labflow.distributed.design.ShardedImaging.loss`), whose heights are this
        rank's rows.

    Returns
    -------
    ImagingDesign
        Heights quantised to the writer's levels where the forward model has them.

    Raises
    ------
    LossNotFinite
        At the first non-finite loss, with the step and the last good checkpoint.
    """
    want = (forward.channels, forward.sensor_px, forward.sensor_px)
    if tuple(target.shape) != want or not bool(torch.isfinite(target).all()) or bool((target < 0).any()) \
            or not bool((target > 0).any()):
        raise InputError(f"the target PSF must be a finite, non-negative (channels, m, m) = {want} stack "
                         f"with some energy; got shape {tuple(target.shape)}")
    terms = loss or (lambda h: forward.loss(h, target, eps))
    heights, losses, _ = adam_heights(
        lambda h: terms(h).total, start, steps=steps, lr=lr, max_height=max_height,
        checkpoint_every=checkpoint_every, on_checkpoint=on_checkpoint,
        progress=None if progress is None else lambda step, loss, _: progress(step, loss))
    with torch.no_grad():
        if forward.forward.levels is not None:
            heights = quantise(heights, forward.forward.levels)
        final = terms(heights).as_floats()
    return ImagingDesign(heights, losses, final)


# ----------------------------------------------------------------------------------------- metrics


def psf_metrics(psf: torch.Tensor, names: Sequence[str], sensor_pitch: float, ee_radius: float,
                eps: float = EPS) -> dict[str, Any]:
    """What the report shows of one design's PSF stack: per channel and across channels.

    Parameters
    ----------
    psf : torch.Tensor
        (C, m, m) fraction of the aperture's power per sensor pixel (:meth:`ImagingForward.psf`).
    names : sequence of str
        Channel names.
    sensor_pitch : float
        Sensor pitch, metres (MTF in cycles/mm).
    ee_radius : float
        Radius about the optical axis of the encircled energy, metres.

    Returns
    -------
    dict
        ``channels[name]``: ``peak`` (axis pixel), ``encircled_energy`` (within ``ee_radius``) and
        ``window_energy``, all fractions of the aperture's power, and ``mtf50_cy_per_mm`` (radial MTF
        of the sensor PSF window, pixel aperture included, zero-padded to >= 64 px); ``energy_cst``,
        ``channel_cst`` and ``cst`` (B.3, 0 when all channels are alike); ``worst_peak`` and
        ``worst_encircled_energy`` (the minimum over channels).
    """
    from labflow.capture.compare import encircled_energy
    from labflow.capture.mtf import psf_mtf

    p = psf.detach().to("cpu", torch.float64)
    terms = broadband_loss(p, p, eps=eps)  # only the target-free terms are read
    m = p.shape[-1]
    channels: dict[str, dict[str, Any]] = {}
    for name, image in zip(names, p.numpy()):
        total = float(image.sum())
        ee = float(encircled_energy(image, (sensor_pitch, sensor_pitch), np.asarray([ee_radius]),
                                    centre_px=(m // 2, m // 2))[0]) * total if total > 0 else 0.0
        mtf = psf_mtf(image, sensor_pitch, size=max(64, m)).radial if total > 0 else None
        channels[name] = {"peak": float(image[m // 2, m // 2]), "encircled_energy": ee,
                          "window_energy": total,
                          "mtf50_cy_per_mm": (None if mtf is None or not math.isfinite(mtf.mtf50_cy_per_px)
                                              else mtf.mtf50_cy_per_px / (sensor_pitch * 1e3))}
    return {"channels": channels, "energy_cst": float(terms.energy_cst),
            "channel_cst": float(terms.channel_cst), "cst": float(terms.cst),
            "worst_peak": min(c["peak"] for c in channels.values()),
            "worst_encircled_energy": min(c["encircled_energy"] for c in channels.values())}


# ------------------------------------------------------------------------------ a design's set-up


def nearest_stage(stage: LithoStage) -> LithoStage:
    """The conventional counterpart of a litho stage: nearest upsampling by its ratio, same grids."""
    from labflow.litho.neural import NearestUpsample

    return LithoStage(NearestUpsample(r=stage.r), stage.input_pitch, stage.output_pitch,
                      f"nearest r = {stage.r}")


def check_simulation_pitch(stage: LithoStage, simulation_pitch: float) -> None:
    """Refuse a simulation pitch (metres; 0: the stage's) that the litho stage does not output."""
    if simulation_pitch and not math.isclose(simulation_pitch, stage.output_pitch, rel_tol=1e-9):
        raise InputError(f"litho model {stage.label} outputs at {stage.output_pitch:.6g} m (r = {stage.r}); "
                         f"this design simulates at {simulation_pitch:.6g} m: train a model for that "
                         f"pitch or set simulation_pitch_m = {stage.output_pitch:.6g}")


def airy_radius(spectrum: Spectrum, lens: Lens) -> float:
    """The Airy first zero ``1.22 λc f / D`` at the mid-band wavelength λc, metres."""
    centre = spectrum.wavelengths[len(spectrum.wavelengths) // 2]
    return 1.22 * centre * lens.focal_length / lens.aperture


def fresnel_label(wavelength: float) -> str:
    """The report's name of the Fresnel baseline designed at ``wavelength`` metres."""
    return "Fresnel (λ0 = {:.0f} nm)".format(wavelength * 1e9)


def evaluate_designs(forward: ImagingForward, designs: dict[str, torch.Tensor], target: torch.Tensor,
                     sensor_pitch: float, ee_radius: float, eps: float = EPS,
                     psf_of: Callable[[torch.Tensor], torch.Tensor] | None = None,
                     ) -> tuple[dict[str, torch.Tensor], dict[str, dict[str, Any]]]:
    """Each design's PSF stack under ``forward`` (the best fabrication estimate) and its metrics.

    ``psf_of(heights)``, where given, makes each PSF stack instead of :meth:`ImagingForward.psf` (a
    sharded design's :meth:`~labflow.distributed.design.ShardedImaging.psf`; ``designs`` then hold
    this rank's rows).

    Returns
    -------
    psfs : dict
        Label -> (C, m, m) PSF stack (:meth:`ImagingForward.psf`).
    metrics : dict
        Label -> :func:`psf_metrics` of its PSF, with ``loss``: its B.3 terms against ``target``.
    """
    names = forward.spectrum.names
    with torch.no_grad():
        if psf_of is None:
            psfs = {label: forward.psf(h) for label, h in designs.items()}
            losses = {label: forward.loss(designs[label], target, eps).as_floats() for label in psfs}
        else:
            psfs = {label: psf_of(h) for label, h in designs.items()}
            losses = {label: broadband_loss(psf, target.to(psf.device, psf.dtype), eps=eps).as_floats()
                      for label, psf in psfs.items()}
        metrics = {label: psf_metrics(psf, names, sensor_pitch, ee_radius, eps) | {"loss": losses[label]}
                   for label, psf in psfs.items()}
    return psfs, metrics
