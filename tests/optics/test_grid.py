"""Grid geometry and integer-ratio resampling."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from labflow.errors import InputError, SamplingError
from labflow.optics import Grid, resample


def test_centered_grid_puts_sample_n_half_on_axis() -> None:
    grid = Grid.centered((4, 5), (2e-6, 1e-6))
    assert grid.y[2] == pytest.approx(0.0, abs=1e-18) and grid.x[2] == pytest.approx(0.0, abs=1e-18)
    assert np.allclose(np.diff(grid.x), 1e-6) and grid.extent == pytest.approx((8e-6, 5e-6))


def test_grid_is_frozen_and_validated() -> None:
    grid = Grid((2, 2), (1e-6, 1e-6))
    with pytest.raises(AttributeError):
        grid.shape = (3, 3)  # type: ignore[misc]
    with pytest.raises(InputError, match="pitch"):
        Grid((2, 2), (0.0, 1e-6))


def test_resampled_grid_keeps_the_footprint() -> None:
    design = Grid((10, 6), (2e-6, 2e-6), origin=(-7e-6, 3e-6))
    sim = design.resampled(0.25e-6)
    assert sim.shape == (80, 48) and sim.extent == pytest.approx(design.extent)
    assert sim.corner == pytest.approx(design.corner, rel=0, abs=1e-18)  # the same footprint
    # origin is sample (0, 0): the fine grid's first sample is 3.5 fine pitches inside the coarse one's
    assert sim.origin == pytest.approx((-7e-6 - 3.5 * 0.25e-6, 3e-6 - 3.5 * 0.25e-6), rel=0, abs=1e-18)
    # pixel centres of the fine grid average to the coarse centres
    assert np.allclose(sim.x.reshape(6, 8).mean(axis=1), design.x)


def test_non_integer_ratio_names_both_pitches() -> None:
    with pytest.raises(SamplingError, match=r"1\.5e-06 m to 1e-06 m.*1\.5"):
        Grid((4, 4), 1.5e-6 * np.ones(2)).resampled(1e-6)


def test_footprint_that_is_not_whole_coarse_pixels_is_refused() -> None:
    with pytest.raises(SamplingError, match="whole number"):
        Grid((5, 4), (1e-6, 1e-6)).resampled(2e-6)


@pytest.mark.parametrize("as_tensor", [False, True])
def test_upsample_then_area_downsample_is_identity(as_tensor: bool) -> None:
    coarse = Grid((3, 4), (2e-6, 2e-6))
    fine = coarse.resampled(0.5e-6)
    values = np.arange(12.0).reshape(3, 4)
    values = torch.tensor(values) if as_tensor else values
    up = resample(values, coarse, fine, "nearest")
    assert up.shape == (12, 16)
    assert float(up[5, 9]) == float(values[1, 2])  # fine px (5, 9) lies in coarse (1, 2)
    back = resample(up, fine, coarse, "area")
    assert np.array_equal(np.asarray(back), np.asarray(values))


def test_area_downsample_conserves_the_integral_and_nearest_picks_block_centre() -> None:
    fine = Grid((4, 6), (1e-6, 1e-6))
    coarse = fine.resampled((2e-6, 3e-6))
    values = np.random.default_rng(0).random((2, 4, 6))
    area = resample(values, fine, coarse, "area")
    assert area.shape == (2, 2, 2)
    assert area.sum() * 6 == pytest.approx(values.sum())
    nearest = resample(values, fine, coarse, "nearest")
    assert nearest[1, 1, 0] == values[1, 3, 1]  # block rows 2-3, cols 0-2: offsets (1, 1)


def test_mixed_up_and_down_per_axis() -> None:
    source = Grid((4, 4), (1e-6, 2e-6))
    target = source.resampled((2e-6, 1e-6))
    out = resample(np.ones((4, 4)), source, target, "area")
    assert out.shape == (2, 8) and np.all(out == 1)


def test_resample_refuses_a_target_with_another_footprint() -> None:
    source = Grid((4, 4), (1e-6, 1e-6))
    with pytest.raises(InputError, match="footprint"):
        resample(np.ones((4, 4)), source, Grid((4, 4), (0.5e-6, 0.5e-6)))
    with pytest.raises(InputError, match="spatial shape"):
        resample(np.ones((3, 4)), source, source.resampled(0.5e-6))
