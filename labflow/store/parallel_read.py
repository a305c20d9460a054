"""Whole-array reads of the default codec (Blosc2 + fletcher32): chunks checked and decoded in threads.

HDF5 runs a dataset's filter pipeline one chunk at a time in the calling thread, so an h5py read of
a Blosc2 + fletcher32 array keeps one core busy (``benchmarks/results/store_io.json``,
``read_breakdown``). Here HDF5's chunk index gives each chunk's place in the file, and a pool of
threads reads each chunk with ``pread``, checks its Fletcher-32 (:mod:`labflow.store.fletcher32`),
decodes its Blosc2 frame (``python-blosc2``) and copies its blocks into place. Reading, checking and
copying run without the GIL; the decoding holds it, and is the shortest of the four.

Blosc2 frames of n-dimensional chunks (``b2nd``) hold the chunk as blocks in C order of the block
grid, each block in C order and padded to the full block shape at the chunk's far edges; a plain
frame holds the chunk in C order.

:func:`read_parallel` reads only what it fully understands: the filter pipeline exactly Blosc2 then
fletcher32, every chunk stored with both, frames of the declared shape and item size, every checksum
matching. Anything else makes it return False, and the caller reads through h5py instead, whose own
filters then decide (and report damage as they always have).
"""

from __future__ import annotations

import itertools
import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import blosc2
import h5py
import numpy as np

from labflow.store import h5layout  # noqa: F401  (registers the filter, sets BLOSC_NTHREADS first)
from labflow.store.fletcher32 import fletcher32_matches
from labflow.store.record import THREADED_READ_MIN_BYTES as MIN_BYTES

blosc2.set_releasegil(True)  # decompress2 lets go of the GIL: the threads decode in parallel
BLOSC2_FILTER = 32026  # the HDF5 filter id registered for Blosc2


class _Unexpected(Exception):
    """A chunk this reader does not decode; the array is read through h5py instead."""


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
    return [(offset, position, size) for offset, _, position, size in found]


def _frame(body: memoryview, chunk: tuple[int, ...], itemsize: int) -> tuple[blosc2.SChunk, tuple[int, ...]]:
    """The Blosc2 super-chunk of one stored chunk and its block shape, checked against the dataset."""
    try:
        nd = blosc2.ndarray_from_cframe(body)
    except RuntimeError:  # a frame without the n-dimensional layer: the chunk in C order
        nd = None
    try:
        if nd is None:
            schunk, blocks = blosc2.schunk_from_cframe(body), chunk
            if "b2nd" in schunk.meta:
                raise _Unexpected
        elif tuple(nd.shape) == chunk and tuple(nd.chunks) == chunk:
            schunk, blocks = nd.schunk, tuple(nd.blocks)
        else:
            raise _Unexpected
    except RuntimeError as e:
        raise _Unexpected from e
    grid = [math.ceil(c / b) for c, b in zip(chunk, blocks)]
    if (schunk.nchunks != 1 or schunk.typesize != itemsize
            or schunk.chunksize != math.prod(grid) * math.prod(blocks) * itemsize):
        raise _Unexpected
    return schunk, blocks


class _Reader:
    """One whole-array read: the output, the open file and each thread's buffers."""

    def __init__(self, fd: int, out: np.ndarray, chunk: tuple[int, ...]):
        self.fd, self.out, self.chunk = fd, out, chunk
        self.local = threading.local()

    def _buffer(self, name: str, nbytes: int) -> np.ndarray:
        buf = getattr(self.local, name, None)
        if buf is None or buf.size < nbytes:
            buf = np.empty(nbytes, np.uint8)
            setattr(self.local, name, buf)
        return buf[:nbytes]

    def chunk_into_place(self, offset: tuple[int, ...], position: int, size: int) -> None:
        """Read, check, decode and place one stored chunk (raises :class:`_Unexpected`)."""
        view = self._buffer("stored", size).data
        if size <= 4 or os.preadv(self.fd, [view], position) != size:
            raise _Unexpected
        if not fletcher32_matches(view[:-4], view[-4:].tobytes()):
            raise _Unexpected  # h5py's read reports the damage
        schunk, blocks = _frame(view[:-4], self.chunk, self.out.itemsize)
        decoded = self._buffer("decoded", schunk.chunksize)
        try:
            compressed = schunk.get_chunk(0)
            if blosc2.get_cbuffer_sizes(compressed)[0] != decoded.size:
                raise _Unexpected  # a short chunk would leave the buffer's old bytes in place
            blosc2.decompress2(compressed, dst=decoded, nthreads=1)
        except (RuntimeError, ValueError) as e:
            raise _Unexpected from e
        per_block = decoded.view(self.out.dtype).reshape(-1, *blocks)
        grid = [range(math.ceil(c / b)) for c, b in zip(self.chunk, blocks)]
        for k, corner in enumerate(itertools.product(*grid)):
            start = [o + i * b for o, i, b in zip(offset, corner, blocks)]
            stop = [min(s + b, o + c, n) for s, b, o, c, n in zip(start, blocks, offset, self.chunk,
                                                                    self.out.shape)]
            if all(e > s for s, e in zip(start, stop)):
                self.out[tuple(map(slice, start, stop))] = per_block[k][
                    tuple(slice(0, e - s) for s, e in zip(start, stop))]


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
        reader = _Reader(fd, out, tuple(ds.chunks))
        with ThreadPoolExecutor(threads()) as pool:
            list(pool.map(lambda c: reader.chunk_into_place(*c), index))
    except (_Unexpected, OSError):
        return False
    finally:
        os.close(fd)
    return True
