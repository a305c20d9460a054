"""The forward model of a design: what intensity the DOE that a height map *fabricates* produces.

    design heights (design pitch, e.g. 2 µm; the depth to write = the NIL replica's height)
      → nearest writer level (straight-through gradient)        :func:`quantise`
      → nearest upsample to the litho model's input pitch (1 µm)
      → litho model (conventional, nearest, physical or neural; r)  → fabricated depth at the
        simulation pitch (input pitch / r, e.g. 250 nm), tiled with checkpointed gradients
      → NIL polarity (the replica is the master's depth; the master's relief is its negative)
      → phase 2π (n(λ) − 1) h / λ through the material's dispersion
      → propagation: Fraunhofer or single-FFT Fresnel to the hologram plane, BL-ASM to a focal plane
      → intensity, relative to the incident power (see :meth:`DesignForward.intensity`).

Every step is differentiable in the design heights; lengths are metres throughout.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np
import torch

from labflow.errors import InputError, SamplingError
from labflow.litho.base import LithoModel, upsample_nearest
from labflow.optics.grid import Grid, integer_ratio
from labflow.optics.materials import Material
from labflow.optics.propagation import angular_spectrum, fraunhofer, fresnel_output_grid, fresnel_single_fft
from labflow.optics.thin_element import Polarity, relief_height, transmission

Propagation = Literal["fraunhofer", "fresnel", "asm"]


# ------------------------------------------------------------------------------------- quantisation


def linear_levels(n_levels: int, level_height: float) -> torch.Tensor:
    """Depths of a writer with linear levels: ``k · level_height`` for ``k = 0 .. n_levels − 1``, metres."""
    if n_levels < 2 or not level_height > 0:
        raise InputError(f"a writer needs >= 2 levels of a positive height; got {n_levels} levels of "
                         f"{level_height} m")
    return torch.arange(n_levels, dtype=torch.float64) * level_height


def curve_levels(curve) -> torch.Tensor:
    """Depths (metres) the writer can reach through a measured contrast curve, increasing.

    Parameters
    ----------
    curve : labflow.litho.contrast_curve.ContrastCurve
        The fitted gray → depth curve; only its invertible levels (inside the calibrated range,
        each deeper than the last) are used, so every level is one the lab measured.
    """
    if not curve:
        raise InputError(f"the contrast curve cannot give a level table: {curve.message}")
    return torch.as_tensor(np.asarray(curve.forward(curve.invertible_levels), np.float64))


def writable_levels(max_height: float, curve=None, n_levels: int = 1024, level_height: float = 0.0,
                    curve_name: str = "the contrast curve") -> torch.Tensor:
    """Depths (m, float64, increasing) the writer can write up to ``max_height``.

    Parameters
    ----------
    max_height : float
        The design's height range, metres; deeper levels are left out.
    curve : labflow.litho.contrast_curve.ContrastCurve, optional
        A measured contrast curve: its invertible levels (:func:`curve_levels`).
    n_levels, level_height : int, float
        Without a curve: ``n_levels`` linear levels of ``level_height`` metres (0: ``max_height /
        (n_levels − 1)``, so the top level is ``max_height``).
    curve_name : str
        What the curve is, for messages.

    Raises
    ------
    InputError
        If fewer than 2 levels lie within ``max_height``.
    """
    if curve is not None:
        table, where = curve_levels(curve), curve_name
    else:
        step = level_height or max_height / (n_levels - 1 if n_levels > 1 else 1)
        table, where = linear_levels(n_levels, step), f"{n_levels} levels of {step:.4g} m"
    table = table[table <= max_height * (1 + 1e-9)]
    if len(table) < 2:
        raise InputError(f"{where} gives fewer than 2 levels up to the {max_height:.4g} m height range; "
                         f"raise max_height_m or use finer levels")
    return table.to(torch.float64)


class _NearestLevel(torch.autograd.Function):
    """Nearest entry of a sorted level table; the gradient passes straight through."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, table: torch.Tensor) -> torch.Tensor:  # noqa: D102
        t = table.to(x.dtype)
        upper = torch.searchsorted(t, x.detach().contiguous()).clamp(1, len(t) - 1)
        lo, hi = t[upper - 1], t[upper]
        return torch.where((x - lo).abs() <= (hi - x).abs(), lo, hi)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:  # noqa: D102
        return grad, None


