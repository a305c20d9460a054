"""Training pairs cut from a registered scan (labflow.afm.pairs): crops, coverage, sampling rules."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.afm.pairs import Cropping, cut_pairs
from labflow.errors import InputError, SamplingError

UM = 1e-6


def _layout(shape=(32, 32), seed=0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 100, shape) * 10e-9


def test_crops_on_the_scan_grid_are_the_layout_and_scan_pixels_themselves():
    """r = 2 with the scan registered at the output pitch: inputs and targets are plain crops."""
    written = _layout()
    height = np.random.default_rng(1).normal(size=(64, 64)) * 1e-7
    valid = np.ones(height.shape, bool)
    valid[5, 40] = False  # inside the crop at input rows 0..7, columns 16..23
    cut = cut_pairs(written, (UM, UM), height, valid, (UM / 2, UM / 2), Cropping(UM, UM / 2, 8), "scan:s")
    expected = [(y, x) for y in range(0, 32, 8) for x in range(0, 32, 8) if (y, x) != (0, 16)]
    assert cut.corners.tolist() == [list(c) for c in expected]
    assert cut.inputs.shape == (15, 8, 8) and cut.targets.shape == (15, 16, 16)
    assert cut.inputs.dtype == cut.targets.dtype == np.float32
    for (y0, x0), xi, yi in zip(cut.corners, cut.inputs, cut.targets, strict=True):
        np.testing.assert_array_equal(xi, written[y0 : y0 + 8, x0 : x0 + 8].astype(np.float32))
        np.testing.assert_array_equal(
            yi, height[2 * y0 : 2 * y0 + 16, 2 * x0 : 2 * x0 + 16].astype(np.float32)
        )


def test_a_finer_scan_is_area_averaged_and_a_coarser_layout_nearest_upsampled():
    """Layout at 2 µm, input 1 µm, output 0.5 µm, scan at 0.25 µm: a linear ramp's block mean is its
    value at the block centre, so the targets are the ramp sampled at 0.5 µm pixel centres."""
    written = _layout((8, 8))
    rows, cols = np.mgrid[0:64, 0:64]
    ramp = 3e-9 * cols + 1e-9 * rows  # scan pixel (i, j): centre at ((i + 0.5), (j + 0.5)) × 0.25 µm
    cut = cut_pairs(
        written,
        (2 * UM, 2 * UM),
        ramp,
        np.ones(ramp.shape, bool),
        (UM / 4, UM / 4),
        Cropping(UM, UM / 2, 4, stride_px=4),
    )
    assert len(cut.corners) == 16
    y0, x0 = cut.corners[5]
    np.testing.assert_array_equal(
        cut.inputs[5], np.kron(written, np.ones((2, 2)))[y0 : y0 + 4, x0 : x0 + 4].astype(np.float32)
    )
    fine_r, fine_c = np.mgrid[0:8, 0:8] + np.array([2 * y0, 2 * x0])[:, None, None]
    # output pixel k covers scan pixels 2k, 2k+1: mean index 2k + 0.5
    np.testing.assert_allclose(
        cut.targets[5], 3e-9 * (2 * fine_c + 0.5) + 1e-9 * (2 * fine_r + 0.5), rtol=1e-6
    )


def test_targets_finer_than_the_registered_scan_are_refused():
    written = _layout()
    with pytest.raises(
        InputError, match=r"scan:s is registered at 1000 nm per pixel; targets at 500 nm would"
    ):
        cut_pairs(
            written,
            (UM, UM),
            np.zeros((32, 32)),
            np.ones((32, 32), bool),
            (UM, UM),
            Cropping(UM, UM / 2, 8),
            "scan:s",
        )


def test_a_scan_that_does_not_cover_the_layout_is_refused():
    with pytest.raises(InputError, match=r"scan:s on the output grid is \(30, 32\), but its layout"):
        cut_pairs(
            _layout(),
            (UM, UM),
            np.zeros((30, 32)),
            np.ones((30, 32), bool),
            (UM, UM),
            Cropping(UM, UM, 8),
            "scan:s",
        )


def test_cropping_refuses_bad_sizes_and_a_coarser_output():
    with pytest.raises(InputError, match=r"crop_px = 0 and stride_px = 0 must be >= 1"):
        Cropping(UM, UM, 0)
    with pytest.raises(InputError, match="coarser than the input pitch"):
        Cropping(UM, 2 * UM, 8)
    with pytest.raises(SamplingError):
        Cropping(UM, 0.3 * UM, 8)
    assert (Cropping(UM, UM / 4, 16).r, Cropping(UM, UM / 4, 16).stride, Cropping(UM, UM, 16, 4).stride) == (
        4,
        16,
        4,
    )
