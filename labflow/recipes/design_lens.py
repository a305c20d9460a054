"""Recipe ``design.fresnel-lens``: a diffractive (Fresnel) lens height map for one design wavelength."""

from __future__ import annotations

import math
from dataclasses import dataclass

from labflow.recipes.material_calibration import resolve_material
from labflow.recipes.runner import RunContext
from labflow.store import Array


@dataclass(frozen=True)
class Params:
    """Parameters (SI units, as the field names say)."""

    name: str = "fresnel-lens"
    focal_length_m: float = 5e-3
    diameter_m: float = 0.5e-3
    design_wavelength_m: float = 633e-9  # inside OrmoComp's 589..1550 nm
    pitch_m: float = 1e-6
    material: str = "OrmoComp"
    window_m: float = 0.0  # side of the square design window; 0: the diameter

    def memory_bytes(self) -> int:
        """Peak memory of the design, bytes: about six float64 planes of the n x n grid."""
        n = math.ceil(max(self.window_m, self.diameter_m) / self.pitch_m)
        return 48 * n * n


def run(ctx: RunContext, p: Params) -> None:
    """Design a Fresnel lens: wrapped paraxial lens phase turned into a relief height (2 pi deep)."""
    import numpy as np
    import torch

    from labflow.optics import (
        Grid,
        check_phase_gradient,
        height_from_phase,
        lens_phase,
        wrap_phase,
    )

    material = resolve_material(ctx, p.material)
    n = int(np.ceil(max(p.window_m, p.diameter_m) / p.pitch_m))
    grid = Grid((n, n), (p.pitch_m, p.pitch_m), origin=((1 - n) * p.pitch_m / 2,) * 2)  # centred footprint
    phase = lens_phase(grid, p.design_wavelength_m, p.focal_length_m)
    check_phase_gradient(phase, grid)
    r2 = torch.as_tensor(grid.y[:, None] ** 2 + grid.x[None, :] ** 2)
    inside = r2 <= (p.diameter_m / 2) ** 2
    wrapped = torch.where(inside, wrap_phase(phase), torch.zeros_like(phase))
    height = height_from_phase(wrapped, p.design_wavelength_m, material)
    ctx.progress("designed", 1.0)
    ctx.put("design", p.name, {
        "description": f"Fresnel lens f = {p.focal_length_m * 1e3:g} mm, D = {p.diameter_m * 1e3:g} mm",
        "method": "design.fresnel-lens", "material": material.name,
        "wavelengths_m": [p.design_wavelength_m], "pitch_m": [p.pitch_m, p.pitch_m],
        "polarity": "height",
        "extra": {"focal_length_m": p.focal_length_m, "diameter_m": p.diameter_m}},
        {"height": Array(height.numpy(), "m", pitch=grid.pitch, origin=grid.origin),
         "phase": Array(wrapped.numpy(), "rad", pitch=grid.pitch, origin=grid.origin)})
