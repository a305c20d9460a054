"""Small pieces around the contrast curve: the master's depth map, fit statistics, the pitch ratio."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.errors import InputError
from labflow.litho.base import upsample_ratio
from labflow.litho.contrast_curve import PatchDepths, depth_map
from tests.conftest import straight_curve


def test_the_master_s_depth_is_minus_its_height_where_measured():
    height = np.array([[-1e-7, 2e-8], [np.nan, 0.0]])
    np.testing.assert_array_equal(depth_map(height), [[1e-7, -2e-8], [np.nan, -0.0]])
    valid = np.array([[True, False], [False, True]])
    np.testing.assert_array_equal(depth_map(height, valid), [[1e-7, np.nan], [np.nan, 0.0]])


def test_residual_statistics_and_measured_patches():
    gray = np.array([0.0, 300.0, 600.0, 1023.0])
    depth = np.array([0.0, 0.3e-6 + 4e-9, 0.6e-6 - 2e-9, 1.023e-6])  # a line of 1 nm per level, two misses
    curve = straight_curve(1.023e-6, gray, depth)
    assert curve.rms_residual == pytest.approx(np.sqrt((16 + 4) / 4) * 1e-9, rel=1e-6)
    assert curve.max_abs_residual == pytest.approx(4e-9, rel=1e-6)
    patches = PatchDepths(gray, np.array([0.0, np.nan, 1e-7, np.nan]), np.zeros(4), np.ones(4), 0.0)
    assert patches.measured.tolist() == [True, False, True, False] and patches.n_measured == 2


def test_the_upsample_ratio_is_one_allowed_integer_on_both_axes():
    assert upsample_ratio([1e-6, 1e-6], [0.25e-6, 0.25e-6]) == 4
    assert upsample_ratio((2e-6, 2e-6), (2e-6, 2e-6)) == 1
    with pytest.raises(
        InputError,
        match=r"dataset:d: input pitch \[1e-06, 1e-06\] m / output pitch "
        r"\[3.333e-07, 3.333e-07\] m = \['3', '3'\] is not one integer ratio",
    ):
        upsample_ratio([1e-6, 1e-6], [3.333e-7, 3.333e-7], "dataset:d")
    with pytest.raises(InputError, match="is not one integer ratio in"):
        upsample_ratio([1e-6, 1e-6], [0.5e-6, 0.25e-6])
