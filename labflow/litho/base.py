"""What every lithography model shares: layout heights in, predicted heights out, on integer grids."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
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


def upsample_ratio(input_pitch: Sequence[float], output_pitch: Sequence[float],
                   where: str = "dataset") -> int:
    """The integer r = input pitch / output pitch, the same on both axes, one of :data:`UPSAMPLE_RATIOS`.

    Parameters
    ----------
    input_pitch, output_pitch : sequence of float
        ``(dy, dx)`` of the model's input and output grids, metres.
    where : str
        What the pitches belong to, for messages.

    Raises
    ------
    InputError
        Naming both pitches, when the ratio is not one allowed integer.
    """
    ratios = [a / b for a, b in zip(input_pitch, output_pitch)]
    r = round(ratios[0])
    if any(abs(q - r) > 1e-6 * r for q in ratios) or r not in UPSAMPLE_RATIOS:
        raise InputError(f"{where}: input pitch {list(input_pitch)} m / output pitch {list(output_pitch)} m "
                         f"= {[f'{q:.4g}' for q in ratios]} is not one integer ratio in {UPSAMPLE_RATIOS} on "
                         f"both axes; rebuild the dataset with output pitch = input pitch / r")
    return r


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

    def predict_array(self, layout: Any, out: Any = None, tile: int = 256, executor: Any = None) -> Any:
        """Predict over a 2-D layout of any size tile by tile, without gradients; equals the untiled result.

        Parameters
        ----------
        layout : array_like
            (H, W) layout heights, metres; numpy array, memmap or h5py dataset, read a window at a time.
        out : array_like, optional
            Writable (scale·H, scale·W) destination (e.g. a chunked h5py dataset); float32 numpy if omitted.
        tile : int
            Core tile side, input pixels.
        executor : optional
            As for :func:`labflow.optics.tiling.tile_map`.

        Returns
        -------
        array_like
            ``out``, filled with predicted heights in metres.
        """
        from labflow.optics.tiling import tile_map

        return tile_map(self._predict_block, layout, out, tile, self.receptive_field // 2, self.scale,
                        "inside", executor)

    def _predict_block(self, block: Any, tile: Any) -> Any:
        with torch.no_grad():
            return self(torch.as_tensor(block, dtype=torch.float32)[None, None])[0, 0].numpy()

    def forward_tiled(self, layout: torch.Tensor, tile: int = 256,
                      use_checkpoint: bool = True) -> torch.Tensor:
        """Differentiable tiled forward pass: the same values and gradients as ``self(layout)``.

        Parameters
        ----------
        layout : torch.Tensor
            (B, 1, H, W) layout heights, metres (may require grad).
        tile : int
            Core tile side, input pixels.
        use_checkpoint : bool
            Recompute each tile's activations in the backward pass instead of storing them.

        Returns
        -------
        torch.Tensor
            (B, 1, scale·H, scale·W) predicted heights, metres.
        """
        from labflow.optics.tiling import tile_forward

        return tile_forward(self, layout, tile, self.receptive_field // 2, self.scale, use_checkpoint)

    @property
    @abstractmethod
    def receptive_field(self) -> int:
        """Width (odd) of the input window, in input pixels, that one output pixel depends on."""

    @property
    @abstractmethod
    def config(self) -> dict[str, Any]:
        """Constructor arguments plus ``name``: ``build_model(**config)`` rebuilds the architecture."""
