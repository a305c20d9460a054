"""Wanted depth -> gray levels (labflow.litho.levels), against analytic curves and quantisation theory."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.errors import InputError
from labflow.litho.contrast_curve import ContrastCurve
from labflow.litho.levels import (
    level_table,
    mean_per_level,
    quantise_linear,
    quantise_through,
)
from tests.conftest import straight_curve

L = 1024
FULL = 1e-6  # metres written by the top level of the linear curve


def linear_curve(lo: int = 0, full: float = FULL) -> ContrastCurve:
    """A measured curve that is exactly depth = full · g / (L − 1), measured over gray lo..L−1.

    Two knots: the monotone PCHIP through them is the straight line, so forward() is known exactly.
    """
    return straight_curve(full, [lo, (lo + L - 1) / 2, L - 1], n_levels=L)


def test_linear_quantisation_error_is_uniform_over_half_a_step():
    """Rounding a smooth spread of depths to steps q leaves errors uniform on ±q/2: RMS q/√12."""
    depth = np.random.default_rng(1).uniform(0, 3e-6, 200_000)
    q = quantise_linear(depth, L)
    step = depth.max() / (L - 1)
    assert q.level_height == pytest.approx(step, rel=1e-15) and q.levels == L
    assert q.gray.dtype == np.uint16 and q.gray.max() == L - 1  # the deepest pixel gets the top level
    error = q.gray * step - depth
    assert np.abs(error).max() <= step / 2 * (1 + 1e-9)
    assert q.max_error == pytest.approx(np.abs(error).max(), rel=1e-12)
    # 2e5 samples: the RMS estimate of a uniform error is good to ~0.2 %; 1 % is a safe bound
    assert q.rms_error == pytest.approx(step / np.sqrt(12), rel=0.01)


def test_linear_quantisation_refuses_what_the_writer_cannot_write():
    with pytest.raises(InputError, match="a writer needs at least 2"):
        quantise_linear(np.ones(4), 1)
    with pytest.raises(InputError, match=r"design:flat is flat \(max height 0.0 m\); nothing to write"):
        quantise_linear(np.zeros(4), L, where="design:flat")
    with pytest.raises(InputError, match=r"needs 11 levels of 1e-07 m; the writer has 8"):
        quantise_linear(np.array([0.0, 1e-6]), 8, level_height=1e-7)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_depth_that_is_not_finite_gets_no_level(bad):
    """NaN or infinity would round to some uint16 level and a plausible layout: refused instead."""
    depth = np.array([[0.0, 1e-7], [bad, 5e-7]])
    with pytest.raises(InputError, match="design:x holds NaN or infinite depths"):
        quantise_linear(depth, L, where="design:x")
    with pytest.raises(InputError, match="design:x holds NaN or infinite depths"):
        quantise_through(depth, linear_curve(), "design:x")


def test_a_depth_above_the_resist_surface_is_refused_not_wrapped():
    """-1 step would be uint16 65535, the deepest level; a rounding crumb below 0 is level 0."""
    with pytest.raises(InputError, match=r"design:x reaches -2e-09 m, below the resist surface"):
        quantise_linear(np.array([0.0, 1e-6, -2e-9]), L, where="design:x")
    q = quantise_linear(np.array([0.0, 1e-6, -1e-18]), L)
    assert q.gray.tolist() == [0, L - 1, 0]


def test_quantisation_through_a_curve_leaves_at_most_half_a_level():
    curve = linear_curve()
    depth = np.random.default_rng(2).uniform(0, FULL, (50, 40))
    q = quantise_through(depth, curve)
    assert q.levels == L and q.level_height is None and q.gray.shape == depth.shape
    error = curve.forward(q.gray) - depth
    assert np.abs(error).max() <= FULL / (L - 1) / 2 * (1 + 1e-9)
    assert q.rms_error == pytest.approx(np.sqrt(np.mean(error**2)), rel=1e-9)
    with pytest.raises(InputError, match=r"design:deep needs 1.2000 µm of depth but cal:c reaches 1.0000 µm"):
        quantise_through(np.array([0.0, 1.2e-6]), curve, "design:deep", "cal:c")


def test_level_table_has_half_steps_and_marks_the_calibrated_range():
    table = level_table(linear_curve(lo=100))
    step = FULL / (L - 1)
    np.testing.assert_allclose(table.depth, step * np.arange(L), rtol=1e-12, atol=1e-21)
    np.testing.assert_allclose(table.quantisation_error[:-1], step / 2, rtol=1e-9)
    assert table.quantisation_error[-1] == 0
    assert not table.calibrated[:100].any() and table.calibrated[100:].all()


def test_mean_per_level_tile_by_tile_equals_the_whole_map():
    rng = np.random.default_rng(3)
    gray = rng.integers(0, 6, (40, 30))
    gray[gray == 4] = 5  # level 4 unused
    value = rng.normal(size=gray.shape)
    tiles = [
        (gray[r : r + 16, c : c + 16], value[r : r + 16, c : c + 16]) for r in (0, 16, 32) for c in (0, 16)
    ]
    means = mean_per_level(tiles, 8)
    for g in (0, 1, 2, 3, 5):
        assert means[g] == pytest.approx(value[gray == g].mean(), rel=1e-12)
    assert np.isnan(means[[4, 6, 7]]).all()
    with pytest.raises(InputError, match="differ in shape"):
        mean_per_level([(gray, value[:5])], 8)
