"""Recipe ``simulate.psf``: the point-spread function of a layout's replica, by BL-ASM propagation."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from labflow.errors import InputError
from labflow.recipes.material_calibration import resolve_material
from labflow.recipes.runner import RunContext
from labflow.store import Array, Record

if TYPE_CHECKING:
    import numpy as np


@dataclass(frozen=True)
class Params:
    """Parameters (SI units). ``aperture_diameter_m`` 0 means the whole layout is open."""

    layout: str
    distance_m: float
    wavelengths_m: tuple[float, ...] = field(default=(633e-9,))
    material: str = "OrmoComp"
    aperture_diameter_m: float = 0.0
    name: str = ""


def written_depth(ctx: RunContext, layout: Record) -> np.ndarray:
    """Depth (m) the layout writes: linear levels, or its contrast-curve parent's forward curve.

    Raises
    ------
    InputError
        If the layout says neither, or has gray levels outside the curve's calibrated range
        (:meth:`~labflow.litho.contrast_curve.ContrastCurve.require_in_range`).
    """
    import numpy as np

    gray = layout.read("gray")
    step = layout.metadata.get("level_height_m")
    if step:
        return gray.astype(np.float64) * step
    for parent in layout.parents:
        rec = ctx.store.get(parent)
        if rec.kind == "calibration" and rec.metadata["calibration_type"] == "contrast_curve":
            from labflow.litho.contrast_curve import ContrastCurve

            ctx.input(rec.id)
            curve = ContrastCurve.from_dict(rec.metadata["params"])
            curve.require_in_range(gray, f"{layout.ref} through {rec.ref}")
            return np.asarray(curve.forward(gray), np.float64)
    raise InputError(f"{layout.ref} has neither level_height_m nor a contrast-curve parent, so the depth "
                     f"it writes is unknown; import it with --level-height, or make it through a calibration "
                     f"with layout.from-design")


def run(ctx: RunContext, p: Params) -> None:
    """Simulate the replica's PSF at a distance: thin element with dispersion, then BL-ASM."""
    import numpy as np
    import torch

    from labflow.optics import Grid, angular_spectrum, phase_from_height

    layout = ctx.input(p.layout, "layout")
    if not p.wavelengths_m or min(p.wavelengths_m) <= 0:
        raise InputError(f"simulate.psf: wavelengths_m = {list(p.wavelengths_m)} must be positive metres")
    info = layout.arrays["gray"]
    height = torch.as_tensor(written_depth(ctx, layout))  # the replica's height is the master's depth
    ny, nx = height.shape
    pitch = info.pitch
    grid = Grid((ny, nx), pitch, origin=info.origin or (0.0, 0.0))
    lam = torch.tensor(p.wavelengths_m, dtype=torch.float64)
    phase = phase_from_height(height, lam, resolve_material(ctx, p.material))
    field_in = torch.polar(torch.ones_like(phase), phase)
    if p.aperture_diameter_m:
        r2 = torch.as_tensor(grid.y[:, None] ** 2 + grid.x[None, :] ** 2)
        field_in = field_in * (r2 <= (p.aperture_diameter_m / 2) ** 2)
    out = angular_spectrum(field_in.to(torch.complex64), grid, lam, p.distance_m)
    intensity = out.abs().square().numpy().astype(np.float32)
    intensity /= intensity.sum(axis=(-2, -1), keepdims=True)
    ctx.progress("propagated", 1.0)
    ctx.put("simulation", p.name or layout.name, {
        "method": "band-limited angular spectrum, 2x padding (Matsushima & Shimobaba 2009)",
        "wavelengths_m": list(p.wavelengths_m), "distance_m": p.distance_m,
        "pitch_m": list(pitch), "material": p.material,
        "extra": {"normalisation": "each wavelength's intensity sums to 1 over the window"}},
        {"intensity": Array(intensity, "1", pitch=pitch, origin=info.origin)},
        parents=[layout.id])
