"""The threaded whole-array read gives h5py's bytes, checks HDF5's Fletcher-32, and steps aside otherwise.

The oracle is HDF5 itself: its fletcher32 filter writes the checksum that :mod:`labflow.store.fletcher32`
must accept, and an h5py read (HDF5's own filter pipeline) of the same dataset gives the bytes the
threaded read must give.
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from labflow.errors import IntegrityError
from labflow.store import Array
from labflow.store.fletcher32 import fletcher32_matches
from labflow.store.h5layout import default_chunks, filters
from labflow.store.parallel_read import MIN_BYTES, read_parallel
from tests.conftest import design_meta


def _chunks_with_checksum(path, data: np.ndarray, chunks: tuple[int, ...]) -> list[bytes]:
    """The stored bytes of every chunk of ``data`` under HDF5's fletcher32 filter alone."""
    with h5py.File(path, "w") as f:
        ds = f.create_dataset("d", data=data, chunks=chunks, fletcher32=True)
        found: list[bytes] = []
        ds.id.chunk_iter(lambda c: found.append(ds.id.read_direct_chunk(c.chunk_offset)[1]))
    return found


@pytest.mark.parametrize("n", [1, 2, 3, 7, 1023, 1024, 2047, 2049, 70001])
def test_fletcher32_accepts_the_checksum_hdf5_wrote(tmp_path, n):
    rng = np.random.default_rng(n)
    data = rng.integers(0, 256, 3 * n, dtype=np.uint8)  # odd byte counts when n is odd
    stored = _chunks_with_checksum(tmp_path / "f.h5", data, (n,))
    assert len(stored) == 3
    for raw in stored:
        assert len(raw) == n + 4
        assert fletcher32_matches(raw[:-4], raw[-4:])


def test_fletcher32_accepts_all_ones_and_zeros(tmp_path):
    """Sums congruent to 0 modulo 65535, which the library may keep as 0 or as 65535."""
    for value in (0, 255):
        for raw in _chunks_with_checksum(tmp_path / "f.h5", np.full(2 * 65535, value, np.uint8), (65535,)):
            assert fletcher32_matches(raw[:-4], raw[-4:])


def test_fletcher32_sees_every_single_byte_change(tmp_path):
    """A one-byte change alters sum1 by d or 256 d with 0 < |d| < 256: never 0 modulo 65535."""
    rng = np.random.default_rng(0)
    raw = bytearray(_chunks_with_checksum(tmp_path / "f.h5", rng.integers(0, 256, 5001, np.uint8),
                                          (5001,))[0])
    for pos in rng.integers(0, 5001, 300):
        damaged = bytearray(raw)
        damaged[pos] ^= int(rng.integers(1, 256))
        assert not fletcher32_matches(bytes(damaged[:-4]), bytes(damaged[-4:]))


@pytest.mark.parametrize("shape, dtype", [
    ((2100, 1700), "<f4"),  # 512 x 512 chunks, blocks that divide them; partial chunks at the edges
    ((3001, 1999), "<u2"),  # 724 x 724 chunks: blocks padded at each chunk's far edge
    ((3, 1100, 900), "<f8"),  # a stack: one plane per chunk
    ((1_500_000,), "<f8"),  # one axis: frames without the n-dimensional layer
])
def test_threaded_read_gives_hdf5s_bytes(tmp_path, shape, dtype):
    rng = np.random.default_rng(1)
    data = (rng.standard_normal(shape) * 1000).astype(dtype)
    assert data.nbytes >= MIN_BYTES
    with h5py.File(tmp_path / "b.h5", "w") as f:
        f.create_dataset("d", data=data, chunks=default_chunks(shape, data.itemsize), **filters("blosc2-lz4"))
    with h5py.File(tmp_path / "b.h5", "r") as f:
        out = np.empty(shape, dtype)
        assert read_parallel(tmp_path / "b.h5", f["d"], out)
        np.testing.assert_array_equal(out, f["d"][...])
    assert out.tobytes() == data.tobytes()


def _record(store, data):
    return store.put("design", "big", design_meta(), {"height": Array(data, "m")})


def test_record_read_takes_the_threaded_path_and_is_exact(store, monkeypatch):
    data = np.cumsum(np.random.default_rng(2).standard_normal((1600, 1600)), axis=1).astype(np.float32)
    rec = _record(store, data)
    used = []
    import labflow.store.parallel_read as parallel_read
    real = parallel_read.read_parallel
    monkeypatch.setattr(parallel_read, "read_parallel", lambda *a: used.append(real(*a)) or used[-1])
    assert rec.read("height").tobytes() == data.tobytes()
    assert used == [True]


def _flip_inside_a_chunk(path, which: int) -> None:
    with h5py.File(path, "r") as f:
        found = []
        f["entry/height/data"].id.chunk_iter(lambda c: found.append((c.byte_offset, c.size)))
    position, size = found[which]
    with open(path, "r+b") as fh:
        fh.seek(position + size // 2)
        byte = fh.read(1)[0]
        fh.seek(position + size // 2)
        fh.write(bytes([byte ^ 0x5A]))


def test_a_damaged_chunk_is_refused_as_hdf5_refuses_it(store):
    data = np.random.default_rng(3).standard_normal((1600, 1600)).astype(np.float32)
    rec = _record(store, data)
    _flip_inside_a_chunk(rec.path, 5)
    with h5py.File(rec.path, "r") as f:
        assert not read_parallel(rec.path, f["entry/height/data"], np.empty(data.shape, data.dtype))
    with pytest.raises(IntegrityError, match="labflow verify"):
        rec.read("height")


def test_what_it_does_not_decode_goes_through_h5py(tmp_path):
    data = np.ones((1600, 1600), np.float32)
    cases = {"gzip": filters("gzip"), "no checksum": {k: v for k, v in filters("blosc2-lz4").items()
                                                      if k != "fletcher32"}}
    for name, kw in cases.items():
        with h5py.File(tmp_path / f"{name}.h5", "w") as f:
            f.create_dataset("d", data=data, chunks=(512, 512), **kw)
    with h5py.File(tmp_path / "sparse.h5", "w") as f:  # chunks never written hold the fill value
        f.create_dataset("d", shape=data.shape, dtype=data.dtype, chunks=(512, 512),
                         **filters("blosc2-lz4"))[:512, :512] = 2.0
    with h5py.File(tmp_path / "small.h5", "w") as f:
        f.create_dataset("d", data=data[:100], chunks=(100, 512), **filters("blosc2-lz4"))
    for name in [*cases, "sparse", "small"]:
        with h5py.File(tmp_path / f"{name}.h5", "r") as f:
            ds = f["d"]
            assert not read_parallel(tmp_path / f"{name}.h5", ds, np.empty(ds.shape, ds.dtype)), name
