"""Integer model options: any whole number is taken, anything else is one InputError line."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labflow.errors import InputError
from labflow.litho.base import check_int
from labflow.litho.registry import build_model


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan])
def test_an_infinite_or_nan_option_is_refused_in_one_line(value):
    """int(inf) raised OverflowError and int(nan) ValueError: a traceback, not a message."""
    with pytest.raises(InputError, match=r"initial features f0 must be an integer >= 1; got") as info:
        build_model("neural", f0=value, fi=4, n_blocks=1, r=2)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("value, expected", [(8, 8), (8.0, 8), (np.int64(8), 8), (np.float32(8), 8)])
def test_whole_numbers_of_any_numeric_type_are_ints(value, expected):
    assert check_int("f0", value) == expected and type(check_int("f0", value)) is int


@pytest.mark.parametrize("value", [True, 7.5, np.float64(0.5), "8", None, 0])
def test_anything_else_is_refused(value):
    with pytest.raises(InputError, match=r"f0 must be an integer >= 1"):
        check_int("f0", value)
