"""Whole-array reads of the default codec (Blosc2 + fletcher32): chunks checked and decoded in threads.

HDF5 runs a dataset's filter pipeline one chunk at a time in the calling thread, so an h5py read of
a Blosc2 + fletcher32 array keeps one core busy (``benchmarks/results/store_io.json``,
``read_breakdown``). Here HDF5's chunk index gives each chunk's place in the file, and each of a
few threads takes a run of chunks (its own part of the output): it reads each chunk with ``pread``,
checks its Fletcher-32 (:mod:`labflow.store.fletcher32`), decodes its Blosc2 frame
(:mod:`labflow.store.blosc2_frame`: the c-blosc2 of hdf5plugin's filter) and copies its blocks
into place, all four without the GIL (numpy and ctypes let go of it).

:func:`read_parallel` reads only what it fully understands: the filter pipeline exactly Blosc2 then
fletcher32, every chunk stored with both, frames of the declared shape and item size, every checksum
matching. Anything else makes it return False, and the caller reads through h5py instead, whose own
filters then decide (and report damage as they always have).
"""

from __future__ import annotations

import functools
import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import h5py
import numpy as np

from labflow.store import blosc2_frame, h5layout  # noqa: F401  (h5layout registers the filter first)
from labflow.store.fletcher32 import fletcher32_matches

MIN_BYTES = 8 << 20  # smaller arrays read through h5py (as quick: no threads to start)

BLOSC2_FILTER = 32026  # the HDF5 filter id registered for Blosc2


class _Unexpected(Exception):
    """A chunk this reader does not decode; the array is read through h5py instead."""


@functools.cache
def _decoder() -> blosc2_frame.Decoder:
    return blosc2_frame.Decoder()


def threads() -> int:
    """Worker threads of a read: one per core, at most 4."""
    return min(4, os.cpu_count() or 1)


def _chunk_index(ds: h5py.Dataset) -> list[tuple[tuple[int, ...], int, int]] | None:
    """``(offset, file position, stored size)`` of every chunk, or None if this reader does not apply."""
    dcpl = ds.id.get_create_plist()
    pipeline = [dcpl.get_filter(i)[0] for i in range(dcpl.get_nfilters())]
    native = ds.dtype.kind in "biufc" and ds.dtype.isnative
    if (ds.chunks is None or pipeline != [BLOSC2_FILTER, h5py.h5z.FILTER_FLETCHER32] or not native
            or ds.file.id.get_create_plist().get_userblock() != 0):
        return None
    found: list[tuple[tuple[int, ...], int, int, int]] = []
    ds.id.chunk_iter(lambda c: found.append((c.chunk_offset, c.filter_mask, c.byte_offset, c.size)))
    expected = math.prod(math.ceil(n / c) for n, c in zip(ds.shape, ds.chunks))
    if len(found) != expected or any(mask for _, mask, _, _ in found):
        return None  # chunks never written (fill value) or stored with a filter skipped
    return sorted((offset, position, size) for offset, _, position, size in found)


def _blocks(frame: blosc2_frame.Layout, chunk: tuple[int, ...], itemsize: int) -> tuple[int, ...]:
    """The block shape of a stored chunk's frame, checked against the dataset (or :class:`_Unexpected`)."""
    if frame.shape is None:  # a frame without the n-dimensional layer: the chunk in C order
        blocks = chunk
    elif (frame.shape == chunk and frame.chunkshape == chunk and frame.blockshape is not None
          and len(frame.blockshape) == len(chunk)):
        blocks = frame.blockshape
    else:
        raise _Unexpected
    grid = [math.ceil(c / b) for c, b in zip(chunk, blocks)]
    if frame.typesize != itemsize or frame.nbytes != math.prod(grid) * math.prod(blocks) * itemsize:
        raise _Unexpected
    return blocks


