"""The design objectives on row slabs: a hologram's B.2 loss and a lens's PSF stack, each rank its rows.

Each rank holds the rows :attr:`SlabLayout.rows` of the design heights (design grid). They are
fabricated as in :meth:`labflow.design.forward.DesignForward.fabricate` — nearest writer level,
nearest upsample to the litho model's input grid, the model on the slab with a halo of the
neighbours' rows (:func:`~labflow.distributed.litho.predict_slab`), the NIL polarity — then
propagated by the sharded propagators (:mod:`labflow.distributed.propagation`). Every figure the
loss needs from the whole field is a sum over ranks (:func:`~labflow.distributed.exchange.sum_replicated`);
a sum that is then combined with this rank's rows again (B.2's optimal scale α) goes through
:func:`~labflow.distributed.exchange.replicate`, so its gradient is summed over the ranks it reached.
The loss is the same number on every rank and each rank's backward pass gives the gradient of its own
rows: Adam, elementwise, then updates each rank's slab as one process would update the whole.

What differs from one process is only the order of float additions (row FFTs, an exchange, column
FFTs; sums per slab, then over ranks), so results agree to float rounding, not bit for bit.
"""

from __future__ import annotations

import torch
import torch.distributed as dist

from labflow.design.forward import DesignForward, quantise
from labflow.design.imaging import ImagingForward
from labflow.design.losses import BroadbandLoss, broadband_loss
from labflow.distributed.exchange import replicate, sum_replicated
from labflow.distributed.layout import SlabLayout
from labflow.distributed.litho import predict_slab
from labflow.distributed.propagation import angular_spectrum, fraunhofer
from labflow.errors import InputError
from labflow.litho.base import upsample_nearest
from labflow.optics.grid import Grid
from labflow.optics.thin_element import Polarity, transmission


def fabricate_slab(forward: DesignForward, heights: torch.Tensor, layout: SlabLayout) -> torch.Tensor:
    """This rank's rows of ``forward.fabricate(heights)``: the relief on the simulation grid, metres.

    Parameters
    ----------
    forward : DesignForward
        The forward model (levels, litho model, polarity).
    heights : torch.Tensor
        This rank's rows ``(rows_i, W)`` of the design heights, metres (may require grad).
    layout : SlabLayout
        The row split of the design grid.

    Returns
    -------
    torch.Tensor
        ``(ratio·rows_i, ratio·W)``; for the master the reference depth is the deepest point of the
        whole surface (a maximum over ranks), as one process takes it.
    """
    layout.require_slab(heights, "design heights slab")
    x = heights if forward.levels is None else quantise(heights, forward.levels)
    x = upsample_nearest(x[None, None], forward.factor)[0, 0]
    model = forward.litho.model.to(device=x.device, dtype=x.dtype)
    design = layout.grid
    litho_grid = Grid.centered((design.shape[0] * forward.factor, design.shape[1] * forward.factor),
                               forward.litho.input_pitch)
    depth = predict_slab(model, x, layout.scaled(forward.factor, litho_grid), forward.tile,
                         use_checkpoint=x.requires_grad)
    if forward.polarity is Polarity.REPLICA:
        return depth
    deepest = depth.detach().max().clone()
    if layout.world > 1:
        dist.all_reduce(deepest, op=dist.ReduceOp.MAX, group=layout.group)
    return deepest - depth


def _sum(x: torch.Tensor, layout: SlabLayout) -> torch.Tensor:
    """``x`` summed over its last two axes and over the ranks (on every rank)."""
    return sum_replicated(x.sum(dim=(-2, -1)), layout)


