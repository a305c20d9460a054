"""Integer model options: any whole number is taken, anything else is one InputError line."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from labflow.errors import InputError
from labflow.litho.registry import build_model


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan])
def test_an_infinite_or_nan_option_is_refused_in_one_line(value):
    """int(inf) raised OverflowError and int(nan) ValueError: a traceback, not a message."""
    with pytest.raises(InputError, match=r"litho model 'neural' option 'f0' must be int; got") as info:
        build_model("neural", f0=value, fi=4, n_blocks=1, r=2)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("value, expected", [(8, 8), (8.0, 8), (np.int64(8), 8), (np.float32(8), 8)])
def test_whole_numbers_of_any_numeric_type_are_ints(value, expected):
    model = build_model("neural", f0=value, fi=4, n_blocks=1, r=value if value == 8 else 2)
    assert model.f0 == expected and type(model.f0) is int and type(model.r) is int


@pytest.mark.parametrize("value, words", [(True, "must be int; got True"), (7.5, "must be int; got 7.5"),
                                          (np.float64(0.5), "must be int; got np.float64(0.5)"),
                                          ("8", "must be int; got '8'"), (None, "must be int; got None"),
                                          (0, "is 0; it must be at least 1")])
def test_anything_else_is_refused(value, words):
    with pytest.raises(InputError, match=rf"option 'f0' {re.escape(words)}"):
        build_model("neural", f0=value, fi=4, n_blocks=1, r=2)
