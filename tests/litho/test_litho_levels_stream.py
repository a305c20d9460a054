"""Quantisation tile by tile (labflow.litho.levels.deepest, quantise_tiles): the whole map's levels,
errors and refusals, through linear levels and through the real pyMOE contrast curve."""

from __future__ import annotations

import numpy as np
import pytest

from labflow.errors import InputError
from labflow.litho.contrast_curve import fit_contrast_curve
from labflow.litho.levels import (
    Quantised,
    curve_level_map,
    deepest,
    linear_level_map,
    quantise_linear,
    quantise_through,
    quantise_tiles,
)
from labflow.optics.tiling import iter_tiles

TILE = (40, 50)  # does not divide the 97 x 131 maps


def blocks(depth: np.ndarray):
    """``(index, block)`` pairs of a map in tiles that do not divide it, as a record's tiles come."""
    for t in iter_tiles(depth.shape, TILE):
        yield t.core, depth[t.core]


def streamed(depth: np.ndarray, make) -> tuple[np.ndarray, object]:
    out = np.full(depth.shape, 65535, np.uint16)
    summary = quantise_tiles(make(deepest(b for _, b in blocks(depth))), blocks(depth), out)
    return out, summary


def same(whole: Quantised, gray: np.ndarray, summary) -> None:
    assert gray.tobytes() == whole.gray.tobytes()
    assert (summary.levels, summary.level_height) == (whole.levels, whole.level_height)
    assert summary.max_error == whole.max_error  # a maximum does not depend on the order
    assert summary.rms_error == pytest.approx(whole.rms_error, rel=1e-13)  # sums in another order


@pytest.mark.parametrize("level_height", [0.0, 3.3e-9])
def test_linear_levels_tile_by_tile_are_the_whole_maps(level_height):
    depth = np.random.default_rng(4).uniform(0, 2e-6, (97, 131))
    whole = quantise_linear(depth, 1024, level_height, "design:d")
    gray, summary = streamed(depth, lambda top: linear_level_map(top, 1024, level_height, "design:d"))
    same(whole, gray, summary)
    assert whole.rms_error == pytest.approx(whole.level_height / np.sqrt(12), rel=0.05)  # uniform on ±q/2


def test_levels_through_the_real_curve_tile_by_tile_are_the_whole_maps(shared_data):
    gray, thickness_um = np.loadtxt(shared_data / "calibration" / "pymoe_calibration_128_levels.csv",
                                    delimiter=",", unpack=True)
    curve = fit_contrast_curve(gray, -thickness_um * 1e-6, n_levels=128)
    reach = float(curve.forward(curve.invertible_levels[-1]))
    depth = np.random.default_rng(5).uniform(0, reach, (97, 131))
    whole = quantise_through(depth, curve, "design:d", "cal:pymoe")
    levels, summary = streamed(depth, lambda top: curve_level_map(top, curve, "design:d", "cal:pymoe"))
    same(whole, levels, summary)
    assert whole.level_height is None and whole.levels == 128 and levels.max() <= 127
    deeper = depth * 1.1
    with pytest.raises(InputError, match="µm of depth but cal:pymoe reaches") as in_memory:
        quantise_through(deeper, curve, "design:d", "cal:pymoe")
    with pytest.raises(InputError) as tiled:
        curve_level_map(deepest(b for _, b in blocks(deeper)), curve, "design:d", "cal:pymoe")
    assert str(tiled.value) == str(in_memory.value)


@pytest.mark.parametrize("depth, levels, level_height", [
    (np.zeros((3, 4)), 16, 0.0),  # flat
    (np.linspace(0, 1e-6, 12).reshape(3, 4), 8, 1e-7),  # needs 11 levels
    (np.ones((3, 4)), 1, 0.0),  # too few levels
])
def test_the_streamed_refusals_are_the_whole_maps(depth, levels, level_height):
    with pytest.raises(InputError) as whole:
        quantise_linear(depth, levels, level_height, "design:d")
    with pytest.raises(InputError) as tiled:
        linear_level_map(deepest(b for _, b in blocks(depth)), levels, level_height, "design:d")
    assert str(tiled.value) == str(whole.value)


def test_a_map_with_no_samples_is_refused():
    with pytest.raises(InputError, match="design:empty has no samples; nothing to write"):
        deepest(iter([np.zeros((0, 5))]), "design:empty")