class ShardedHologram:
    """A far-field hologram's intensity on its target window, and B.2's loss and PSNR, from row slabs.

    Parameters
    ----------
    forward : DesignForward
        The forward model; its propagation must be ``"fraunhofer"`` (the sharded far field).
    layout : SlabLayout
        The row split of the design grid (design pixels).
    target : torch.Tensor
        ``(h, w)`` target intensity, the whole image on every rank (it is the size of the window).
    beta, eps : float
        B.2's energy weight β and ε.
    """

    def __init__(self, forward: DesignForward, layout: SlabLayout, target: torch.Tensor, beta: float,
                 eps: float) -> None:
        if forward.propagation != "fraunhofer":
            raise InputError(f"a sharded hologram propagates to the far field (propagation = 'fraunhofer'); "
                             f"got {forward.propagation!r}: run it in one process")
        if not beta > 0:
            raise InputError(f"the B.2 energy weight β must be > 0; got {beta}")
        self.forward, self.layout, self.beta, self.eps = forward, layout, float(beta), float(eps)
        self.target = target
        grid = forward.simulation_grid(layout.grid.shape)
        self.sim = layout.scaled(forward.ratio, grid)
        out = forward.output_grid(layout.grid.shape)
        h, w = target.shape[-2:]
        if h > out.shape[0] or w > out.shape[1]:
            raise InputError(f"target {tuple(target.shape)} does not fit the {out.shape} far field of a "
                             f"{layout.grid.shape} design at ratio {forward.ratio}")
        self.window = (out.shape[0] // 2 - h // 2, out.shape[1] // 2 - w // 2, h, w)
        rows = self.sim.rows
        self.lo, self.hi = max(rows.start, self.window[0]), min(rows.stop, self.window[0] + h)
        self.hi = max(self.lo, self.hi)
        incident = grid.shape[0] * grid.shape[1] * grid.pitch[0] * grid.pitch[1]
        self.scale = out.pitch[0] * out.pitch[1] * h * w / incident

    def intensity_rows(self, heights: torch.Tensor) -> torch.Tensor:
        """This rank's rows of :meth:`DesignForward.intensity` on the target window, ``(1, rows, w)``.

        The rows are the window rows ``[lo - cy, hi - cy)`` (:attr:`lo`, :attr:`hi`); none where the
        rank's slab misses the window.
        """
        relief = fabricate_slab(self.forward, heights, self.layout)
        real = relief.dtype
        lam = self.forward.wavelengths.to(relief.device)
        t = transmission(relief, lam, self.forward.material,
                         dtype=torch.complex128 if real == torch.float64 else torch.complex64)
        u, _ = fraunhofer(t, self.sim, lam, self.forward.distance)
        cy, cx, _, w = self.window
        start = self.sim.rows.start
        return u[..., self.lo - start:self.hi - start, cx:cx + w].abs() ** 2 * self.scale

    def _target_rows(self, dtype: torch.dtype) -> torch.Tensor:
        cy = self.window[0]
        return self.target.to(dtype)[self.lo - cy:self.hi - cy][None]

    def objective(self, heights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """B.2's loss and the PSNR (dB) of the design, as :func:`labflow.design.hologram._objective`.

        Both are the same on every rank; the loss is differentiable in this rank's heights.
        """
        i = self.intensity_rows(heights)
        t = self._target_rows(i.dtype).expand_as(i)
        whole = self.target.to(i.dtype)
        h, w = self.window[2:]
        alpha = replicate(_sum(i * t, self.layout) / (_sum(i**2, self.layout) + self.eps), self.layout)
        si_mse = _sum((alpha[..., None, None] * i - t) ** 2, self.layout) / ((whole**2).sum() + self.eps)
        energy = 1 - _sum(i, self.layout) / (h * w) + self.eps
        loss = (si_mse + self.beta * energy).mean()
        with torch.no_grad():
            d = i.detach()
            peak = whole.amax()
            if not peak > 0:
                raise InputError("PSNR needs a target with a positive peak; this one is all zero or negative")
            tp = t / peak
            a = _sum(d * tp, self.layout) / (_sum(d**2, self.layout) + self.eps)
            mse = _sum((a[..., None, None] * d - tp) ** 2, self.layout) / (h * w)
            quality = (10 * torch.log10(1 / mse.clamp_min(torch.finfo(mse.dtype).tiny))).mean()
        return loss, quality

    def intensity(self, heights: torch.Tensor) -> torch.Tensor:
        """The whole ``(1, h, w)`` window intensity on every rank (a target-sized image), no gradient."""
        with torch.no_grad():
            rows = self.intensity_rows(heights)
            cy, _, h, w = self.window
            whole = rows.new_zeros(rows.shape[:-2] + (h, w))
            whole[..., self.lo - cy:self.hi - cy, :] = rows
            return sum_replicated(whole, self.layout)


class ShardedImaging:
    """A lens's PSF stack on the sensor (:meth:`ImagingForward.psf`) and B.3's loss, from row slabs.

    Parameters
    ----------
    forward : ImagingForward
        The lens, spectrum, sensor and litho model.
    layout : SlabLayout
        The row split of the design grid (``forward.design_shape``).
    """

    def __init__(self, forward: ImagingForward, layout: SlabLayout) -> None:
        if layout.grid.shape != forward.design_shape:
            raise InputError(f"a {layout.grid.shape} layout does not split the {forward.design_shape} design")
        self.forward, self.layout = forward, layout
        self.sim = layout.scaled(forward.forward.ratio, forward.grid)
        self.mask = forward.aperture_rows(self.sim.rows)
        self.inside = forward.aperture_pixels

    def psf(self, heights: torch.Tensor) -> torch.Tensor:
        """``(C, m, m)`` PSF stack, the same on every rank (each rank adds its rows' power)."""
        f = self.forward
        relief = fabricate_slab(f.forward, heights, self.layout)
        real = relief.dtype
        cdtype = torch.complex128 if real == torch.float64 else torch.complex64
        if self.mask.device != relief.device:
            self.mask = self.mask.to(relief.device)
        outside = ~self.mask
        a, b = f.sensor_rows
        s = f.sensor_weights.to(relief.device, real)
        start = self.sim.rows.start
        lo, hi = max(a, start), min(b, self.sim.rows.stop)
        hi = max(lo, hi)
        lam = f.forward.wavelengths.to(relief.device)
        per_wavelength = []
        for k in range(len(lam)):
            t = transmission(relief, lam[k], f.forward.material, dtype=cdtype).masked_fill(outside, 0)
            u = angular_spectrum(t, self.sim, lam[k], f.lens.focal_length, padding=f.padding, check=False)
            power = u[..., lo - start:hi - start, a:b].abs() ** 2
            per_wavelength.append(sum_replicated(s[:, lo - a:hi - a] @ power @ s.T, self.layout))
        stack = torch.stack(per_wavelength) / self.inside.to(relief.device, real)
        return torch.einsum("cw,whx->chx", f.spectrum.matrix(real).to(relief.device), stack)

    def loss(self, heights: torch.Tensor, target: torch.Tensor, eps: float) -> BroadbandLoss:
        """B.3's terms of the PSF stack against ``target`` (C, m, m), as :meth:`ImagingForward.loss`."""
        psf = self.psf(heights)
        return broadband_loss(psf, target.to(psf.device, psf.dtype), eps=eps)
