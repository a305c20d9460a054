"""How a litho model is trained: the options of :func:`labflow.litho.train.train`, checked when made.

Kept apart from the training loop (which needs torch) so that the ``litho.train`` recipe's
``Params``, which derive from :class:`TrainConfig`, import nothing heavy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, ClassVar

from labflow.choices import Augment, TrainLoss
from labflow.errors import InputError
from labflow.validate import FRACTION, LENGTH, POSITIVE, Range, check_fields


@dataclass(frozen=True)
class TrainConfig:
    """How to train; every field is checked by :mod:`labflow.validate` when the object is made.

    Attributes
    ----------
    crop : int
        Side of the random layout crops, input pixels (AFM crops are ``scale`` times larger).
    batch : int
        Crops per Adam step.
    steps_per_epoch : int
        Adam steps between validations.
    max_epochs : int
        Upper bound on epochs.
    patience : int
        Stop after this many epochs without a lower validation loss.
    lr : float
        Adam learning rate.
    loss : {"mse", "huber"}
        Training and validation loss.
    huber_delta : float
        Huber transition, metres.
    augment : {"none", "flips", "dihedral"}
        Random symmetry applied to each (layout, AFM) crop pair: none; a mirror in x and/or y
        (keeps the writer's axes, so an axis-aligned anisotropy survives); or any of the 8
        rotations and mirrors of the square (also swaps x and y: only for an isotropic process).
    piston_free : bool
        Remove each crop's (and each validation tile's) mean residual before the loss, so only
        the shape is fitted; after training, the one constant offset that best fits the training
        tiles is added to the model. For AFM heights without an absolute zero (each scan levelled
        and offset on its own), where the per-scan offset is noise the model cannot predict.
    val_fraction : float
        Fraction of the scans (not crops) held out for validation: early stopping picks the epoch
        on them, so their error is biased low.
    test_fraction : float
        Fraction of the scans held out as a test set that neither trains the model nor picks its
        epoch; the errors to report. 0 holds out none; ``val_fraction + test_fraction < 1``.
    seed : int
        Seeds the model initialisation, the split and the crops.
    unit : float
        Residuals are divided by this (metres) before the loss.
    """

    crop: int = 64
    batch: int = 8
    steps_per_epoch: int = 50
    max_epochs: int = 40
    patience: int = 5
    lr: Annotated[float, POSITIVE] = 1e-3
    loss: TrainLoss = "mse"
    huber_delta: Annotated[float, LENGTH] = 50e-9
    augment: Augment = "none"
    piston_free: bool = False
    val_fraction: Annotated[float, FRACTION] = 0.2
    test_fraction: Annotated[float, Range(0, 1, hi_open=True)] = 0.0
    seed: int = 0
    unit: Annotated[float, LENGTH] = 1e-6

    owner: ClassVar[str] = "training config"

    def __post_init__(self) -> None:
        check_fields(self, self.owner)
        if self.val_fraction + self.test_fraction >= 1:
            raise InputError(f"{self.owner}: val_fraction {self.val_fraction} + test_fraction "
                             f"{self.test_fraction} must be < 1, leaving scans to train on")
