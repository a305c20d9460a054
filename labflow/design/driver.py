"""The one driver of the Adam designs (``design.hologram``, ``design.imaging``): what runs around the loop.

A design recipe names its device, its start (fresh heights or a checkpoint to resume), where its
checkpoints go and how its progress is shown; :func:`optimise` runs a design function with them and
turns a non-finite loss into one line naming the step and the checkpoint kept. :func:`caught_warnings`
keeps the warnings a model's set-up raises (for a report) and shows them as usual.

The loop itself is :func:`labflow.design.adam.adam_heights`: it is handed the loss as a callable and
updates whatever height tensor it is given, elementwise. A sharded design (each process holding a slab
of rows, the loss all-reduced by its objective) plugs in as another ``design`` callable: nothing here
assumes the heights are the whole field, and the checkpoint callback receives the heights it was given.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import replace
from typing import Any, TypeVar

import torch

from labflow.design.adam import Checkpoint, LossNotFinite
from labflow.errors import InputError

T = TypeVar("T")


def choose_device(choice: str, who: str) -> torch.device:
    """The torch device of a design: ``cuda`` where asked and present (``auto``: where present), else CPU.

    Raises
    ------
    InputError
        If ``choice`` is ``cuda`` and torch sees no CUDA device.
    """
    if choice == "cuda" and not torch.cuda.is_available():
        raise InputError(f"{who}: device = 'cuda' but torch sees no CUDA device; use 'auto' or 'cpu'")
    return torch.device("cuda" if choice == "cuda" or (choice == "auto" and torch.cuda.is_available())
                        else "cpu")


def caught_warnings(make: Callable[[], T]) -> tuple[T, list[str]]:
    """Run ``make()``; return its result and the messages of the warnings it raised, each once, in order.

    The warnings are shown again afterwards, as they would have been (a report keeps them too).
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = make()
    for w in caught:
        warnings.warn(w.message, stacklevel=3)
    return out, list(dict.fromkeys(str(w.message) for w in caught))


def progress_reporter(say: Callable[[str, float], None], steps: int,
                      text: Callable[[int, float, Any], str], share: float = 1.0,
                      offset: float = 0.0) -> Callable[..., None]:
    """``report(step, loss[, metric])`` for a design loop: ``say(text(step, loss, metric), fraction done)``.

    The fraction runs from ``offset`` to ``offset + share`` over ``steps`` steps (a run that makes two
    designs gives each half).
    """
    def report(step: int, loss: float, metric: Any = None) -> None:
        say(text(step, loss, metric), offset + share * step / max(steps, 1))
    return report


def optimise(design: Callable[..., T], start: Callable[[], torch.Tensor], resume: Checkpoint | None, *,
             who: str, device: torch.device, checkpoint_every: int = 0,
             save: Callable[[Checkpoint], object] | None = None, kept_as: str = "",
             progress: Callable[..., None] | None = None, what: str = "the loss", advice: str = "") -> T:
    """Run ``design`` from ``resume`` (moved to ``device``), else from ``start()``; one line if it diverges.

    Parameters
    ----------
    design : callable
        ``design(start, checkpoint_every=, on_checkpoint=, progress=)``, e.g.
        :func:`labflow.design.hologram.design_hologram` with its model and settings bound.
    start : callable
        The fresh starting heights (H, W), metres; called only where there is nothing to resume.
    resume : Checkpoint or None
        A checkpoint to continue exactly.
    who : str
        The recipe, for messages (``design.hologram``).
    device : torch.device
        Where a resumed checkpoint's heights go.
    checkpoint_every, save
        Every K steps ``save(checkpoint)`` (K = 0: never).
    kept_as : str
        The record a saved checkpoint is found as (``design:<name>.checkpoint``), for the message.
    progress : callable, optional
        ``progress(step, loss[, metric])`` after every step (:func:`progress_reporter`).
    what, advice : str
        Whose loss the message names, and what it says to do (default: the checkpoint kept, and to
        resume from it with a smaller lr).

    Raises
    ------
    InputError
        At a non-finite loss: the step, the checkpoint kept (or that none was), what to do.
    """
    begin = replace(resume, heights=resume.heights.to(device)) if resume is not None else start()
    try:
        return design(begin, checkpoint_every=checkpoint_every, on_checkpoint=save, progress=progress)
    except LossNotFinite as e:
        kept = (f"{kept_as}@latest (step {e.checkpoint.step}) is kept" if e.checkpoint
                else "no checkpoint was stored")
        raise InputError(f"{who} stopped: {what} is not finite at step {e.step}; "
                         + (advice or f"{kept}; resume with --set resume=latest and a smaller lr")) from None
