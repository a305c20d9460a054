"""Hologram design: Adam on the design heights through the forward model, and a Gerchberg–Saxton baseline.

:func:`design_hologram` minimises supplement B.2's ``L_p = L_si-mse + β L_energy`` of the intensity a
design *fabricates* (:class:`~labflow.design.forward.DesignForward`: writer levels, litho model,
dispersion, propagation). It reports loss and PSNR every step, hands a :class:`Checkpoint` to a
callback every K steps (so an interrupted design resumes exactly: heights, Adam moments, history),
and stops on a non-finite loss with the step number, the last good checkpoint left as it was.

:func:`gerchberg_saxton` is the conventional phase-retrieval baseline: it knows neither the writer's
levels nor the litho model and works on the design grid alone.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from labflow.design.forward import DesignForward
from labflow.design.losses import EPS, hologram_loss, psnr
from labflow.errors import InputError
from labflow.optics.thin_element import height_from_phase, wrap_phase


class LossNotFinite(InputError):
    """The design loss became NaN or infinite; ``step`` is where, ``checkpoint`` the last good one."""

    def __init__(self, message: str, step: int, checkpoint: Checkpoint | None) -> None:
        super().__init__(message)
        self.step, self.checkpoint = step, checkpoint


@dataclass
class Checkpoint:
    """Everything needed to continue a design exactly where it was.

    Attributes
    ----------
    step : int
        Adam steps taken.
    heights : torch.Tensor
        (H, W) current continuous design heights, metres (float32, CPU).
    exp_avg, exp_avg_sq : torch.Tensor
        Adam's first and second moments of the normalised heights (heights / ``height_scale``).
    losses, psnr_db : list of float
        B.2 loss and PSNR (dB) after each step so far.
    """

    step: int
    heights: torch.Tensor
    exp_avg: torch.Tensor
    exp_avg_sq: torch.Tensor
    losses: list[float] = field(default_factory=list)
    psnr_db: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class HologramDesign:
    """The result of :func:`design_hologram`.

    Attributes
    ----------
    heights : torch.Tensor
        (H, W) design heights, metres: the writer levels where the forward model quantises.
    losses, psnr_db : list of float
        B.2 loss and PSNR (dB) after each step (``losses[i]`` is the loss at step ``i + 1``'s input).
    final_loss, final_psnr_db : float
        Of ``heights`` as returned.
    """

    heights: torch.Tensor
    losses: list[float]
    psnr_db: list[float]
    final_loss: float
    final_psnr_db: float


def check_target(target: torch.Tensor, where: str = "target") -> torch.Tensor:
    """Refuse a target that is not a finite, non-negative 2-D image with some energy; return it."""
    if target.ndim != 2 or min(target.shape) < 2:
        raise InputError(f"{where} must be a 2-D image of at least 2×2 pixels; got shape "
                         f"{tuple(target.shape)}")
    if not bool(torch.isfinite(target).all()) or bool((target < 0).any()):
        raise InputError(f"{where} has NaN, infinite or negative values; a target is an intensity >= 0")
    if not bool((target > 0).any()):
        raise InputError(f"{where} has no energy (all zero); a hologram needs somewhere to put light")
    return target


def random_heights(shape: tuple[int, int], max_height: float, seed: int = 0) -> torch.Tensor:
    """Uniform random heights in ``[0, max_height)`` metres, float32, reproducible from ``seed``."""
    g = torch.Generator().manual_seed(seed)
    return torch.rand(shape, generator=g) * max_height


def design_hologram(
    forward: DesignForward,
    target: torch.Tensor,
    start: torch.Tensor | Checkpoint,
    *,
    steps: int,
    lr: float = 0.02,
    beta: float = 0.1,
    eps: float = EPS,
    max_height: float,
    checkpoint_every: int = 0,
    on_checkpoint: Callable[[Checkpoint], None] | None = None,
    progress: Callable[[int, float, float], None] | None = None,
) -> HologramDesign:
    """Adam on the design heights to minimise B.2's loss of the fabricated hologram.

    Parameters
    ----------
    forward : DesignForward
        The forward model (litho model, levels, material, wavelength, propagation).
    target : torch.Tensor
        (h, w) target intensity (relative), the centred window of the output plane it fills.
    start : torch.Tensor or Checkpoint
        (H, W) starting heights, metres, or a checkpoint to resume from.
    steps : int
        Total Adam steps (a resumed design continues to this many).
    lr : float
        Adam learning rate in units of ``max_height`` per step.
    beta : float
        B.2's energy weight β.
    eps : float
        B.2's ε.
    max_height : float
        Heights are kept in ``[0, max_height]`` metres after every step (the writer's range, e.g.
        the top level, or one 2π height); Adam works on heights / ``max_height``.
    checkpoint_every : int
        K: call ``on_checkpoint`` after every K steps (0: never).
    on_checkpoint : callable, optional
        Receives each :class:`Checkpoint`.
    progress : callable, optional
        ``progress(step, loss, psnr_db)`` after every step.

    Returns
    -------
    HologramDesign

    Raises
    ------
    LossNotFinite
        At the first step whose loss is NaN or infinite, naming the step and the last good
        checkpoint (which was handed to ``on_checkpoint`` before and is not touched).
    """
    from labflow.design.adam import adam_heights

    target = check_target(target)
    if steps < 0 or checkpoint_every < 0 or not max_height > 0 or not lr > 0:
        raise InputError(f"design_hologram: steps ({steps}) and checkpoint_every ({checkpoint_every}) "
                         f"must be >= 0, max_height ({max_height} m) and lr ({lr}) > 0")

    def evaluate(heights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        intensity = forward.intensity(heights, tuple(target.shape))
        t = target.to(intensity.dtype)
        loss = hologram_loss(intensity, t.expand_as(intensity), beta, eps).mean()
        return loss, psnr(intensity.detach(), t.expand_as(intensity)).mean()

    heights, losses, psnrs = adam_heights(
        evaluate, start, steps=steps, lr=lr, max_height=max_height, checkpoint_every=checkpoint_every,
        on_checkpoint=on_checkpoint, progress=progress, device=target.device)  # type: ignore[arg-type]
    with torch.no_grad():
        final = heights
        if forward.levels is not None:
            from labflow.design.forward import quantise

            final = quantise(final, forward.levels)
        loss, quality = evaluate(final)
    return HologramDesign(final, losses, psnrs, loss.item(), quality.item())


def gerchberg_saxton(target: torch.Tensor, design_shape: tuple[int, int], iterations: int = 100,
                     seed: int = 0) -> tuple[torch.Tensor, list[float]]:
    """Gerchberg–Saxton (error-reduction) phase retrieval of a far-field hologram on the design grid.

    The DOE plane has unit amplitude and free phase; the far field (an FFT, the Fraunhofer
    pattern with its zero order at index N // 2) has amplitude ``sqrt(target)`` in the centred
    target window and zero outside. Fienup (Appl. Opt. 21, 2758, 1982) shows the error this
    algorithm reduces never increases from one iteration to the next.

    Parameters
    ----------
    target : torch.Tensor
        (h, w) target intensity, relative; h, w at most the design shape.
    design_shape : (int, int)
        Pixels of the DOE on its design grid (the far-field grid has as many).
    iterations : int
        Number of GS iterations.
    seed : int
        Seed of the random starting phase.

    Returns
    -------
    phase : torch.Tensor
        (H, W) DOE phase in ``[0, 2π)`` radians, float64.
    errors : list of float
        Far-field amplitude error ``Σ (|U| − A)² / Σ A²`` before each projection onto the target
        amplitude ``A`` (with the DOE power scaled to the target's), one per iteration.
    """
    target = check_target(target).to(torch.float64)
    (ny, nx), (h, w) = design_shape, target.shape
    if h > ny or w > nx:
        raise InputError(f"target {tuple(target.shape)} is larger than the {design_shape} design grid")
    amplitude = torch.zeros(design_shape, dtype=torch.float64)
    cy, cx = ny // 2 - h // 2, nx // 2 - w // 2
    amplitude[cy:cy + h, cx:cx + w] = target.sqrt()
    amplitude *= ny * nx / amplitude.norm()  # Parseval: Σ|FFT(u)|² = N Σ|u|² = N²
    g = torch.Generator().manual_seed(seed)
    phase = 2 * math.pi * torch.rand(design_shape, generator=g, dtype=torch.float64)
    errors = []
    for _ in range(iterations):
        far = torch.fft.fftshift(torch.fft.fft2(torch.polar(torch.ones_like(phase), phase)))
        errors.append(float(((far.abs() - amplitude) ** 2).sum() / (amplitude**2).sum()))
        near = torch.fft.ifft2(torch.fft.ifftshift(torch.polar(amplitude, far.angle())))
        phase = near.angle()
    return wrap_phase(phase), errors


def phase_to_heights(phase: torch.Tensor, wavelength: float, material) -> torch.Tensor:
    """Heights (metres, float32) of a wrapped phase map at one wavelength: ``φ λ / (2π (n − 1))``."""
    return height_from_phase(phase, wavelength, material).to(torch.float32)
