"""A registered scan sampled on its layout's grid or a finer one (labflow.afm.register.sample_on_layout)."""

from __future__ import annotations

import tracemalloc
from dataclasses import replace

import numpy as np
import pytest

from labflow.afm.register import Registration, sample_on_layout, sample_on_layout_bytes, warp_to_layout

PITCH = (1e-6, 1e-6)


def _shift(dx: float, dy: float) -> Registration:
    return Registration(
        np.array([[1, 0, dx], [0, 1, dy], [0, 0, 1.0]]),
        0,
        False,
        1,
        1.0,
        1.0,
        0.0,
        1.0,
        True,
        "test",
        "",
        1.0,
        success=True,
    )


def _plane(shape):
    rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    return 2e-9 * cols - 5e-9 * rows + 1e-7


def test_at_the_layout_pitch_it_is_the_plain_warp():
    scan = _plane((30, 30))
    on = sample_on_layout(scan, _shift(2.0, 3.0), (20, 24), PITCH, (0.5e-6, 0.5e-6))
    warped, valid = warp_to_layout(scan, _shift(2.0, 3.0), (20, 24))
    np.testing.assert_array_equal(on.valid, valid)
    np.testing.assert_array_equal(on.height, np.where(valid, warped, 0.0))
    np.testing.assert_array_equal(on.coarse[valid], warped[valid])
    assert on.pitch == PITCH and on.origin == (0.5e-6, 0.5e-6)


def test_twice_finer_samples_a_plane_at_the_fine_centres_and_averages_back_to_the_layout():
    """Identity registration, factor 2: fine pixel j sits at layout x = (j − 0.5) / 2. A plane is
    sampled exactly by bilinear warping, and the mean of each 2×2 block is the plane at the layout
    pixel's centre; the outer half-pixel ring lies outside the scan."""
    scan = _plane((16, 16))
    on = sample_on_layout(scan, _shift(0.0, 0.0), (16, 16), PITCH, (0.5e-6, 0.5e-6), factor=2)
    assert on.height.shape == on.valid.shape == (32, 32) and on.coarse.shape == (16, 16)
    assert on.pitch == (0.5e-6, 0.5e-6)
    np.testing.assert_allclose(on.origin, (0.25e-6, 0.25e-6), rtol=1e-12)
    assert not on.valid[0].any() and not on.valid[:, -1].any() and on.valid[1:-1, 1:-1].all()
    fine_r, fine_c = (np.mgrid[0:32, 0:32] - 0.5) / 2
    expected = 2e-9 * fine_c - 5e-9 * fine_r + 1e-7
    np.testing.assert_allclose(on.height[on.valid], expected[on.valid], rtol=0, atol=1e-15)
    assert (on.height[~on.valid] == 0).all()
    inner = np.s_[1:-1, 1:-1]
    np.testing.assert_allclose(on.coarse[inner], scan[inner], rtol=0, atol=1e-15)
    assert np.isnan(on.coarse[0]).all()


@pytest.mark.parametrize(("scan_shape", "layout_shape", "factor"), [
    ((40, 40), (100, 100), 4),     # the refined grid dominates
    ((300, 200), (120, 80), 2),    # both matter
    ((400, 400), (10, 10), 1),     # the scan dominates
])
@pytest.mark.parametrize("drift", [False, True])
def test_the_memory_estimate_bounds_the_peak_that_sampling_allocates(scan_shape, layout_shape, factor, drift):
    """``sample_on_layout_bytes`` is what ``afm.register`` refuses an upsample by: it must bound the
    peak that numpy and OpenCV allocate (traced) with or without a drift correction, and not by
    more than half again where the refined grid dominates."""
    shift = np.full((scan_shape[0], 2), 0.1) if drift else None
    registration = replace(_shift(0.3, 0.2), row_shift=shift)
    scan = _plane(scan_shape)
    tracemalloc.start()
    try:
        sample_on_layout(scan, registration, layout_shape, PITCH, (0.0, 0.0), factor=factor)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    estimate = sample_on_layout_bytes(scan_shape, layout_shape, factor, drift)
    assert peak <= estimate
    if factor == 4:
        assert estimate < 1.5 * peak, (estimate, peak)
