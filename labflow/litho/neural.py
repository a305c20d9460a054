"""The neural lithography model of supplement Table S1 and the two conventional baselines of Table S2.

Table S2 compares four ways to model fabrication: *conventional* (the design taken as fabricated,
on its own 2 µm grid), *nearest upsample* (the design repeated onto the fine simulation grid),
the physical model of Xu et al. 2025 (:mod:`labflow.litho.physical`) and the neural model here.
"""

from __future__ import annotations

from typing import Annotated, Any

import torch
from torch import nn

from labflow.litho.base import LithoModel, Ratio, model_options, upsample_nearest
from labflow.validate import Length, Range


class Conventional(LithoModel):
    """The design is what gets fabricated, on the design grid itself (scale 1)."""

    name = "conventional"

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """Return the layout unchanged, metres."""
        return x

    @property
    def receptive_field(self) -> int:
        """One pixel."""
        return 1

    @property
    def config(self) -> dict[str, Any]:
        """``{"name": "conventional"}``."""
        return {"name": self.name}


class NearestUpsample(LithoModel):
    """The design repeated onto the simulation grid: each pixel becomes a (factor·r)² block.

    Parameters
    ----------
    r : int
        Upsample ratio from the 1 µm litho-input grid to the simulation grid, one of 1, 2, 4, 8, 10.
    factor : int
        Integer ratio of the design pitch to the litho-input pitch (2 for a 2 µm design).
    """

    name = "nearest"

    @model_options
    def __init__(self, r: Ratio = 8, factor: int = 1) -> None:
        super().__init__()
        self.r, self.factor = r, factor
        self.scale = self.r * self.factor

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """Nearest-neighbour upsampled layout, metres."""
        return upsample_nearest(x, self.scale)

    @property
    def receptive_field(self) -> int:
        """One pixel."""
        return 1

    @property
    def config(self) -> dict[str, Any]:
        """Registry name, ``r`` and ``factor``."""
        return {"name": self.name, "r": self.r, "factor": self.factor}


class NeuralLitho(LithoModel):
    """Table S1: a residual CNN on the 1 µm grid whose PixelShuffle output is r times finer.

    Layers: 3×3 conv + ReLU to ``f0`` features; ``n_blocks`` residual blocks (3×3 conv + ReLU,
    then add the block input; the add is skipped only in a first block whose ``fi`` differs from
    ``f0``); 1×1 projection to r² channels; global skip adding the input to each of the r²
    channels (so the model starts near the nearest-upsampled layout); PixelShuffle(r).

    Parameters
    ----------
    f0 : int
        Features of the initial 3×3 convolution (paper default 100).
    fi : int
        Features of each residual block (paper default 100).
    n_blocks : int
        Number of residual blocks N (paper default 2).
    r : int
        Upsample ratio, one of 1, 2, 4, 8, 10.
    factor : int
        Integer ratio of the design pitch to the 1 µm input pitch; the layout is nearest-upsampled
        by it before the network.
    height_scale : float
        Heights are divided by this (metres) inside the network and multiplied back after, so the
        weights work on order-one numbers.
    """

    name = "neural"

    @model_options
    def __init__(
        self,
        f0: int = 100,
        fi: int = 100,
        n_blocks: Annotated[int, Range(0)] = 2,
        r: Ratio = 8,
        factor: int = 1,
        height_scale: Length = 1e-6,
    ) -> None:
        super().__init__()
        self.f0, self.fi, self.n_blocks, self.r, self.factor = f0, fi, n_blocks, r, factor
        self.height_scale = height_scale
        self.scale = self.r * self.factor
        self.head = nn.Conv2d(1, f0, 3, padding=1)
        widths = [f0] + [fi] * n_blocks
        self.blocks = nn.ModuleList(nn.Conv2d(a, b, 3, padding=1) for a, b in zip(widths, widths[1:]))
        self.project = nn.Conv2d(widths[-1], self.r**2, 1)
        self.shuffle = nn.PixelShuffle(self.r)

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """Predicted heights on the r× grid, metres."""
        x = upsample_nearest(x, self.factor) / self.height_scale
        features = torch.relu(self.head(x))
        for block in self.blocks:
            out = torch.relu(block(features))
            features = out + features if out.shape == features.shape else out
        return self.shuffle(self.project(features) + x) * self.height_scale

    def shift_heights(self, offset: float) -> None:
        """Add ``offset`` metres to every output through the projection bias."""
        bias = self.project.bias
        if bias is None:  # __init__ builds the projection with one
            raise RuntimeError("the projection has no bias, so its heights cannot be shifted")
        with torch.no_grad():
            bias += offset / self.height_scale

    @property
    def receptive_field(self) -> int:
        """``2·ceil((N + 1) / factor) + 1``: N + 1 stacked 3×3 convolutions on the input grid."""
        return 2 * -(-(self.n_blocks + 1) // self.factor) + 1

    @property
    def config(self) -> dict[str, Any]:
        """Registry name and constructor arguments."""
        keys = ("f0", "fi", "n_blocks", "r", "factor", "height_scale")
        return {"name": self.name} | {k: getattr(self, k) for k in keys}
