"""Adam on a height map for any differentiable design objective, with checkpoints and a NaN stop.

The loop the design tasks share: heights are normalised by ``max_height`` for Adam, clamped to
``[0, max_height]`` after each step, handed to a callback as a :class:`Checkpoint`
every K steps (heights, Adam moments, loss history: a resumed design continues exactly), and the
first non-finite loss stops the loop with :class:`LossNotFinite`, naming the
step and leaving the last good checkpoint as it was.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from labflow.errors import InputError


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


def adam_heights(
    objective: Callable[[torch.Tensor], torch.Tensor | tuple[torch.Tensor, torch.Tensor]],
    start: torch.Tensor | Checkpoint,
    *,
    steps: int,
    lr: float,
    max_height: float,
    checkpoint_every: int = 0,
    on_checkpoint: Callable[[Checkpoint], None] | None = None,
    progress: Callable[[int, float, float | None], None] | None = None,
    device: torch.device | str | None = None,
) -> tuple[torch.Tensor, list[float], list[float]]:
    """Minimise ``objective(heights)`` over the heights with Adam.

    Parameters
    ----------
    objective : callable
        ``objective(heights) -> loss``: heights (H, W) in metres to a scalar tensor, differentiable;
        or ``-> (loss, metric)`` with a scalar figure of merit to log beside it (a hologram's PSNR).
    start : torch.Tensor or Checkpoint
        (H, W) starting heights, metres, or a checkpoint to resume from.
    steps : int
        Total Adam steps (a resumed design continues to this many).
    lr : float
        Adam learning rate, in units of ``max_height`` per step.
    max_height : float
        Height range, metres: heights stay in ``[0, max_height]``.
    checkpoint_every : int
        K: hand a checkpoint to ``on_checkpoint`` after every K steps (0: never).
    on_checkpoint : callable, optional
        Receives each :class:`Checkpoint` (its ``psnr_db`` holds the metrics, if any).
    progress : callable, optional
        ``progress(step, loss, metric)`` after every step (``metric`` ``None`` without one).
    device : torch.device or str, optional
        Where to optimise; default the start's device.

    Returns
    -------
    heights : torch.Tensor
        (H, W) continuous heights after the last step, metres, float32.
    losses, metrics : list of float
        The loss (and metric) at the input of each step (the history of a checkpoint included).

    Raises
    ------
    LossNotFinite
        At the first non-finite loss, with its step number and the last good checkpoint.
    """
    if steps < 0 or checkpoint_every < 0 or not max_height > 0 or not lr > 0:
        raise InputError(f"Adam design: steps ({steps}) and checkpoint_every ({checkpoint_every}) must be "
                         f">= 0, max_height ({max_height} m) and lr ({lr}) > 0")
    resume = start if isinstance(start, Checkpoint) else None
    heights = start.heights if isinstance(start, Checkpoint) else start
    u = (heights.detach().to(device or heights.device, torch.float32) / max_height).clone().requires_grad_()
    adam = torch.optim.Adam([u], lr=lr)
    losses = [] if resume is None else list(resume.losses)
    metrics = [] if resume is None else list(resume.psnr_db)
    if resume is not None:
        if resume.exp_avg.shape != u.shape or resume.exp_avg_sq.shape != u.shape:
            raise InputError(f"checkpoint moments {tuple(resume.exp_avg.shape)} do not match its heights "
                             f"{tuple(u.shape)}")
        adam.state[u] = {"step": torch.tensor(float(resume.step)),
                         "exp_avg": resume.exp_avg.to(u.device, torch.float32, copy=True),
                         "exp_avg_sq": resume.exp_avg_sq.to(u.device, torch.float32, copy=True)}
    last_good = resume
    for step in range(0 if resume is None else resume.step, steps):
        adam.zero_grad()
        out = objective(u * max_height)
        loss, metric = out if isinstance(out, tuple) else (out, None)
        if not bool(torch.isfinite(loss)):
            where = (f"the last good checkpoint is step {last_good.step}" if last_good
                     else "no checkpoint was made")
            raise LossNotFinite(f"the design loss is {loss.item()} at step {step + 1}; {where}; resume from "
                                f"it with a smaller lr", step + 1, last_good)
        loss.backward()
        adam.step()
        with torch.no_grad():
            u.clamp_(0, 1)
        losses.append(loss.item())
        if metric is not None:
            metrics.append(float(metric))
        if progress is not None:
            progress(step + 1, losses[-1], None if metric is None else metrics[-1])
        if checkpoint_every and (step + 1) % checkpoint_every == 0 and on_checkpoint is not None:
            state = adam.state[u]
            last_good = Checkpoint(step + 1, (u.detach() * max_height).cpu(),
                                   state["exp_avg"].to("cpu", copy=True),
                                   state["exp_avg_sq"].to("cpu", copy=True), list(losses), list(metrics))
            on_checkpoint(last_good)
    return u.detach() * max_height, losses, metrics
