"""The depth gray levels write (library, used by simulate.psf tile by tile) and the range check over tiles."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.errors import InputError
from labflow.litho.contrast_curve import fit_contrast_curve
from labflow.litho.written import written_depth

GRAY = np.arange(20, 236, 24, dtype=float)  # 9 measured levels of a 256-level writer
DEPTH = 1.2e-6 * np.clip((GRAY - 30) / 170, 0, 1)  # dead zone below 30, saturation from 200


def test_linear_levels_and_the_measured_curve() -> None:
    gray = np.array([[0, 1], [255, 17]], np.uint16)
    np.testing.assert_array_equal(written_depth(gray, 4e-9), gray.astype(float) * 4e-9)
    assert written_depth(gray, 4e-9).dtype == np.float64
    curve = fit_contrast_curve(GRAY, DEPTH, n_levels=256)
    np.testing.assert_allclose(written_depth(GRAY, curve=curve), DEPTH, atol=2e-9)  # the curve's own points
    with pytest.raises(InputError, match="needs its level height or its contrast curve"):
        written_depth(gray)


def test_the_range_check_counts_over_tiles_as_over_the_whole() -> None:
    curve = fit_contrast_curve(GRAY, DEPTH, n_levels=256)
    gray = np.tile(np.arange(0, 256, dtype=np.uint16), (6, 1))  # 6 x 256, levels 0..255
    with pytest.raises(InputError) as whole:
        curve.require_in_range(gray, "layout:x@1")
    with pytest.raises(InputError) as tiled:
        curve.require_in_range((gray[i:i + 2, j:j + 100] for i in range(0, 6, 2) for j in range(0, 256, 100)),
                               "layout:x@1")
    outside = 6 * (20 + (255 - 212))  # below 20 and above 212 (the highest measured level)
    assert str(tiled.value) == str(whole.value)
    assert f"{outside} of {gray.size} pixels" in str(whole.value) and "(found 0..255)" in str(whole.value)
    curve.require_in_range((gray[:, 20:213][i:i + 1] for i in range(6)), "layout:x@1")  # all inside: passes
