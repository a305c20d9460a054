"""Writing one record: arrays go to a temporary file, then the store commits it atomically."""

from __future__ import annotations

import math
import re
import shutil
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from labflow.errors import LabflowError, SchemaError, StoreError, reason
from labflow.store import h5layout
from labflow.store.hashing import (
    array_digest,
    c_order_bands,
    canonical_dtype,
    content_id,
    digest_blocks,
    row_bands,
)
from labflow.store.record import ENTRY, ArrayInfo, Record
from labflow.store.schema import SchemaRegistry

NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]{0,127}$")
BAND_BYTES = 64 << 20


def _first_bad(block: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(~np.isfinite(block))[0])


class CommitTarget(Protocol):
    """What a writer needs of its store (:class:`labflow.store.Store` is one).

    ``scratch_path()`` gives the temporary file the record is written to; ``commit_files(staged)``
    moves ``(header, temporary file)`` pairs into place atomically and returns their records.
    """

    root: Path
    codec: str
    schemas: SchemaRegistry

    def scratch_path(self) -> Path: ...

    def commit_files(self, staged: Sequence[tuple[dict[str, Any], Path]],
                     stored: list[str] | None = None) -> list[Record]: ...


class TileSink:
    """An array being written tile by tile: ``sink[index] = block``, as with a numpy array."""

    def __init__(self, writer: RecordWriter, name: str, dataset: Any, finite: bool) -> None:
        self._writer, self._name, self._ds, self._finite = writer, name, dataset, finite
        self.shape: tuple[int, ...] = dataset.shape
        self.dtype: np.dtype = dataset.dtype

    def __setitem__(self, index: Any, block: np.ndarray) -> None:
        block = np.asarray(block)
        if self._finite and block.dtype.kind in "fc" and not np.isfinite(block).all():
            self._writer._refuse_nonfinite(self._name, _first_bad(block), tile=True)
        try:
            self._ds[index] = block
        except OSError as e:
            self._writer._fail(e)


