"""Tiled processing: exact seams, array-likes (numpy, memmap, HDF5), executors, bounded memory."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import h5py
import numpy as np
import pytest
from scipy.ndimage import uniform_filter

from labflow.errors import InputError
from labflow.optics import tile_map, tiles

RNG = np.random.default_rng(0)
IMAGE = RNG.random((203, 317)).astype(np.float32)  # not a multiple of the tile: ragged last tiles


def box_blur(block: np.ndarray, tile) -> np.ndarray:
    """A 7x7 mean filter: each output pixel depends on input within 3 px, so halo 3 suffices."""
    return uniform_filter(block, size=7, mode="constant", cval=0.0)


def test_tiles_cover_the_array_once() -> None:
    cover = np.zeros(IMAGE.shape, dtype=int)
    for t in tiles(IMAGE.shape, (64, 100), halo=5):
        cover[t.core] += 1
        assert all(lo + hi <= 10 for lo, hi in t.pad)
    assert np.all(cover == 1)


@pytest.mark.parametrize("boundary", ["constant", "edge", "symmetric", "reflect"])
def test_tiled_equals_untiled_with_halo(boundary: str) -> None:
    scipy_mode = {"constant": "constant", "edge": "nearest", "symmetric": "reflect",
                  "reflect": "mirror"}[boundary]
    expected = uniform_filter(IMAGE, size=7, mode=scipy_mode)
    blur = lambda block, tile: uniform_filter(block, size=7, mode="constant")  # noqa: E731 - halo supplies the edge
    result = tile_map(blur, IMAGE, tile=(50, 64), halo=3, boundary=boundary)
    # same float32 sums in a different order: rounding only
    np.testing.assert_allclose(result, expected, rtol=0, atol=1e-6)


def test_too_small_halo_shows_seams() -> None:
    expected = uniform_filter(IMAGE, size=7, mode="constant")
    result = tile_map(box_blur, IMAGE, tile=(50, 64), halo=1)
    assert np.abs(result - expected).max() > 1e-2  # the test above would catch a halo bug


def test_hdf5_chunked_in_and_out_with_a_thread_pool(tmp_path) -> None:
    path = tmp_path / "height.h5"
    with h5py.File(path, "w") as f:
        f.create_dataset("height", data=IMAGE, chunks=(64, 64))
        out = f.create_dataset("blurred", shape=IMAGE.shape, dtype=np.float32, chunks=(64, 64))
        with ThreadPoolExecutor(max_workers=2) as pool:
            tile_map(box_blur, f["height"], out, tile=64, halo=3, executor=pool)
        np.testing.assert_allclose(out[...], uniform_filter(IMAGE, size=7, mode="constant"), atol=1e-6)


def test_memmap_with_upsampling_core_shaped_output(tmp_path) -> None:
    source = np.lib.format.open_memmap(tmp_path / "in.npy", mode="w+", dtype=np.float32, shape=IMAGE.shape)
    source[...] = IMAGE
    out = np.lib.format.open_memmap(tmp_path / "out.npy", mode="w+", dtype=np.float32, shape=(406, 634))

    def upsample_core(block: np.ndarray, tile) -> np.ndarray:
        return np.repeat(np.repeat(block, 2, axis=0), 2, axis=1)  # block-shaped x2: halo cropped by tile_map

    tile_map(upsample_core, source, out, tile=(40, 70), halo=2, scale=2)
    assert np.array_equal(out, np.repeat(np.repeat(IMAGE, 2, axis=0), 2, axis=1))


class CountingExecutor:
    """A map-only executor that records how many blocks it is handed at once."""

    def __init__(self) -> None:
        self.largest_batch = 0

    def map(self, fn, *iterables):
        batch = list(zip(*iterables))
        self.largest_batch = max(self.largest_batch, len(batch))
        return [fn(*args) for args in batch]


def test_map_executor_receives_bounded_batches() -> None:
    executor = CountingExecutor()
    result = tile_map(box_blur, IMAGE, tile=32, halo=3, executor=executor, max_in_flight=3)
    assert executor.largest_batch == 3
    np.testing.assert_allclose(result, uniform_filter(IMAGE, size=7, mode="constant"), atol=1e-6)


def test_submit_executor_keeps_at_most_max_in_flight_tiles_alive() -> None:
    alive, peak, lock = [0], [0], threading.Lock()

    def tracked(block: np.ndarray, tile) -> np.ndarray:
        return block * 2

    class TrackingPool(ThreadPoolExecutor):
        def submit(self, fn, *args):
            with lock:
                alive[0] += 1
                peak[0] = max(peak[0], alive[0])
            future = super().submit(fn, *args)
            original = future.result

            def result(timeout=None):
                value = original(timeout)
                with lock:
                    alive[0] -= 1
                return value

            future.result = result
            return future

    with TrackingPool(max_workers=2) as pool:
        out = tile_map(tracked, IMAGE, tile=16, executor=pool, max_in_flight=4)
    assert peak[0] == 4 and np.array_equal(out, IMAGE * 2)


def test_errors_name_the_problem() -> None:
    with pytest.raises(InputError, match="returned shape"):
        tile_map(lambda block, tile: block[:-1], IMAGE, tile=64)
    with pytest.raises(InputError, match="2-D"):
        tile_map(box_blur, IMAGE[None], tile=64)
    with pytest.raises(InputError, match="needs"):
        tile_map(box_blur, IMAGE, np.zeros((10, 10)), tile=64)
    with pytest.raises(InputError, match="neither submit"):
        tile_map(box_blur, IMAGE, tile=64, executor=object())


def test_dask_local_cluster() -> None:
    distributed = pytest.importorskip("dask.distributed",
                                      reason="dask.distributed is optional (extra 'distributed')")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            result = tile_map(box_blur, IMAGE, tile=64, halo=3, executor=client)
    np.testing.assert_allclose(result, uniform_filter(IMAGE, size=7, mode="constant"), atol=1e-6)
