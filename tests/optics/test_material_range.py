"""Materials refuse what they cannot compute: out-of-range wavelengths warn, a resonance raises."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from labflow.errors import InputError, LabflowWarning, OutOfRangeWarning
from labflow.optics import FUSED_SILICA, ORMOCOMP, SODA_LIME, get_material, material_names, phase_from_height


@pytest.mark.parametrize("name", material_names())
def test_inside_the_range_is_silent_and_both_ends_pass(name: str) -> None:
    material = get_material(name)
    lo, hi = material.valid_range
    material.n(np.array([lo, (lo + hi) / 2, hi]))  # filterwarnings=error: any warning fails


@pytest.mark.parametrize("wavelength", [450e-9, 2e-6])
def test_ormocomp_outside_its_589_to_1550_nm_warns(wavelength: float) -> None:
    with pytest.warns(OutOfRangeWarning, match=r"ormocomp: .* outside the 589\.\.1550 nm"):
        ORMOCOMP.n(wavelength)


def test_out_of_range_is_a_labflow_warning_a_user_can_make_an_error() -> None:
    assert issubclass(OutOfRangeWarning, LabflowWarning)
    with warnings.catch_warnings():
        warnings.simplefilter("error", LabflowWarning)
        with pytest.raises(OutOfRangeWarning):
            SODA_LIME.n(torch.tensor([0.25e-6, 0.5e-6], dtype=torch.float64))


def test_fused_silica_next_to_its_9_9_um_resonance_raises_not_complex() -> None:
    # Malitson's third resonance is at 9.896161 um: at 9.85 um n^2 = 1 + ... < 0, so no real index;
    # today n comes back complex (float) or NaN (tensor), and the phase of a relief is NaN
    with (pytest.warns(OutOfRangeWarning),
          pytest.raises(InputError, match=r"no real refractive index at 9850 nm")):
        FUSED_SILICA.n(9.85e-6)
    with pytest.warns(OutOfRangeWarning), pytest.raises(InputError, match="fused_silica"):
        phase_from_height(torch.full((2, 2), 1e-6, dtype=torch.float64), 9.85e-6, FUSED_SILICA)
    with pytest.warns(OutOfRangeWarning), pytest.raises(InputError, match="no real"):
        FUSED_SILICA.n(np.array([1e-6, 9.85e-6]))


def test_nan_wavelength_is_refused() -> None:
    with pytest.raises(InputError, match="no real refractive index"):
        ORMOCOMP.n(np.array([633e-9, np.nan]))
