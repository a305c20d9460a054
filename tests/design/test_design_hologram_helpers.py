"""Pieces of a hologram design outside the optimiser: target, writable levels, GS heights, scoring."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from labflow.design.forward import DesignForward, LithoStage, writable_levels
from labflow.design.hologram import (
    design_hologram,
    gerchberg_saxton,
    gs_heights,
    normalised_target,
    score,
)
from labflow.errors import InputError
from labflow.litho.neural import Conventional
from labflow.optics import phase_from_height
from labflow.optics.materials import ORMOCOMP
from labflow.optics.thin_element import wave_height
from tests.conftest import straight_curve

LAM, Z, PITCH = 633e-9, 0.1, 2e-6


def test_a_target_is_checked_and_scaled_to_peak_one():
    t = normalised_target(np.array([[0.0, 2.0], [4.0, 1.0]]))
    assert t.dtype == np.float32 and t.max() == 1 and t.tolist() == [[0.0, 0.5], [1.0, 0.25]]
    with pytest.raises(InputError, match="target x has NaN, infinite or negative"):
        normalised_target(np.array([[0.0, -1.0], [1.0, 1.0]]), "target x")


def test_writable_levels_are_linear_up_to_the_height_range_or_the_curve_s_invertible_depths():
    top = 1e-6
    levels = writable_levels(top, n_levels=5)
    torch.testing.assert_close(levels, torch.arange(5, dtype=torch.float64) * top / 4, rtol=1e-15, atol=0)
    assert len(writable_levels(top, n_levels=1024, level_height=0.3e-6)) == 4  # 0, 0.3, 0.6, 0.9 µm
    with pytest.raises(InputError, match="4 levels of 5e-07 m gives fewer than 2 levels up to the 4e-07 m"):
        writable_levels(0.4e-6, n_levels=4, level_height=0.5e-6)
    curve = straight_curve(2e-6)
    through = writable_levels(top, curve)
    assert len(through) == 512 and float(through.max()) <= top  # levels 0..511 of 2 µm / 1023
    torch.testing.assert_close(
        through, torch.arange(512, dtype=torch.float64) * 2e-6 / 1023, rtol=1e-12, atol=1e-21
    )


def test_gs_heights_are_the_gs_phase_as_relief_within_one_wave():
    """The phase the relief gives back at λ is the GS phase (mod 2π); a target larger than the design
    is cropped to its centre first."""
    target = torch.zeros(24, 24)
    target[8:14, 9:12] = 1
    one_wave = wave_height(LAM, ORMOCOMP)
    h = gs_heights(target, (16, 16), LAM, ORMOCOMP, one_wave, iterations=20, seed=3)
    assert h.dtype == torch.float32 and float(h.min()) >= 0 and float(h.max()) <= one_wave
    phase, _ = gerchberg_saxton(target[4:20, 4:20], (16, 16), 20, 3)
    back = phase_from_height(h.double(), LAM, ORMOCOMP)
    d = torch.remainder(back - phase + math.pi, 2 * math.pi) - math.pi
    assert float(d.abs().max()) < 1e-5  # float32 heights: ~1e-7 relative of 2π


def test_score_is_the_objective_the_optimiser_reports():
    """A flat plate sends all light to the zero order; ``score`` and a 0-step Adam design agree."""
    fwd = DesignForward(LithoStage(Conventional(), PITCH, PITCH), PITCH, ORMOCOMP, LAM, Z)
    target = torch.zeros(16, 16)
    target[3:7, 9:12] = 1
    flat = torch.zeros(16, 16)
    intensity, loss, quality = score(fwd, flat, target)
    assert intensity.shape == (1, 16, 16)
    assert float(intensity[0, 8, 8]) == pytest.approx(float(intensity.sum()), rel=1e-5)  # zero order only
    adam = design_hologram(fwd, target, flat, steps=0, max_height=wave_height(LAM, ORMOCOMP))
    assert loss == pytest.approx(adam.final_loss, rel=1e-6) and quality == pytest.approx(
        adam.final_psnr_db, rel=1e-6
    )
