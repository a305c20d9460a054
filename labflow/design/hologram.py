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
from dataclasses import dataclass

import numpy as np
import torch

from labflow.design.adam import Checkpoint, LossNotFinite, adam_heights  # noqa: F401  (LossNotFinite: raised through design_hologram)
from labflow.design.forward import DesignForward
from labflow.design.losses import EPS, hologram_loss, psnr
from labflow.errors import InputError
from labflow.optics.thin_element import height_from_phase, wrap_phase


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


def check_far_field(forward: DesignForward, design_shape: tuple[int, int], target: torch.Tensor,
                    name: str) -> None:
    """Refuse a target larger than the far field a ``design_shape`` design makes through ``forward``."""
    out_shape = forward.output_grid(design_shape).shape
    if target.shape[0] > out_shape[0] or target.shape[1] > out_shape[1]:
        raise InputError(f"target {name} is {tuple(target.shape)} px, larger than the {out_shape} far "
                         f"field of a {design_shape} px design at ratio {forward.ratio}; raise design_px or "
                         f"shrink the target")


def normalised_target(image: np.ndarray, where: str = "target") -> np.ndarray:
    """A checked target intensity (:func:`check_target`) scaled to peak 1, float32."""
    check_target(torch.as_tensor(image), where)
    return (np.asarray(image, np.float64) / np.max(image)).astype(np.float32)


def _objective(intensity: torch.Tensor, target: torch.Tensor, beta: float,
               eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """B.2 loss and PSNR (dB) of ``intensity`` (W, h, w) against ``target``, each a mean over wavelengths."""
    t = target.to(intensity.dtype).expand_as(intensity)
    return hologram_loss(intensity, t, beta, eps).mean(), psnr(intensity.detach(), t).mean()


def score(forward: DesignForward, heights: torch.Tensor, target: torch.Tensor, beta: float = 0.1,
          eps: float = 1e-8) -> tuple[torch.Tensor, float, float]:
    """What a design makes: its intensity (W, h, w) on the target window, B.2 loss and PSNR (dB).

    The same objective :func:`design_hologram` minimises, without gradients: for designs found
    another way (:func:`gs_heights`).
    """
    with torch.no_grad():
        intensity = forward.intensity(heights, (target.shape[-2], target.shape[-1]))
        loss, quality = _objective(intensity, check_target(target), beta, eps)
    return intensity, loss.item(), quality.item()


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
    objective: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]] | None = None,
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
    objective : callable, optional
        ``objective(heights) -> (loss, psnr_db)`` in place of B.2 through ``forward`` on the whole
        heights: a sharded design's (:meth:`labflow.distributed.design.ShardedHologram.objective`),
        whose heights (``start``) are this rank's rows.

    Returns
    -------
    HologramDesign

    Raises
    ------
    LossNotFinite
        At the first step whose loss is NaN or infinite, naming the step and the last good
        checkpoint (which was handed to ``on_checkpoint`` before and is not touched).
    """
    target = check_target(target)
    if steps < 0 or checkpoint_every < 0 or not max_height > 0 or not lr > 0:
        raise InputError(f"design_hologram: steps ({steps}) and checkpoint_every ({checkpoint_every}) "
                         f"must be >= 0, max_height ({max_height} m) and lr ({lr}) > 0")

    def whole(heights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return _objective(forward.intensity(heights, (target.shape[-2], target.shape[-1])), target, beta, eps)

    evaluate = objective or whole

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


def gs_heights(target: torch.Tensor, design_shape: tuple[int, int], wavelength: float, material,
               max_height: float, iterations: int = 100, seed: int = 0) -> torch.Tensor:
    """Heights (m, float32, in ``[0, max_height]``) of a Gerchberg–Saxton design of ``target``.

    A target larger than the design grid is cropped to its centre first; the wrapped phase becomes
    a height at ``wavelength`` (:func:`phase_to_heights`), clamped to the height range.
    """
    h, w = min(design_shape[0], target.shape[0]), min(design_shape[1], target.shape[1])
    y0, x0 = target.shape[0] // 2 - h // 2, target.shape[1] // 2 - w // 2
    phase, _ = gerchberg_saxton(target[y0:y0 + h, x0:x0 + w].cpu(), design_shape, iterations, seed)
    return phase_to_heights(phase, wavelength, material).clamp(0, max_height)


def phase_to_heights(phase: torch.Tensor, wavelength: float, material) -> torch.Tensor:
    """Heights (metres, float32) of a wrapped phase map at one wavelength: ``φ λ / (2π (n − 1))``."""
    return height_from_phase(phase, wavelength, material).to(torch.float32)