def quantise(heights: torch.Tensor, levels: torch.Tensor) -> torch.Tensor:
    """Each height replaced by its nearest writer level, with a straight-through gradient.

    The forward value is exactly an entry of ``levels`` (heights outside the table go to its
    end levels); the backward pass is the identity (Bengio et al. 2013's straight-through
    estimator), so the optimiser sees the gradient at the quantised design.

    Parameters
    ----------
    heights : torch.Tensor
        Heights (depths to write), metres, any shape.
    levels : torch.Tensor
        (L,) increasing level depths, metres, L >= 2 (:func:`linear_levels`, :func:`curve_levels`).
    """
    if levels.ndim != 1 or len(levels) < 2 or bool((levels.diff() <= 0).any()):
        raise InputError(f"the level table must be >= 2 strictly increasing depths; got shape "
                         f"{tuple(levels.shape)}")
    return _NearestLevel.apply(heights, levels.to(heights.device))


# ------------------------------------------------------------------------------------- litho stage


@dataclass(frozen=True)
class LithoStage:
    """A litho model with the grids it was trained on.

    Parameters
    ----------
    model : LithoModel
        Maps (B, 1, H, W) depths at ``input_pitch`` to (B, 1, sH, sW) at ``output_pitch``.
    input_pitch, output_pitch : float
        Its input and output pitch, metres (a ``litho_model`` record's ``input_pitch_m`` and
        ``output_pitch_m``); their ratio must be the model's scale.
    name : str
        What to call it in messages (e.g. the record's ref).
    """

    model: LithoModel
    input_pitch: float
    output_pitch: float
    name: str = ""

    def __post_init__(self) -> None:
        ratio = self.input_pitch / self.output_pitch
        if not math.isclose(ratio, self.model.scale, rel_tol=1e-9):
            raise InputError(f"litho model {self.label} has scale {self.model.scale} but its pitches "
                             f"{self.input_pitch:.6g} m → {self.output_pitch:.6g} m give {ratio:.6g}")

    @property
    def label(self) -> str:
        """The name, else the model's registry name."""
        return self.name or repr(self.model.name)

    @property
    def r(self) -> int:
        """Upsample ratio input pitch / output pitch."""
        return self.model.scale


# --------------------------------------------------------------------------------------- forward


