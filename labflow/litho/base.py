"""What every lithography model shares: layout heights in, predicted heights out, on integer grids."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Annotated, Any

import torch
import torch.nn.functional as F

from labflow.errors import InputError
from labflow.validate import OneOf, checked

UPSAMPLE_RATIOS: tuple[int, ...] = (1, 2, 4, 8, 10)
"""Upsample ratios r from the litho-input grid to the simulation grid (input pitch / r)."""
Ratio = Annotated[int, OneOf(UPSAMPLE_RATIOS)]

model_options = checked(lambda model: f"litho model {model.name!r}")
"""Decorator of a model's ``__init__``: its arguments are checked against its type hints."""


def upsample_nearest(x: torch.Tensor, factor: int) -> torch.Tensor:
    """Repeat each pixel of a (B, C, H, W) tensor ``factor`` times along both axes."""
    return x if factor == 1 else F.interpolate(x, scale_factor=factor, mode="nearest")


class LithoModel(torch.nn.Module, ABC):
    """A lithography model: design-layout heights → fabricated heights on a finer grid.

    Subclasses set :attr:`name`, :attr:`scale` and implement :meth:`predict`, the
    :attr:`receptive_field` and :attr:`config` properties.

    Attributes
    ----------
    name : str
        Registry name.
    scale : int
        Output pixels per input pixel along each axis.
    """

    name: str = ""
    scale: int = 1

    @model_options
    def __init__(self) -> None:
        super().__init__()

    def forward(self, layout_heights: torch.Tensor) -> torch.Tensor:
        """Predict fabricated heights.

        Parameters
        ----------
        layout_heights : torch.Tensor
            (B, 1, H, W) designed heights on the layout grid, metres.

        Returns
        -------
        torch.Tensor
            (B, 1, scale·H, scale·W) predicted heights, metres.
        """
        if layout_heights.ndim != 4 or layout_heights.shape[1] != 1:
            raise InputError(
                f"litho model '{self.name}' takes a (B, 1, H, W) layout; "
                f"got shape {tuple(layout_heights.shape)}"
            )
        return self.predict(layout_heights)

    @abstractmethod
    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """The model proper, on a validated (B, 1, H, W) tensor in metres."""

    def shift_heights(self, offset: float) -> None:
        """Add a constant ``offset`` (metres) to every predicted height, in place.

        Models with learnt parameters implement it through their own offset term; the fixed
        models have none to shift.
        """
        raise InputError(f"litho model '{self.name}' has no height offset to shift")

    @property
    @abstractmethod
    def receptive_field(self) -> int:
        """Width (odd) of the input window, in input pixels, that one output pixel depends on."""

    @property
    @abstractmethod
    def config(self) -> dict[str, Any]:
        """Constructor arguments plus ``name``: ``build_model(**config)`` rebuilds the architecture."""