class _Reader:
    """One whole-array read: the output, the open file and each thread's buffers."""

    def __init__(self, fd: int, out: np.ndarray, chunk: tuple[int, ...], decoder: blosc2_frame.Decoder):
        self.fd, self.out, self.chunk, self.decoder = fd, out, chunk, decoder
        self.local = threading.local()
        self.layouts: dict[bytes, blosc2_frame.Layout] = {}

    def _buffer(self, name: str, nbytes: int) -> np.ndarray:
        buf = getattr(self.local, name, None)
        if buf is None or buf.size < nbytes:
            buf = np.empty(nbytes, np.uint8)
            setattr(self.local, name, buf)
        return buf[:nbytes]

    def chunks_into_place(self, chunks: list[tuple[tuple[int, ...], int, int]]) -> None:
        """Place a run of chunks (in C order of their offsets: one part of the output)."""
        for chunk in chunks:
            self.chunk_into_place(*chunk)

    def chunk_into_place(self, offset: tuple[int, ...], position: int, size: int) -> None:
        """Read, check, decode and place one stored chunk (raises :class:`_Unexpected`)."""
        stored = self._buffer("stored", size)
        if size <= 4 or os.preadv(self.fd, [stored.data], position) != size:
            raise _Unexpected
        if not fletcher32_matches(stored[:-4], stored[-4:].tobytes()):
            raise _Unexpected  # h5py's read reports the damage
        frame = stored[:-4]
        try:
            layout = blosc2_frame.layout(frame.data, self.layouts)
            blocks = _blocks(layout, self.chunk, self.out.itemsize)
            decoded = self._buffer("decoded", layout.nbytes)
            self.decoder.decode(frame, layout.nbytes, decoded)
        except blosc2_frame.FrameError as e:
            raise _Unexpected from e
        self._place(decoded.view(self.out.dtype), offset, blocks)

    def _place(self, decoded: np.ndarray, offset: tuple[int, ...], blocks: tuple[int, ...]) -> None:
        """Copy the decoded blocks of the chunk at ``offset`` into the output, in one numpy copy."""
        grid = [math.ceil(c / b) for c, b in zip(self.chunk, blocks)]
        ndim = len(blocks)
        # (g_0, .., g_d-1, b_0, .., b_d-1) as (g_0, b_0, g_1, b_1, ..): the padded chunk, axis by axis
        tiles = decoded.reshape(*grid, *blocks).transpose([k for a in range(ndim) for k in (a, ndim + a)])
        valid = [min(c, n - o) for c, n, o in zip(self.chunk, self.out.shape, offset)]
        region = self.out[tuple(slice(o, o + v) for o, v in zip(offset, valid))]
        if all(v == g * b for v, g, b in zip(valid, grid, blocks)):
            np.reshape(region, tiles.shape, copy=False)[...] = tiles
        else:  # blocks padded past the chunk, or a chunk past the array's edge
            region[...] = tiles.reshape([g * b for g, b in zip(grid, blocks)])[tuple(map(slice, valid))]


def read_parallel(path: Path, ds: h5py.Dataset, out: np.ndarray) -> bool:
    """Fill ``out`` with dataset ``ds`` of file ``path`` in parallel threads; False if not applicable.

    ``out`` must have the dataset's shape and dtype. On False its contents are undefined and the
    caller reads the dataset through h5py.
    """
    index = _chunk_index(ds) if out.nbytes >= MIN_BYTES else None
    if index is None or out.shape != ds.shape or out.dtype != ds.dtype:
        return False
    fd = os.open(path, os.O_RDONLY)
    try:
        reader = _Reader(fd, out, tuple(ds.chunks), _decoder())
        n = threads()  # each thread a contiguous run of chunks: its own part of the output
        share = math.ceil(len(index) / n)
        runs = [index[k:k + share] for k in range(0, len(index), share)]
        with ThreadPoolExecutor(n) as pool:
            list(pool.map(reader.chunks_into_place, runs))
    except (_Unexpected, blosc2_frame.FrameError, OSError):
        return False
    finally:
        os.close(fd)
    return True
