"""Dark and white references and the two-PSF restoration (capture.linear, capture.deconvolve)."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.capture.deconvolve import restore_both
from labflow.capture.linear import WHITE_MAX_CLIPPED, dark_reference, shading_mask, white_reference
from labflow.capture.raw import RawFrame
from labflow.errors import InputError

WHITE = 4095


def _frame(mosaic: np.ndarray) -> RawFrame:
    return RawFrame(
        np.asarray(mosaic, np.float32),
        "RGGB",
        (64, 64, 64, 64),
        WHITE,
        (2.0, 1.0, 1.5, 1.0),
        source_name="ref.dng",
    )


def test_a_dark_frame_finds_its_hot_pixels_and_its_mean():
    rng = np.random.default_rng(0)
    dark = 64 + rng.normal(0, 2, (64, 80))
    hot = [(10, 11), (33, 40), (50, 3)]
    for r, c in hot:
        dark[r, c] = 3000
    mask, quality = dark_reference(_frame(dark))
    assert sorted(zip(*np.nonzero(mask))) == hot
    assert quality == {"hot_pixels": 3, "mean_dn": pytest.approx(float(np.float32(dark).mean()), rel=1e-6)}


def test_a_white_frame_gives_its_b4_mask_unless_it_is_clipped():
    rows, cols = np.mgrid[0:64, 0:80]
    vignette = 1 - 0.3 * ((rows - 32) ** 2 + (cols - 40) ** 2) / (
        32**2 + 40**2
    )  # 1 at the centre, 0.7 at corners
    white = 64 + 1500 * vignette
    frame = _frame(white)
    mask, quality = white_reference(frame, clipped=0)
    np.testing.assert_array_equal(mask, shading_mask(frame))
    assert mask.mean() == pytest.approx(1, rel=1e-5)
    assert quality["mask_max"] / quality["mask_min"] == pytest.approx(
        1 / 0.7, rel=0.03
    )  # corner/centre ratio
    too_many = int(WHITE_MAX_CLIPPED * white.size) + 1
    with pytest.raises(InputError, match=f"white reference ref.dng is clipped in {too_many} pixels"):
        white_reference(frame, clipped=too_many)


def test_a_delta_psf_restores_the_image_scaled_by_the_wiener_gain():
    """With PSF δ the OTF is 1 and the Wiener filter is 1 / (1 + nsr) at every frequency."""
    image = np.random.default_rng(1).uniform(0, 1, (3, 32, 40))
    delta = np.zeros((3, 9, 9))
    delta[:, 4, 4] = 1
    blur = np.full((3, 9, 9), 1 / 81)
    nsr = 0.01
    with_delta, with_blur, agreement = restore_both(image, delta, blur, nsr)
    np.testing.assert_allclose(with_delta, image / (1 + nsr), atol=1e-9)
    assert with_blur.min() >= 0 and with_blur.max() <= 1  # clipped to the display range
    assert np.isfinite(agreement) and agreement < 40
    assert restore_both(image, delta, delta, nsr)[2] == float("inf")


def test_psf_centroids_in_crop_coordinates_are_where_the_crop_has_its_spot():
    """A noise-free Gaussian spot at a known sub-pixel position: its centroid in crop pixels is the
    position minus the crop's origin, and the crop's own centroid agrees."""
    from labflow.capture.psf import centroid, extract_psf

    truth = (61.3, 70.8)
    y, x = np.indices((128, 140))
    image = np.exp(-((y - truth[0]) ** 2 + (x - truth[1]) ** 2) / (2 * 1.7**2)) + 0.05
    psf = extract_psf(image[None], 3.45e-6, size=32, channels=("G",))
    (cy, cx) = psf.centroids_in_crop["G"]
    assert (cy + psf.origin_px[0], cx + psf.origin_px[1]) == pytest.approx(truth, abs=1e-3)
    assert centroid(psf.channel("G")) == pytest.approx((cy, cx), abs=1e-2)


def test_a_white_reference_with_a_dead_region_is_refused_at_ingest_and_at_use():
    """Before, a flat field with a black quadrant gave a mask near 0 there and the capture was divided
    by eps (NCC 0.11, exit 0, no warning)."""
    from labflow.capture.linear import WHITE_DEAD_LEVEL, check_white_mask, linear_rgb

    rows, cols = np.mgrid[0:64, 0:80]
    vignette = 1 - 0.6 * ((rows - 32) ** 2 + (cols - 40) ** 2) / (32**2 + 40**2)  # 0.4 at the corners
    white = 64 + 1500 * vignette
    mask, _ = white_reference(_frame(white), clipped=0)  # strong but real shading passes
    white[:32, :40] = 64  # a black quadrant
    with pytest.raises(InputError, match=r"white reference ref.dng has a dead region: \d+ pixels"):
        white_reference(_frame(white), clipped=0)
    dead = mask.copy()
    dead[:32, :40] = 1e-3
    capture = _frame(64 + 800 * np.ones((64, 80)))
    with pytest.raises(InputError, match=f"below {WHITE_DEAD_LEVEL:g} of its median"):
        linear_rgb(capture, white=dead)
    few = mask.copy()
    few[5, 5:9] = 0  # four dead pixels are not a region
    check_white_mask(few, "few")
    assert linear_rgb(capture, white=mask).shape == (3, 64, 80)


def test_a_dark_frame_brighter_than_the_capture_is_refused():
    from labflow.capture.linear import linear_rgb

    rng = np.random.default_rng(2)
    dark = 64 + rng.normal(0, 2, (64, 80))
    capture = _frame(64 + rng.normal(0, 2, (64, 80)))  # an empty capture: as dark as its dark frame
    assert linear_rgb(capture, dark=dark).max() < 0.01
    with pytest.raises(InputError, match=r"dark frame is brighter than the capture ref.dng: its R median"):
        linear_rgb(capture, dark=dark + 40)