class DesignForward:
    """Design heights → fabricated surface → field → intensity, for one litho model and set-up.

    Parameters
    ----------
    litho : LithoStage
        The litho model and its pitches.
    design_pitch : float
        Pitch of the design (writer) grid, metres; an integer multiple of ``litho.input_pitch``.
    material : Material
        Dispersion of the replica (or master) material.
    wavelengths : float or sequence of float
        Vacuum wavelengths, metres.
    distance : float
        Propagation distance to the hologram plane (or focal length, for ``"asm"``), metres.
    levels : torch.Tensor, optional
        Writer level depths, metres (:func:`linear_levels`, :func:`curve_levels`); ``None``
        leaves the heights continuous.
    simulation_pitch : float, optional
        Expected simulation pitch, metres: refused unless it is ``litho.output_pitch``.
    r : int, optional
        Expected upsample ratio: refused unless it is the litho model's.
    polarity : {"replica", "master"}
        Which surface is the optic: the NIL replica (height = written depth) or the resist master
        (relief = its negative, up to a constant).
    propagation : {"fraunhofer", "fresnel", "asm"}
        Far field (or lens Fourier plane) at ``distance``; single-FFT Fresnel; band-limited
        angular spectrum (output on the simulation grid, for lenses).
    tile : int
        Tile side of the litho inference, litho-input pixels; layouts larger than this run tiled
        with checkpointed gradients (:meth:`labflow.litho.base.LithoModel.forward_tiled`).
    """

    def __init__(
        self,
        litho: LithoStage,
        design_pitch: float,
        material: Material,
        wavelengths: float | Sequence[float],
        distance: float,
        *,
        levels: torch.Tensor | None = None,
        simulation_pitch: float | None = None,
        r: int | None = None,
        polarity: Polarity | str = Polarity.REPLICA,
        propagation: Propagation = "fraunhofer",
        tile: int = 256,
    ) -> None:
        if propagation not in get_args(Propagation):
            raise InputError(f"propagation must be one of {get_args(Propagation)}; got {propagation!r}")
        if simulation_pitch is not None and not math.isclose(simulation_pitch, litho.output_pitch,
                                                             rel_tol=1e-9):
            raise InputError(f"litho model {litho.label} was trained for output pitch "
                             f"{litho.output_pitch:.6g} m (r = {litho.r} from {litho.input_pitch:.6g} m); "
                             f"this design simulates at {simulation_pitch:.6g} m: train a model for that "
                             f"pitch or change the simulation pitch")
        if r is not None and r != litho.r:
            raise InputError(f"litho model {litho.label} was trained for r = {litho.r}; this design asks for "
                             f"r = {r}")
        try:
            factor, finer = integer_ratio(design_pitch, litho.input_pitch)
        except SamplingError:
            finer = 0
        if finer != 1:
            raise InputError(f"design pitch {design_pitch:.6g} m is not an integer multiple of the litho "
                             f"model {litho.label}'s input pitch {litho.input_pitch:.6g} m (ratio "
                             f"{design_pitch / litho.input_pitch:.6g}); the design/simulation pitch ratio "
                             f"must be an integer: choose e.g. 2 µm with a 1 µm model")
        lam = torch.as_tensor(wavelengths, dtype=torch.float64).reshape(-1)
        lo, hi = getattr(material, "valid_range", (0.0, math.inf))
        if bool(((lam < lo) | (lam > hi)).any()):
            warnings.warn(f"wavelengths {lam.min().item():.4g}..{lam.max().item():.4g} m leave "
                          f"{material.name}'s valid range {lo:.4g}..{hi:.4g} m; its index there is "
                          f"extrapolated", stacklevel=2)
        if not distance > 0:
            raise InputError(f"propagation distance must be > 0 m; got {distance}")
        self.litho, self.design_pitch, self.material = litho, float(design_pitch), material
        self.factor = factor  # design pixels → litho input pixels
        self.ratio = factor * litho.r  # design pixels → simulation pixels
        self.wavelengths, self.distance = lam, float(distance)
        self.levels = None if levels is None else torch.as_tensor(levels, dtype=torch.float64)
        self.polarity, self.propagation, self.tile = Polarity(polarity), propagation, int(tile)

    @property
    def simulation_pitch(self) -> float:
        """Pitch of the fabricated surface and the field, metres."""
        return self.litho.output_pitch

    def simulation_grid(self, design_shape: tuple[int, int]) -> Grid:
        """The centred simulation grid of a design of ``design_shape`` pixels."""
        return Grid.centered((design_shape[0] * self.ratio, design_shape[1] * self.ratio),
                             self.simulation_pitch)

    def output_grid(self, design_shape: tuple[int, int]) -> Grid:
        """Grid of the intensity: λz/(N d)-pitched far field, or the simulation grid for ``"asm"``.

        For several wavelengths the far-field grid is that of the first (a hologram is designed
        for one wavelength; broadband lenses use ``"asm"``).
        """
        return self._output_grid(self.simulation_grid(design_shape))

    def _output_grid(self, grid: Grid) -> Grid:
        if self.propagation == "asm":
            return grid
        return fresnel_output_grid(grid, float(self.wavelengths[0]), self.distance)

    def fabricate(self, heights: torch.Tensor) -> torch.Tensor:
        """The fabricated relief of the optic on the simulation grid.

        Parameters
        ----------
        heights : torch.Tensor
            (H, W) design heights (depths to write), metres, on the design grid.

        Returns
        -------
        torch.Tensor
            (ratio·H, ratio·W) relief height of the chosen surface (``polarity``), metres.

        The litho model is moved to the heights' device and dtype (in place).
        """
        if heights.ndim != 2:
            raise InputError(f"design heights must be a 2-D (H, W) map; got shape {tuple(heights.shape)}")
        x = heights if self.levels is None else quantise(heights, self.levels)
        x = upsample_nearest(x[None, None], self.factor)
        model = self.litho.model.to(device=x.device, dtype=x.dtype)
        if max(x.shape[-2:]) > self.tile:
            depth = model.forward_tiled(x, self.tile, use_checkpoint=x.requires_grad)
        else:
            depth = model(x)
        return relief_height(depth[0, 0], self.polarity)

    def fabricated_depth_array(self, heights: np.ndarray, out: Any = None, tile: int | None = None,
                               executor: Any = None) -> Any:
        """The master's written depth of a large design, tile by tile, without gradients.

        For evaluating designs too large for one process: the litho model runs on tiles of the
        writer's layout (:meth:`LithoModel.predict_array`), in this thread or on ``executor``
        (a ``concurrent.futures`` executor or a ``dask.distributed.Client``), and equals the
        depth under :meth:`fabricate`. The relief is this depth for the replica and ``max − depth``
        for the master (:func:`~labflow.optics.thin_element.relief_height`).

        Parameters
        ----------
        heights : numpy.ndarray
            (H, W) design heights, metres, on the design grid.
        out : array_like, optional
            Writable (ratio·H, ratio·W) destination, e.g. a chunked h5py dataset; float32 if omitted.
        tile : int, optional
            Core tile side in litho-input pixels (default: the forward model's tile).
        executor : optional
            Where the tiles run, as for :func:`labflow.optics.tiling.tile_map`.
        """
        if np.ndim(heights) != 2:
            raise InputError(f"design heights must be a 2-D (H, W) map; got shape {np.shape(heights)}")
        with torch.no_grad():
            x = torch.as_tensor(np.asarray(heights), dtype=torch.float32)
            x = x if self.levels is None else quantise(x, self.levels.to(x.dtype))
        layout = np.repeat(np.repeat(x.numpy(), self.factor, axis=0), self.factor, axis=1)
        model = self.litho.model.to(dtype=torch.float32)
        return model.predict_array(layout, out, tile or self.tile, executor)

    def field(self, relief: torch.Tensor) -> torch.Tensor:
        """Complex field (W, ny, nx) in the output plane of a relief on the simulation grid.

        Illumination is a unit-amplitude plane wave at normal incidence over the whole grid;
        the relief's transmission is formed in float64 and cast to complex64 (complex128 for a
        float64 relief).
        """
        grid = Grid.centered((relief.shape[-2], relief.shape[-1]), self.simulation_pitch)
        dtype = torch.complex128 if relief.dtype == torch.float64 else torch.complex64
        t = transmission(relief, self.wavelengths.to(relief.device), self.material, dtype=dtype)
        lam = self.wavelengths.to(relief.device)
        if self.propagation == "asm":
            return angular_spectrum(t, grid, lam, self.distance)
        out = fraunhofer if self.propagation == "fraunhofer" else fresnel_single_fft
        # the FFT output pitch λz/(N d) is that of the first wavelength for every one
        return out(t, grid, lam, self.distance, None if len(lam) == 1 else self._output_grid(grid))

    def intensity(self, heights: torch.Tensor, window: tuple[int, int] | None = None) -> torch.Tensor:
        """Intensity of a design in the output plane, relative to the incident power.

        ``I = |U|² · (output pixel area) / (incident power) · (pixels in the window)``, so the
        mean of ``I`` over the window is the fraction of the incident power that lands in it:
        ``Ī = 1`` for a lossless design that puts all light there, as B.2's energy term assumes.

        Parameters
        ----------
        heights : torch.Tensor
            (H, W) design heights, metres.
        window : (int, int), optional
            Size of the centred output window (the target's shape), output pixels; default the
            whole output grid.

        Returns
        -------
        torch.Tensor
            (W, h, w) intensity per wavelength, float32 (float64 for float64 heights).
        """
        relief = self.fabricate(heights)
        u = self.field(relief)
        grid_in = Grid.centered((relief.shape[-2], relief.shape[-1]), self.simulation_pitch)
        grid_out = self.output_grid((heights.shape[-2], heights.shape[-1]))
        h, w = grid_out.shape if window is None else window
        if h > grid_out.shape[0] or w > grid_out.shape[1] or min(h, w) < 1:
            raise InputError(f"output window {(h, w)} does not fit the {grid_out.shape} output grid of a "
                             f"{tuple(heights.shape)} design at ratio {self.ratio}; use a target of at most "
                             f"{grid_out.shape} pixels")
        cy, cx = (n // 2 - m // 2 for n, m in zip(grid_out.shape, (h, w)))
        power = u[..., cy:cy + h, cx:cx + w].abs() ** 2
        incident = relief.numel() * grid_in.pitch[0] * grid_in.pitch[1]
        return power * (grid_out.pitch[0] * grid_out.pitch[1] * h * w / incident)
