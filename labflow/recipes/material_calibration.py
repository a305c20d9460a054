"""Recipe ``calibrate.material``: a measured n(λ) CSV fitted to Cauchy or Sellmeier, as a calibration.

Recipes that take a ``material`` accept a preset name (``OrmoComp``, ``fused silica``, …) or a
reference to such a record (``calibration:my-resist``), resolved by
:func:`labflow.recipes._runtime.inputs.resolve_material`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from labflow.choices import MaterialModel
from labflow.errors import InputError
from labflow.recipes._runtime.runner import RunContext
from labflow.records import Material
from labflow.store import Array


@dataclass(frozen=True)
class Params:
    """Parameters. ``file``: CSV with a ``wavelength_nm`` (or ``_um``, ``_m``) column and an ``n`` column."""

    file: str
    name: str
    model: MaterialModel = "cauchy"
    terms: int = 3


def run(ctx: RunContext, p: Params) -> None:
    """Fit a measured refractive-index table and store the material as a calibration record."""
    from labflow.io.index_csv import read_index_csv

    path = Path(p.file)
    wavelength, n = read_index_csv(path)  # checked before numpy or torch (through optics) is imported

    import numpy as np

    from labflow.optics import fit_cauchy, fit_sellmeier
    from labflow.optics.materials import material_to_dict

    fit = (fit_cauchy if p.model == "cauchy" else fit_sellmeier)(wavelength, n, p.terms, name=p.name)
    if not fit or fit.model is None:
        raise InputError(f"{p.model} fit of {path.name} failed: {fit.message}")
    model = fit.model
    params = material_to_dict(model) | {"valid_range": [float(wavelength.min()), float(wavelength.max())]}
    material = Material(description=f"{fit.method} of {path.name}", params=params,
                        quality={"rms_residual": fit.rms_residual, "max_residual": fit.max_residual,
                                 "n_points": fit.n_points, "method": fit.method})
    ctx.put("calibration", p.name, material.to_metadata(),
            {"wavelength_m": Array(wavelength, "m"), "n_measured": Array(n, "1"),
             "n_fitted": Array(np.asarray(model.n(wavelength), float), "1")})
