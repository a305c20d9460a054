"""Levelling against synthetic surfaces of known features, background, row offsets and noise.

The noise realisation is known, so each test measures the error the levelling itself adds,
``z_levelled − (features + noise)`` up to a constant, and compares it with the noise σ.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from labflow.afm.level import (
    STEPS,
    MaskedPolynomial,
    Plane,
    Polynomial,
    RowAlign,
    ScarRemoval,
    Step,
    ZeroReference,
    level,
    replay,
)
from labflow.errors import InputError

NM = 1e-9
SIGMA = 0.5 * NM
N = 256


@pytest.fixture(scope="module")
def surface() -> dict[str, np.ndarray]:
    """Two 50 nm blocks and a 30 nm disc (18 % of the area) on a tilted, curved background,
    with random row offsets (5 nm rms) and white noise σ = 0.5 nm."""
    rng = np.random.default_rng(1)
    y, x = np.mgrid[0:N, 0:N] / (N - 1)
    features = np.zeros((N, N))
    features[40:100, 30:110] = 50 * NM
    features[150:230, 140:200] = 50 * NM
    features[(y - 0.3) ** 2 + (x - 0.75) ** 2 < 0.08 ** 2] = 30 * NM
    background = (100 * x - 60 * y + 20 * (x - 0.5) ** 2 + 30 * (y - 0.4) ** 2 - 15 * x * y) * NM
    rows = rng.normal(0, 5 * NM, N)[:, None]
    noise = rng.normal(0, SIGMA, (N, N))
    return {"z": features + background + rows + noise, "features": features, "noise": noise}


def added_error(z: np.ndarray, surface: dict) -> np.ndarray:
    """What levelling left or added beyond features + noise, with its median removed."""
    error = z - surface["features"] - surface["noise"]
    return error - np.median(error)


def test_automatic_pipeline_recovers_features_within_noise(surface):
    """Row alignment by median of differences, then a thresholded quadratic fit.

    Tolerance: median-of-differences accumulates a random walk of per-row errors
    1.25·√2·σ/√256 ≈ 0.055 σ; after the quadratic fit absorbs its smooth part, the rms left is
    a few tenths of σ (0.37 σ for this seed). We require < 0.5 σ rms (the total error stays
    within 1.15 σ, i.e. "within the noise") and < 1.5 σ at any pixel.
    """
    steps = [RowAlign("median_of_differences"), MaskedPolynomial(order=2), ZeroReference()]
    z, _ = level(surface["z"], steps)
    error = added_error(z, surface)
    assert error.std() < 0.5 * SIGMA and np.abs(error).max() < 1.5 * SIGMA
    total = z - surface["features"]
    assert (total - np.median(total)).std() < 1.15 * SIGMA


def test_user_mask_pipeline_is_limited_by_row_medians(surface):
    """With the true background as mask, rows are aligned by medians of ≈200 background pixels:
    error ≈ 1.25 σ/√200 ≈ 0.09 σ rms. We require < 0.15 σ rms and < 0.5 σ at any pixel."""
    steps = [Polynomial(2), RowAlign("median"), Polynomial(2), ZeroReference()]
    z, _ = level(surface["z"], steps, mask=surface["features"] == 0)
    error = added_error(z, surface)
    assert error.std() < 0.15 * SIGMA and np.abs(error).max() < 0.5 * SIGMA
    assert abs(np.median(z[surface["features"] == 0])) < 1e-15


def test_threshold_finds_the_features(surface):
    aligned = RowAlign().apply(surface["z"])
    background = MaskedPolynomial(order=2).background_mask(aligned)
    assert not (background & (surface["features"] > 0)).any()
    assert (background == (surface["features"] == 0)).mean() > 0.99


def test_unmasked_plane_is_biased_by_features(surface):
    """The reason for the masked pass: a plain fit over features tilts the background."""
    z, _ = level(surface["z"], [RowAlign(), Polynomial(2), ZeroReference()])
    assert added_error(z, surface).std() > 3 * SIGMA


def test_plane_equals_ordinary_least_squares():
    rng = np.random.default_rng(2)
    rows, cols = 60, 90
    i, j = np.mgrid[0:rows, 0:cols]
    z = 3e-9 + 2e-10 * i - 5e-10 * j + rng.normal(0, 1e-10, (rows, cols))
    design = np.stack([np.ones(z.size), i.ravel(), j.ravel()], axis=1)
    coef = np.linalg.lstsq(design, z.ravel(), rcond=None)[0]
    expected = z - (design @ coef).reshape(rows, cols)
    np.testing.assert_allclose(Plane().apply(z), expected, rtol=0, atol=1e-22)


@pytest.mark.parametrize("order", [3, 10])
def test_polynomial_removes_its_own_order_exactly(order):
    """An exact polynomial of the fitted order leaves nothing, even at order 10 on 512×512
    (Legendre basis on [-1, 1]: condition number stays small)."""
    rng = np.random.default_rng(order)
    powers = np.vander(np.linspace(-1, 1, 512), order + 1, increasing=True)
    coef = np.triu(rng.normal(0, 1e-8, (order + 1, order + 1)))[:, ::-1]  # a + b <= order
    z = powers @ coef @ powers.T
    assert np.abs(Polynomial(order).apply(z)).max() < 1e-12 * np.abs(z).max()


def test_row_median_aligns_offsets_exactly():
    rng = np.random.default_rng(3)
    z = np.tile(rng.normal(0, 1e-9, 80), (50, 1)) + rng.normal(0, 1e-8, 50)[:, None]
    aligned = RowAlign("median").apply(z)
    assert np.ptp(aligned - aligned[0], axis=0).max() < 1e-22


def test_median_of_differences_survives_a_wide_disc():
    """A disc covering up to 80 % of the middle rows defeats row medians; between neighbouring
    rows only its edge pixels change, so row differences still align exactly."""
    rng = np.random.default_rng(4)
    y, x = np.mgrid[0:100, 0:100] / 99
    z = np.where((y - 0.5) ** 2 + (x - 0.5) ** 2 < 0.4 ** 2, 40 * NM, 0.0)
    offsets = rng.normal(0, 5 * NM, 100)[:, None]
    aligned = RowAlign("median_of_differences").apply(z + offsets)
    np.testing.assert_allclose(aligned - aligned[0, 0], z, rtol=0, atol=1e-20)
    by_median = RowAlign("median").apply(z + offsets)
    assert np.abs(by_median - by_median[0, 0] - z).max() > 30 * NM


def test_scar_removal_restores_a_scar():
    rng = np.random.default_rng(5)
    truth = rng.normal(0, SIGMA, (100, 120))
    scarred = truth.copy()
    scarred[40, 20:60] += 20 * NM
    repaired = ScarRemoval(k_sigma=5).apply(scarred)
    assert np.abs(repaired[40, 20:60] - truth[40, 20:60]).max() < 4 * SIGMA
    assert (repaired != scarred).sum() < 40 + 0.001 * truth.size


def test_zero_reference_methods():
    z = np.arange(12.0).reshape(3, 4) * NM
    assert ZeroReference("minimum").apply(z).min() == 0
    region = np.zeros_like(z, dtype=bool)
    region[2] = True
    assert np.median(ZeroReference("median").apply(z, region)[2]) == 0
    with pytest.raises(InputError, match="no usable pixel"):
        ZeroReference().apply(z, np.zeros_like(region))


def test_replay_from_json_is_bit_identical(surface):
    steps = [RowAlign(), ScarRemoval(), MaskedPolynomial(order=3, k_sigma=2.5),
             RowAlign("median"), Plane(), ZeroReference("minimum")]
    mask = np.ones((N, N), dtype=bool)
    mask[:10] = False
    z, provenance = level(surface["z"], steps, mask)
    stored = json.loads(json.dumps(provenance))
    assert [Step.from_dict(d) for d in stored] == steps
    assert np.array_equal(replay(surface["z"], stored, mask), z)


def test_every_registered_step_round_trips():
    for name, cls in STEPS.items():
        step = cls()
        assert step.to_dict()["name"] == name and cls.from_dict(step.to_dict()) == step


@pytest.mark.parametrize("spec, message", [
    ({"name": "plan"}, "did you mean 'plane'"),
    ({"name": "polynomial", "degree": 2}, "'polynomial' has no parameter 'degree'; allowed: order"),
    ({"name": "polynomial", "order": 11}, r"'order' is 11; it must be in \[0, 10\]"),
    ({"name": "polynomial", "order": 2.5}, "'order' must be int; got 2.5"),
    ({"name": "row_align", "method": "mean"}, "'mean'; allowed: 'median', 'median_of_differences'"),
    ({"name": "masked_polynomial", "threshold": -1.0}, "'threshold' is -1.0 m; a length must be positive"),
    ({"name": "scar_removal", "k_sigma": "x"}, "'k_sigma' must be float; got 'x'"),
])
def test_bad_step_dicts_are_refused(spec, message):
    with pytest.raises(InputError, match=message):
        Step.from_dict(spec)


def test_non_finite_pixels_are_kept_out_of_fits():
    z = np.add.outer(np.arange(20.0), np.arange(30.0)) * NM
    z[5, 5] = np.nan
    out = Plane().apply(z)
    assert np.isnan(out[5, 5]) and np.nanmax(np.abs(out)) < 1e-20
