"""The demo's synthetic fabrication as a litho model: the same process as `synthetic.fabricate`."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from labflow.synthetic import ContrastTruth, fabricate, fabrication_litho


def test_fabrication_litho_is_fabricate_on_the_upsampled_layout():
    curve, rng = ContrastTruth(), np.random.default_rng(0)
    gray = rng.integers(0, 1024, (40, 30))
    truth = fabrication_litho(curve, 0.8e-6, 1e-6, 2)
    layout = torch.as_tensor(gray * curve.max_depth_m / 1023, dtype=torch.float64)[None, None]
    out = truth(layout)[0, 0].numpy()
    # scipy's Gaussian (truncate 4, zero outside) then the contrast curve, on the 0.5 um grid: the
    # same sums in another order, so equal to float64 rounding (measured 1e-21 m on ~1 um depths)
    ref = fabricate(np.kron(gray, np.ones((2, 2))), 1024, 0.5e-6, 0.8e-6, curve)
    assert out.shape == (80, 60) and np.abs(out - ref).max() < 1e-15
    assert truth.scale == 2 and truth.receptive_field == 2 * 3 + 1  # 4 sigma = 6.4 fine px -> 3 input px


def test_fabrication_litho_keeps_the_dead_zone_and_saturation():
    curve = ContrastTruth()
    truth = fabrication_litho(curve, 0.8e-6, 1e-6, 4)
    flat = torch.full((1, 1, 32, 32), 1.0, dtype=torch.float64)
    # inside a large flat patch the blur changes nothing: depth is the curve at that dose
    for dose, depth in ((0.05, 0.0), (0.5, curve.depth(0.5)), (0.99, curve.max_depth_m)):
        out = truth(flat * dose * curve.max_depth_m)[0, 0, 40:-40, 40:-40]
        assert out.numpy() == pytest.approx(depth, abs=1e-15)
