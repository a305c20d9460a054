"""Blosc2 frame headers read from their bytes, and frames decoded by hdf5plugin's c-blosc2.

The oracle is what the HDF5 filter wrote: the frames are stored chunks of h5py datasets, and their
declared shapes are the datasets' chunk shapes.
"""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest

from labflow.store import blosc2_frame
from labflow.store.blosc2_frame import FrameError, layout
from labflow.store.h5layout import filters
from labflow.store.parallel_read import _decoder


def _frames(path, data: np.ndarray, chunks: tuple[int, ...]) -> list[bytes]:
    """Every stored chunk of a Blosc2 + fletcher32 dataset of ``data``, without its 4 checksum bytes."""
    with h5py.File(path, "w") as f:
        ds = f.create_dataset("d", data=data, chunks=chunks, **filters("blosc2-lz4"))
        starts = [range(0, n, c) for n, c in zip(data.shape, chunks)]
        grid = np.stack(np.meshgrid(*starts, indexing="ij"), -1).reshape(-1, data.ndim)
        return [ds.id.read_direct_chunk(tuple(int(v) for v in corner))[1][:-4] for corner in grid]


def _data(shape: tuple[int, ...], dtype: type) -> np.ndarray:
    return (np.random.default_rng(7).random(shape) * 1000).astype(dtype)


@pytest.mark.parametrize(("shape", "dtype", "chunks"), [
    ((1024, 1024), np.float32, (512, 512)),
    ((700, 900), np.uint16, (300, 700)),  # blocks padded past the chunk
    ((4, 64, 96), np.float64, (1, 64, 96)),
])
def test_an_n_dimensional_frame_declares_the_chunk_it_holds(tmp_path, shape, dtype, chunks):
    data = _data(shape, dtype)
    for frame in _frames(tmp_path / "f.h5", data, chunks):
        got = layout(frame)
        assert got.shape == chunks and got.chunkshape == chunks
        assert got.typesize == data.itemsize
        assert got.blockshape is not None and len(got.blockshape) == len(chunks)
        grid = [math.ceil(c / b) for c, b in zip(chunks, got.blockshape)]
        assert got.nbytes == math.prod(grid) * math.prod(got.blockshape) * data.itemsize
        decoded = np.empty(got.nbytes, np.uint8)
        _decoder().decode(np.frombuffer(frame, np.uint8), got.nbytes, decoded)


def test_a_one_dimensional_frame_is_the_chunk_in_order(tmp_path):
    data = _data((300_000,), np.float64)
    frame = _frames(tmp_path / "f.h5", data, (131_072,))[0]
    got = layout(frame)
    assert got.shape is None and got.nbytes == 131_072 * 8 and got.typesize == 8
    decoded = np.empty(got.nbytes, np.uint8)
    _decoder().decode(np.frombuffer(frame, np.uint8), got.nbytes, decoded)
    np.testing.assert_array_equal(decoded.view(np.float64), data[:131_072])


def test_the_layout_cache_answers_as_a_fresh_parse(tmp_path):
    frames = _frames(tmp_path / "f.h5", _data((700, 900), np.uint16), (300, 700))
    known: dict[bytes, blosc2_frame.Layout] = {}
    assert [layout(f, known) for f in frames] == [layout(f) for f in frames]
    assert len(known) < len(frames)  # the chunks of one dataset share their layout
    longer = frames[0] + b"\0"  # the same header, one byte more than its declared frame size
    with pytest.raises(FrameError, match="frame size"):
        layout(longer, known)


def test_every_damaged_or_cut_header_is_refused_or_read_never_crashes(tmp_path):
    frame = _frames(tmp_path / "f.h5", _data((1024, 1024), np.float32), (512, 512))[0]
    header_size = int.from_bytes(frame[11:15], "big")
    intact = layout(frame)
    refused = 0
    for i in range(header_size):
        for flip in (0x01, 0x80, 0xFF):
            damaged = bytearray(frame)
            damaged[i] ^= flip
            try:
                got = layout(bytes(damaged))
            except FrameError:
                refused += 1
            else:  # a flip in a field the layout does not use (flags, thread counts, filters)
                assert isinstance(got, blosc2_frame.Layout)
    assert refused > header_size  # most flips are seen
    for n in range(header_size + 1):
        with pytest.raises(FrameError):
            layout(frame[:n])
    assert layout(frame) == intact


def test_the_decoder_refuses_a_wrong_size_and_what_is_not_a_frame(tmp_path):
    frame = np.frombuffer(_frames(tmp_path / "f.h5", _data((1024, 1024), np.float32), (512, 512))[0],
                          np.uint8)
    nbytes = layout(frame.data).nbytes
    out = np.empty(nbytes, np.uint8)
    with pytest.raises(FrameError, match="decoded to"):
        _decoder().decode(frame, nbytes - 1, out)
    with pytest.raises(FrameError, match="does not read"):
        _decoder().decode(np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8), 1000, out)
    with pytest.raises(FrameError, match="too small"):
        _decoder().decode(frame, nbytes + 1, out)
