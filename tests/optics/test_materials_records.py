"""Materials to and from record fields, and the one-wave height, against datasheet values."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from labflow.errors import InputError
from labflow.optics import FUSED_SILICA, ORMOCOMP, phase_from_height
from labflow.optics.materials import Cauchy, material_from_dict, material_to_dict
from labflow.optics.thin_element import wave_height


@pytest.mark.parametrize("material", [FUSED_SILICA, ORMOCOMP], ids=lambda m: m.name)
def test_a_material_survives_json_and_gives_the_same_index(material):
    data = json.loads(json.dumps(material_to_dict(material)))  # what a record's metadata holds
    back = material_from_dict(data)
    assert type(back) is type(material) and back.name == material.name
    lam = (
        np.linspace(*material.valid_range, 7)
        if math.isfinite(material.valid_range[1])
        else np.array([633e-9])
    )
    np.testing.assert_array_equal(back.n(lam), material.n(lam))


def test_fused_silica_after_a_round_trip_is_malitson_s():
    back = material_from_dict(material_to_dict(FUSED_SILICA))
    assert float(back.n(587.6e-9)) == pytest.approx(1.4585, abs=1e-4)  # Malitson 1965, n_d


def test_an_open_valid_range_is_left_to_the_default():
    open_ended = Cauchy("x", (1.5, 0.004))
    data = material_to_dict(open_ended)
    assert "valid_range" not in data and data["model"] == "cauchy"
    assert material_from_dict(data) == open_ended
    with pytest.raises(InputError, match="dispersion model 'glass' is not one of cauchy, sellmeier"):
        material_from_dict({"model": "glass"})


def test_one_wave_of_height_delays_the_phase_by_two_pi():
    h = wave_height(587.6e-9, FUSED_SILICA)
    assert h == pytest.approx(587.6e-9 / 0.45846, rel=1e-4)  # λ / (n_d − 1)
    one_wave = torch.tensor(wave_height(633e-9, ORMOCOMP), dtype=torch.float64)
    assert float(phase_from_height(one_wave, 633e-9, ORMOCOMP)) == pytest.approx(2 * math.pi, rel=1e-12)