class RecordWriter:
    """Build one record; ``commit()`` (or leaving a ``with`` block) stores it, anything else discards it.

    Made by :meth:`labflow.store.Store.writer`; use :meth:`add_array` for arrays in memory and
    :meth:`create_array` for arrays written in tiles (larger than memory).
    """

    def __init__(self, store: CommitTarget, kind: str, name: str, metadata: Mapping[str, Any],
                 parents: list[str], schema_version: int | None = None) -> None:
        if not isinstance(name, str) or not NAME.match(name):
            shown = repr(name) if len(repr(name)) < 60 else repr(name)[:40] + f"... ({len(name)} chars)"
            raise SchemaError(f"{kind} record rejected: name {shown} must be 1-128 letters, digits "
                              f"or ._+- and start with a letter or digit")
        self.store, self.kind, self.name = store, kind, name
        self.metadata = dict(metadata)
        self.schema = store.schemas.validate_metadata(kind, self.metadata, schema_version)
        self.parents = parents
        self._arrays: dict[str, ArrayInfo] = {}
        self._datasets: dict[str, Any] = {}
        self._hashes: dict[str, Future[str] | None] = {}
        self._pool = ThreadPoolExecutor(max_workers=1)
        self.tmp_path = store.scratch_path()
        self._file = h5layout.new_file(self.tmp_path)
        self._done = False
        self._header: dict[str, Any] | None = None
        self._reserved = 0

    # -- arrays -------------------------------------------------------------------------------
    def _declare(self, name: str, shape: tuple[int, ...], dtype: np.dtype, units: str,
                 pitch: tuple[float, float] | None, origin: tuple[float, float] | None,
                 chunks: tuple[int, ...] | None) -> tuple[Any, bool]:
        if name in self._arrays:
            raise SchemaError(f"{self.kind} record rejected: array '{name}' given twice")
        if not NAME.match(name):
            raise SchemaError(f"{self.kind} record rejected: array name {name!r} must be letters, "
                              f"digits or ._+-")
        if dtype.kind not in "biufc":
            raise SchemaError(f"{self.kind} record rejected: array '{name}' has dtype {dtype}; "
                              f"only numeric arrays can be stored")
        rule = self.store.schemas.check_array(self.kind, name, dtype.kind, len(shape), units,
                                              self.schema.version)
        if pitch is not None:
            pitch = (float(pitch[0]), float(pitch[1]))
            if len(shape) < 2 or not all(p > 0 for p in pitch):
                raise SchemaError(f"{self.kind} record rejected: array '{name}' pitch {pitch} needs "
                                  f"a 2-D array and positive spacings in metres")
        if origin is not None:
            origin = (float(origin[0]), float(origin[1]))
        self._reserve(math.prod(shape) * dtype.itemsize, name)
        self._arrays[name] = ArrayInfo(canonical_dtype(dtype).str, tuple(int(n) for n in shape),
                                       units, "", pitch, origin)
        try:
            ds = h5layout.create_array(self._file[ENTRY], name, shape, canonical_dtype(dtype),
                                       units, pitch, origin, chunks, self.store.codec)
        except (OSError, ValueError) as e:
            self._fail(e)
        self._datasets[name] = ds
        return ds, rule.finite

    def add_array(self, name: str, data: np.ndarray, units: str, *,
                  pitch: tuple[float, float] | None = None,
                  origin: tuple[float, float] | None = None,
                  chunks: tuple[int, ...] | None = None) -> None:
        """Add an in-memory array.

        Parameters
        ----------
        name
            Array name within the record (e.g. ``"height"``).
        data
            The numbers; stored little-endian, C order. Not copied where already so.
        units
            SI unit string of the values (``"m"``, ``"rad"``, ``"1"`` for dimensionless counts).
        pitch, origin
            Sample spacing (dy, dx) and position of sample [0, 0] of the last two axes, metres,
            for arrays that are images on a grid.
        chunks
            HDF5 chunk shape; about 1 MiB tiles when omitted.
        """
        data = np.asarray(data)
        if data.dtype.byteorder == ">":
            data = data.astype(canonical_dtype(data.dtype))
        data = np.require(data, requirements='C')  # (ascontiguousarray would make 0-d arrays 1-d)
        ds, finite = self._declare(name, data.shape, data.dtype, units, pitch, origin, chunks)
        if finite and data.dtype.kind in "fc":
            for band in row_bands(data.shape, BAND_BYTES, data.itemsize):
                if not np.isfinite(data[band]).all():
                    bad = _first_bad(data[band])
                    self._refuse_nonfinite(name, (bad[0] + (band.start or 0),) + bad[1:])
        self._hashes[name] = self._pool.submit(array_digest, data)
        try:
            if data.size:
                ds.write_direct(data)
        except OSError as e:
            self._fail(e)

    def create_array(self, name: str, shape: tuple[int, ...], dtype: Any, units: str, *,
                     pitch: tuple[float, float] | None = None,
                     origin: tuple[float, float] | None = None,
                     chunks: tuple[int, ...] | None = None) -> TileSink:
        """Declare an array to be written in tiles; returns a sink to assign blocks into.

        Parameters are as for :meth:`add_array`, with ``shape`` and ``dtype`` instead of data.
        Samples never assigned read as zero. The digest is computed at commit by reading the
        array back in bands, so memory stays bounded.
        """
        ds, finite = self._declare(name, tuple(shape), np.dtype(dtype), units, pitch, origin, chunks)
        self._hashes[name] = None
        return TileSink(self, name, ds, finite)

    def _reserve(self, nbytes: int, name: str) -> None:
        """Refuse an array the disk cannot hold uncompressed (plus 1 MiB and 1 % for HDF5's own).

        HDF5 cannot recover from a write that fails for lack of space (the file handle can no
        longer be closed and the process may abort later), so labflow makes sure it never gets
        there: the check is conservative, as compression only ever needs less.
        """
        self._reserved += nbytes
        need = self._reserved + (1 << 20) + self._reserved // 100
        free = shutil.disk_usage(self.tmp_path.parent).free
        if need > free:
            self.abort()
            raise StoreError(f"not enough disk space for {self.kind}:{self.name} in store "
                             f"{self.store.root}: array '{name}' brings the record to {need / 1e6:.1f} MB "
                             f"(uncompressed), {free / 1e6:.1f} MB free; nothing was stored; free space "
                             f"and retry")

    # -- failure ------------------------------------------------------------------------------
    def _refuse_nonfinite(self, name: str, where: tuple[int, ...], tile: bool = False) -> None:
        self.abort()
        at = f" (in the tile being written, at offset {where})" if tile else f" (first at index {where})"
        raise SchemaError(f"{self.kind} record rejected: array '{name}' holds NaN or Inf{at}; "
                          f"clean or mask the data before storing; nothing was stored")

    def _fail(self, error: BaseException) -> None:
        self.abort()
        raise StoreError(f"writing {self.kind}:{self.name} to store {self.store.root} failed: "
                         f"{reason(error)}; nothing was stored (free disk space or check permissions, "
                         f"then retry)") from error

    def abort(self) -> None:
        """Discard the record: close and delete its temporary file."""
        if self._done:
            return
        self._done = True
        self._pool.shutdown(wait=True)
        try:
            self._file.close()
        except Exception:  # noqa: BLE001 - the file is being thrown away; its state does not matter
            pass
        self.tmp_path.unlink(missing_ok=True)

    # -- commit -------------------------------------------------------------------------------
    def seal(self) -> dict[str, Any]:
        """Validate and hash the record and close its temporary file; returns its header.

        The record is not stored yet: :meth:`commit` (or :meth:`Store.commit_all`, for several
        records at once) does that with the file at :attr:`tmp_path`; :meth:`abort` discards it.
        Sealing again returns the same header.
        """
        if self._done:
            raise StoreError(f"{self.kind}:{self.name} was already committed or discarded")
        if self._header is not None:
            return self._header
        try:
            self.store.schemas.validate(
                self.kind, self.metadata,
                {n: (np.dtype(a.dtype).kind, len(a.shape), a.units) for n, a in self._arrays.items()},
                self.schema.version)
            digests = {}
            for name, future in self._hashes.items():
                if future is not None:
                    digests[name] = future.result()
                else:
                    ds = self._datasets[name]
                    digests[name] = digest_blocks(
                        ds[band] for band in c_order_bands(ds.shape, BAND_BYTES, ds.dtype.itemsize))
                self._arrays[name] = ArrayInfo(**{**self._arrays[name].__dict__,
                                                  "sha256": digests[name]})
                self._datasets[name].attrs["sha256"] = digests[name]
            self._file.flush()
        except OSError as e:
            self._fail(e)
        except LabflowError:
            self.abort()
            raise
        header = {"kind": self.kind, "name": self.name,
                  "schema_version": self.schema.version, "metadata": self.metadata,
                  "parents": list(self.parents),
                  "arrays": {n: a.to_json(with_digest=False) for n, a in self._arrays.items()}}
        header["id"] = content_id(header, digests)
        header["arrays"] = {n: a.to_json() for n, a in self._arrays.items()}
        self._pool.shutdown(wait=True)
        try:
            self._file.close()  # a run may stage thousands of records: none keeps a file open
        except OSError as e:
            self._fail(e)
        self._header = header
        return header

    def commit(self) -> Record:
        """Validate, hash and store the record; returns it (or the identical one already stored)."""
        header = self.seal()
        try:
            return self.store.commit_files([(header, self.tmp_path)])[0]
        finally:
            self._done = True

    def __enter__(self) -> RecordWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.record = self.commit()
        else:
            self.abort()
