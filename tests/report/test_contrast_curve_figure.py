"""The contrast-curve figure (labflow.report.contrast_curve): it draws the fit and the measured patches."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.litho.contrast_curve import PatchDepths
from labflow.report.contrast_curve import curve_figure, curve_image
from tests.conftest import straight_curve

L = 1024


@pytest.fixture()
def fit():
    """A straight-line curve (two PCHIP knots) and five patches, one of them without a depth."""
    gray = np.array([0, 200, 400, 600, 1023])
    depth = np.array([0.0, 0.4e-6, np.nan, 1.2e-6, 2.0e-6])
    patches = PatchDepths(
        gray, depth, np.array([2, 5, 0, 8, 10]) * 1e-9, np.array([900, 800, 0, 800, 800]), 0.0
    )
    ok = np.isfinite(depth)
    curve = straight_curve(2e-6, gray[ok], depth[ok], n_levels=L, noise=3e-9)
    return curve, patches


def test_the_figure_draws_the_fit_at_every_level_and_each_measured_patch_with_its_sigma(fit):
    import matplotlib.pyplot as plt

    curve, patches = fit
    fig = curve_figure(curve, patches)
    ax = fig.axes[0]
    line = next(ln for ln in ax.get_lines() if ln.get_label() == "monotone PCHIP fit")
    np.testing.assert_array_equal(line.get_xdata(), np.arange(L))
    np.testing.assert_allclose(line.get_ydata(), 2.0 * np.arange(L) / (L - 1), rtol=1e-12)  # µm
    (bars,) = ax.containers
    points, _, (segments,) = bars.lines
    np.testing.assert_array_equal(points.get_xdata(), [0, 200, 600, 1023])  # the NaN patch is left out
    np.testing.assert_allclose(points.get_ydata(), [0.0, 0.4, 1.2, 2.0])
    spans = np.array([seg[:, 1] for seg in segments.get_segments()])  # (low, high) of each bar, µm
    np.testing.assert_allclose(
        spans, [[-0.002, 0.002], [0.395, 0.405], [1.192, 1.208], [1.99, 2.01]], atol=1e-12
    )
    assert ax.get_xlim() == (0, L - 1) and ax.get_xlabel() == "gray level" and ax.get_ylabel() == "depth (µm)"
    rms = np.sqrt(np.mean(curve.residuals**2)) * 1e9
    assert ax.get_title() == f"contrast curve: 4 patches, point σ 3.00 nm, rms residual {rms:.2f} nm"
    plt.close(fig)


def test_the_image_is_rgb_with_the_curve_and_the_patches_in_their_colours(fit):
    image = curve_image(*fit)
    assert image.shape == (600, 900, 3) and image.dtype == np.uint8
    near = lambda rgb: (np.abs(image.astype(int) - rgb).sum(-1) < 30).sum()  # noqa: E731
    assert near((30, 90, 220)) > 500 and near((210, 40, 40)) > 50
