"""A physical lithography model: Gaussian proximity blur and a monotone contrast curve.

This is the kind of model Xu et al. 2025 design through (Table S2's "physical" column): the
written dose spreads by a Gaussian point-spread function and the resist responds through a monotone
curve. With the curve left at its identity start it is exactly their linear blur model. All of its
parameters are differentiable and fitted by gradient descent (:func:`fit_physical`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import torch
import torch.nn.functional as F
from torch import nn

from labflow.errors import InputError
from labflow.litho.base import LithoModel, Ratio, model_options, upsample_nearest
from labflow.validate import POSITIVE, Length, Pitch, Range, checked

Order = Literal["blur_then_curve", "curve_then_blur"]


class MonotoneCurve(nn.Module):
    """A non-decreasing piecewise-linear curve y(x) with equally spaced knots on [0, x_max].

    Knot values are an offset plus a cumulative sum of softplus increments, so every parameter
    setting is monotone; outside [0, x_max] the curve is flat. A dead zone is a run of near-zero
    increments at the low end, saturation a run at the high end.

    Parameters
    ----------
    n_knots : int
        Number of knots (>= 2).
    x_max : float
        Input value of the last knot (the layout's full scale, in layout units, e.g. metres).
    y_max : float, optional
        Output full scale, metres; the knot values are learnt in units of it. Defaults to
        ``x_max`` (layout heights in, heights out).
    values : sequence of float, optional
        Non-decreasing starting knot values, metres; defaults to the identity line
        ``y = x · y_max / x_max``.
    """

    @checked(lambda curve: "monotone curve")
    def __init__(
        self,
        n_knots: Annotated[int, Range(2)] = 16,
        x_max: Annotated[float, POSITIVE] = 1e-6,
        y_max: Length | None = None,
        values: Sequence[float] | torch.Tensor | None = None,
    ) -> None:
        super().__init__()
        self.n_knots = n_knots
        self.x_max, self.y_max = x_max, x_max if y_max is None else y_max
        self.offset = nn.Parameter(torch.zeros(1))
        self.raw_steps = nn.Parameter(torch.zeros(n_knots - 1))
        self.set_values(torch.linspace(0, self.y_max, n_knots) if values is None else values)

    def set_values(self, values: Sequence[float] | torch.Tensor) -> None:
        """Set the knot values (metres, non-decreasing; equal neighbours become 1e-6·y_max apart)."""
        v = torch.as_tensor(values, dtype=torch.float64) / self.y_max
        if v.shape != (self.n_knots,) or bool((v.diff() < 0).any()):
            raise InputError(f"curve values must be {self.n_knots} non-decreasing numbers; got {v.tolist()}")
        with torch.no_grad():
            self.offset.copy_(v[:1])
            self.raw_steps.copy_(torch.log(torch.expm1(v.diff().clamp_min(1e-6))))

    def knot_values(self) -> torch.Tensor:
        """(n_knots,) knot values, metres."""
        steps = F.softplus(self.raw_steps)
        return self.y_max * (self.offset + torch.cat([steps.new_zeros(1), steps.cumsum(0)]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Curve value at each element of ``x`` (layout units), metres."""
        t = (x / self.x_max).clamp(0, 1) * (self.n_knots - 1)
        i = t.detach().floor().clamp(max=self.n_knots - 2).long()
        v = self.knot_values().to(x.dtype)
        lo = v[i]
        return lo + (t - i) * (v[i + 1] - lo)


class GaussianBlur(nn.Module):
    """Separable, possibly anisotropic Gaussian blur with learnable widths.

    Parameters
    ----------
    sigma : float or (float, float)
        Standard deviation, metres; a pair is (σy, σx).
    pitch : float
        Pixel pitch of the grid it blurs, metres.
    truncate : float
        Kernel half-width in units of σ.

    Notes
    -----
    Edges are extended by replication (the surroundings continue the border), and the kernel is
    normalised to sum to one, so flat regions keep their height.
    """

    @checked(lambda blur: "Gaussian blur")
    def __init__(self, sigma: Length | tuple[Length, Length], pitch: Pitch,
                 truncate: Annotated[float, POSITIVE] = 4.0) -> None:
        super().__init__()
        sy, sx = (sigma, sigma) if isinstance(sigma, float) else sigma
        self.pitch, self.truncate = pitch, truncate
        self.log_sigma = nn.Parameter(torch.tensor([math.log(sy / pitch), math.log(sx / pitch)]))

    @property
    def sigma(self) -> tuple[float, float]:
        """Current (σy, σx), metres."""
        sy, sx = (self.log_sigma.detach().exp() * self.pitch).tolist()
        return sy, sx

    @property
    def radii(self) -> tuple[int, int]:
        """Kernel half-widths (y, x) in pixels."""
        ry, rx = (math.ceil(self.truncate * s / self.pitch) for s in self.sigma)
        return ry, rx

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Blurred (B, 1, H, W) tensor, same shape."""
        sigma = self.log_sigma.exp().to(x.dtype)
        ry, rx = self.radii
        out = F.pad(x, (rx, rx, ry, ry), mode="replicate")
        for axis, radius in ((0, ry), (1, rx)):
            offsets = torch.arange(-radius, radius + 1, dtype=x.dtype, device=x.device)
            kernel = torch.exp(-0.5 * (offsets / sigma[axis]) ** 2)
            kernel = kernel / kernel.sum()
            out = F.conv2d(out, kernel.view(1, 1, -1, 1) if axis == 0 else kernel.view(1, 1, 1, -1))
        return out


class PhysicalLitho(LithoModel):
    """Layout → nearest upsample → Gaussian proximity blur and monotone contrast curve → height.

    Parameters
    ----------
    sigma : float or (float, float)
        Blur σ (or (σy, σx)), metres.
    pitch : float
        Pitch of the layout passed to :meth:`forward`, metres; the blur runs on the output grid of
        pitch ``pitch / (factor · r)``.
    r : int
        Upsample ratio from the litho-input grid to the simulation grid, one of 1, 2, 4, 8, 10.
    factor : int
        Integer ratio of the design pitch to the litho-input pitch.
    order : {"blur_then_curve", "curve_then_blur"}
        Blur the dose then apply the resist curve (dose blur, the usual physics), or the reverse
        (a blurred height profile).
    n_knots : int
        Knots of the :class:`MonotoneCurve`.
    x_max, y_max : float, optional
        Full scales of the layout input and of the output height (see :class:`MonotoneCurve`).
    truncate : float
        Blur kernel half-width in σ.
    """

    name = "physical"

    @model_options
    def __init__(
        self,
        sigma: Length | tuple[Length, Length] = 1e-6,
        pitch: Pitch = 1e-6,
        r: Ratio = 8,
        factor: int = 1,
        order: Order = "blur_then_curve",
        n_knots: Annotated[int, Range(2)] = 16,
        x_max: Annotated[float, POSITIVE] = 1e-6,
        y_max: Length | None = None,
        truncate: Annotated[float, POSITIVE] = 4.0,
    ) -> None:
        super().__init__()
        self.r, self.factor = r, factor
        self.scale = self.r * self.factor
        self.pitch, self.order = float(pitch), order
        self.blur = GaussianBlur(sigma, self.pitch / self.scale, truncate)
        self.curve = MonotoneCurve(n_knots, x_max, y_max)

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """Predicted heights on the scale× grid, metres."""
        if self.order == "curve_then_blur":
            return self.blur(upsample_nearest(self.curve(x), self.scale))
        return self.curve(self.blur(upsample_nearest(x, self.scale)))

    def shift_heights(self, offset: float) -> None:
        """Add ``offset`` metres to every output through the curve's offset (the blur keeps constants)."""
        with torch.no_grad():
            self.curve.offset.add_(offset / self.curve.y_max)

    @property
    def receptive_field(self) -> int:
        """``2·ceil(kernel radius / scale) + 1`` input pixels, from the current blur σ."""
        return 2 * -(-max(self.blur.radii) // self.scale) + 1

    @property
    def config(self) -> dict[str, Any]:
        """Registry name and constructor arguments (``sigma`` at its current value)."""
        return {
            "name": self.name,
            "sigma": self.blur.sigma,
            "pitch": self.pitch,
            "r": self.r,
            "factor": self.factor,
            "order": self.order,
            "n_knots": self.curve.n_knots,
            "x_max": self.curve.x_max,
            "y_max": self.curve.y_max,
            "truncate": self.blur.truncate,
        }


@dataclass(frozen=True)
class FitHistory:
    """Loss per Adam step (in units of ``unit``², MSE) of :func:`fit_physical`."""

    losses: list[float]
    unit: float

    @property
    def final_rmse(self) -> float:
        """Root-mean-square error after the last step, metres."""
        return math.sqrt(self.losses[-1]) * self.unit


def fit_physical(
    model: LithoModel,
    layouts: torch.Tensor,
    heights: torch.Tensor,
    *,
    steps: int = 300,
    lr: float = 0.03,
    unit: float = 1e-6,
) -> FitHistory:
    """Fit a model's parameters to full-batch data by Adam on the mean squared error.

    Parameters
    ----------
    model : LithoModel
        Model to fit in place (typically :class:`PhysicalLitho`, few parameters).
    layouts : torch.Tensor
        (B, 1, H, W) layouts, metres (or the model's layout units).
    heights : torch.Tensor
        (B, 1, s·H, s·W) measured heights, metres, s = ``model.scale``.
    steps : int
        Adam steps.
    lr : float
        Adam learning rate.
    unit : float
        Residuals are divided by this (metres) so the loss is of order one.

    Returns
    -------
    FitHistory
    """
    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    losses = []
    for _ in range(steps):
        optimiser.zero_grad()
        loss = torch.mean(((model(layouts) - heights) / unit) ** 2)
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    with torch.no_grad():
        losses.append(torch.mean(((model(layouts) - heights) / unit) ** 2).item())
    return FitHistory(losses, unit)
