"""Pool-adjacent-violators against SciPy's isotonic regression."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import isotonic_regression

from labflow.litho.isotonic import pool_adjacent_violators

values = st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=40)


@settings(max_examples=200, deadline=None)
@given(values, st.data())
def test_matches_scipy_weighted(y, data):
    w = np.array(data.draw(st.lists(st.floats(0.01, 100), min_size=len(y), max_size=len(y))))
    fit, starts = pool_adjacent_violators(np.array(y), w)
    expected = isotonic_regression(y, weights=w).x
    np.testing.assert_allclose(fit, expected, rtol=1e-9, atol=1e-9 * (1 + np.abs(expected).max()))
    block_values = fit[starts]
    assert starts[0] == 0 and np.all(np.diff(starts) > 0)
    assert np.all(np.diff(block_values) > 0)  # strictly increasing blocks


def test_monotone_input_is_left_alone():
    y = np.array([0.0, 1.0, 2.5, 7.0])
    fit, starts = pool_adjacent_violators(y)
    np.testing.assert_array_equal(fit, y)
    np.testing.assert_array_equal(starts, [0, 1, 2, 3])


def test_violators_pool_to_their_weighted_mean():
    fit, starts = pool_adjacent_violators(np.array([1.0, 3.0, 2.0, 4.0]), np.array([1.0, 1.0, 3.0, 1.0]))
    np.testing.assert_allclose(fit, [1.0, 2.25, 2.25, 4.0])
    np.testing.assert_array_equal(starts, [0, 1, 3])
