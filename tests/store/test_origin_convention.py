"""One origin convention: ``Grid.origin`` and a stored array's ``origin`` are both the position of
sample (0, 0), the centre of pixel (0, 0); the HDF5 axis coordinates are the sample positions."""

from __future__ import annotations

import h5py
import numpy as np

from labflow.optics import Grid
from labflow.recipes._runtime.runner import run_recipe
from labflow.store import Array
from tests.conftest import design_meta

PITCH, ORIGIN = (0.3e-6, 0.7e-6), (-1.234e-5, 3.21e-6)  # numbers no binary fraction holds exactly


def _axes(rec, name: str) -> tuple[np.ndarray, np.ndarray]:
    with h5py.File(rec.path, "r") as f:
        return f[f"entry/{name}/y"][()], f[f"entry/{name}/x"][()]


def test_record_to_grid_to_record_keeps_coordinates_exactly(store):
    z = np.arange(35.0).reshape(5, 7) * 1e-9
    first = store.put("design", "a", design_meta(), {"height": Array(z, "m", pitch=PITCH, origin=ORIGIN)})
    info = first.arrays["height"]
    grid = Grid(info.shape, info.pitch, info.origin)  # no conversion
    y, x = _axes(first, "height")
    assert np.array_equal(grid.y, y) and np.array_equal(grid.x, x)  # bit for bit
    again = store.put("design", "b", design_meta(),
                      {"height": Array(z, "m", pitch=grid.pitch, origin=grid.origin)})
    assert again.arrays["height"].origin == ORIGIN and again.arrays["height"].pitch == PITCH
    assert all(np.array_equal(a, b) for a, b in zip(_axes(again, "height"), (y, x)))


def test_axis_coordinates_are_sample_centres(store):
    rec = store.put("design", "a", design_meta(),
                    {"height": Array(np.zeros((4, 6)), "m", pitch=PITCH, origin=ORIGIN)})
    y, x = _axes(rec, "height")
    assert (y[0], x[0]) == ORIGIN  # sample (0, 0) sits at the origin, not half a pitch from it
    assert np.allclose(np.diff(y), PITCH[0], rtol=1e-12) and np.allclose(np.diff(x), PITCH[1], rtol=1e-12)
    grid = Grid((4, 6), PITCH, ORIGIN)
    assert grid.corner == (ORIGIN[0] - PITCH[0] / 2, ORIGIN[1] - PITCH[1] / 2)  # where pixel (0, 0) begins


def test_a_stored_lens_is_centred_on_the_optical_axis(store):
    """design.fresnel-lens stores the grid it designed on: with an odd size its middle sample is at
    x = y = 0 and the height is symmetric about it (r = 0 is the lens centre; no sample lies on the
    rim r = D/2, where rounding would decide inside or outside)."""
    (lens,) = run_recipe(store, "design.fresnel-lens", {  # 41 x 41 samples
        "focal_length_m": 1e-3, "diameter_m": 39e-6, "window_m": 41e-6, "pitch_m": 1e-6}).outputs
    y, x = _axes(lens, "height")
    assert len(x) % 2 == 1 and x[len(x) // 2] == 0.0 and y[len(y) // 2] == 0.0
    h = lens.read("height")
    assert np.allclose(h, h[::-1, ::-1], rtol=0, atol=1e-12 * np.abs(h).max())
