"""A simulation read in tiles and windows gives the channel PSFs, centroids and alignment of the whole one."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from labflow.capture import compare as cmp
from labflow.capture.sim_cells import streamed_cells

WAVELENGTHS = [450e-9, 550e-9, 560e-9, 650e-9]  # G holds two: its PSF is their mean


def _stack(shape=(4, 300, 260), centre=(170.3, 95.8), sigmas=(6.0, 5.0, 5.5, 7.0)) -> np.ndarray:
    """Gaussian PSFs off the window's centre, each summing to 1 (float32, as a simulation stores them)."""
    y, x = np.indices(shape[1:])
    r2 = (y - centre[0]) ** 2 + (x - centre[1]) ** 2
    stack = np.stack([np.exp(-r2 / (2 * s**2)) for s in sigmas])
    return (stack / stack.sum(axis=(1, 2), keepdims=True)).astype(np.float32)


def _tiles(a: np.ndarray, tile: tuple[int, int]):
    for y, x in itertools.product(range(0, a.shape[-2], tile[0]), range(0, a.shape[-1], tile[1])):
        index = (slice(None), slice(y, min(y + tile[0], a.shape[-2])),
                 slice(x, min(x + tile[1], a.shape[-1])))
        yield index, a[index]


def test_tiles_give_the_energy_and_centroid_of_the_whole_channel():
    stack = _stack()
    whole = cmp.channel_psfs(stack, WAVELENGTHS)
    streamed = streamed_cells(_tiles(stack, (37, 53)), lambda index: stack[index], stack.shape, WAVELENGTHS)
    assert set(streamed) == set(whole) == {"R", "G", "B"}
    for name, psf in whole.items():
        ref = cmp.Cells.of(psf)
        got = streamed[name]
        assert got.shape == ref.shape
        assert got.total == pytest.approx(ref.total, rel=1e-12)
        np.testing.assert_allclose(got.centroid_px, ref.centroid_px, rtol=1e-12)
        rows, cols = slice(150, 190), slice(80, 120)
        np.testing.assert_array_equal(got.region(rows, cols), psf[rows, cols])


def test_a_single_wavelength_simulation_reads_as_a_plane():
    plane = _stack()[1]
    tiles = ((index[1:], block[0]) for index, block in _tiles(plane[None], (64, 64)))  # (rows, cols) tiles
    streamed = streamed_cells(tiles, lambda index: plane[index], plane.shape, [550e-9])
    assert set(streamed) == {"G"}
    assert streamed["G"].total == pytest.approx(float(plane.astype(np.float64).sum()), rel=1e-12)
    np.testing.assert_array_equal(streamed["G"].region(slice(0, 10), slice(5, 9)), plane[0:10, 5:9])


def test_alignment_through_windows_equals_the_in_memory_one_and_reads_little():
    """The measured crop: the G PSF itself on 4x coarser pixels, 0.3 px off a pixel centre."""
    stack = _stack()
    psf = cmp.channel_psfs(stack, WAVELENGTHS)["G"]
    offset = (170.3 + 0.5 - (10 + 0.5 + 0.3) * 4.0, 95.8 + 0.5 - (10 + 0.5 - 0.2) * 4.0)
    measured = cmp.pixel_integrate(psf, (1.0, 1.0), (20, 20), (4.0, 4.0), offset)
    reads: list[int] = []

    def region(index):
        reads.append(int(np.prod(stack[index].shape[-2:])))
        return stack[index]

    cells = streamed_cells(_tiles(stack, (100, 100)), region, stack.shape, WAVELENGTHS)["G"]
    got, coverage = cmp.align_to(cells, (1.0, 1.0), measured, (4.0, 4.0))
    ref, ref_coverage = cmp.align_to(psf, (1.0, 1.0), measured, (4.0, 4.0))
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-15)
    assert coverage == pytest.approx(ref_coverage, rel=1e-12)
    np.testing.assert_allclose(got, measured, atol=1e-3 * measured.max())  # it found the placement
    # one window: the 80 cells the crop spans, with half as many again on each side
    assert len(reads) == 1 and reads[0] <= (2 * 80 + 2) ** 2 < 0.4 * psf.size


def test_a_simulated_channel_without_energy_is_one_line_error():
    stack = np.zeros((1, 40, 40), np.float32)
    cells = streamed_cells(_tiles(stack, (16, 16)), lambda index: stack[index], stack.shape, [550e-9])
    with pytest.raises(cmp.InputError, match="no energy"):
        cmp.compare({"G": np.ones((8, 8))}, 4e-6, cells, (1e-6, 1e-6))
