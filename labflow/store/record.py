"""A stored record as seen by a reader: its header, and its arrays read whole or in tiles.

The header comes from the catalog; h5py and numpy are imported only when an array is read.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from labflow.errors import IntegrityError, NotFoundError, reason
from labflow.store.files import ENTRY

if TYPE_CHECKING:
    import h5py
    import numpy as np


@dataclass(frozen=True)
class ArrayInfo:
    """Shape, dtype, units and digest of one stored array.

    Attributes
    ----------
    dtype, shape, units
        As stored; ``units`` is an SI unit string (``"m"``, ``"rad"``, ``"1"`` for counts).
    sha256
        Digest of the array's bytes (C order, little-endian).
    pitch, origin
        Sample spacing and position of the first sample (the centre of pixel [0, 0], as
        :attr:`labflow.optics.Grid.origin`) of the last two axes, metres; ``None`` where the array
        is not an image on a grid.
    """

    dtype: str
    shape: tuple[int, ...]
    units: str
    sha256: str
    pitch: tuple[float, float] | None = None
    origin: tuple[float, float] | None = None

    def to_json(self, with_digest: bool = True) -> dict[str, Any]:
        d: dict[str, Any] = {"dtype": self.dtype, "shape": list(self.shape), "units": self.units,
                             "pitch": None if self.pitch is None else list(self.pitch),
                             "origin": None if self.origin is None else list(self.origin)}
        if with_digest:
            d["sha256"] = self.sha256
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ArrayInfo:
        return cls(d["dtype"], tuple(d["shape"]), d["units"], d["sha256"], _pair(d.get("pitch")),
                   _pair(d.get("origin")))


def _pair(value: Any) -> tuple[float, float] | None:
    """A stored ``[y, x]`` as two floats (ValueError for another count); ``None`` stays ``None``."""
    if value is None:
        return None
    y, x = (float(v) for v in value)
    return y, x


@dataclass(frozen=True)
class Record:
    """An immutable record: header fields plus lazy access to its arrays on disk.

    ``migrated`` is true where :meth:`labflow.store.Store.get` has brought ``metadata`` from the
    stored ``schema_version`` up to the newest schema; a record listed by :meth:`Store.log` holds
    its metadata as stored.
    """

    id: str
    kind: str
    name: str
    version: int
    created: str
    schema_version: int
    parents: tuple[str, ...]
    metadata: dict[str, Any]
    arrays: dict[str, ArrayInfo]
    labflow_version: str
    path: Path
    migrated: bool = False

    @property
    def ref(self) -> str:
        """The human name with version, e.g. ``design:cat-hologram@3``."""
        return f"{self.kind}:{self.name}@{self.version}"

    @property
    def short_id(self) -> str:
        """The first 12 hex digits of the id (what listings show)."""
        return self.id[:12]

    def _info(self, name: str) -> ArrayInfo:
        if name not in self.arrays:
            raise NotFoundError(f"{self.ref} has no array '{name}' "
                                f"(it has: {', '.join(sorted(self.arrays)) or 'none'})")
        return self.arrays[name]

    @contextmanager
    def open(self, name: str) -> Iterator[h5py.Dataset]:
        """The HDF5 dataset of array ``name``, open for reading while the context lasts."""
        self._info(name)
        from labflow.store.h5layout import h5py  # with the Blosc2 filter registered

        try:
            with h5py.File(self.path, "r", locking=False) as f:
                yield f[ENTRY][name]["data"]
        except OSError as e:
            raise IntegrityError(f"record {self.short_id} ({self.ref}): cannot read array "
                                 f"'{name}' from {self.path}: {reason(e)}; run `labflow verify`") from e

    def read(self, name: str) -> np.ndarray:
        """Array ``name`` read whole into memory (units: ``self.arrays[name].units``).

        Arrays of the default codec from 8 MiB up are decoded chunk by chunk in parallel threads
        (:mod:`labflow.store.parallel_read`); anything else through h5py's filter pipeline.
        """
        import numpy as np

        from labflow.store import parallel_read

        info = self._info(name)
        out = np.empty(info.shape, dtype=np.dtype(info.dtype))
        with self.open(name) as ds:
            if out.nbytes >= parallel_read.MIN_BYTES:
                if parallel_read.read_parallel(self.path, ds, out):
                    return out
            if out.size:
                ds.read_direct(out)
        return out

    def tiles(self, name: str, tile: tuple[int, ...]) -> Iterator[tuple[tuple[slice, ...], np.ndarray]]:
        """Yield ``(index, block)`` over array ``name`` in tiles of at most ``tile`` samples.

        ``tile`` gives the size along the last ``len(tile)`` axes; leading axes are taken whole.
        Memory stays bounded by one tile whatever the array's size.
        """
        shape = self._info(name).shape
        lead = len(shape) - len(tile)
        ranges = [range(0, n, t) for n, t in zip(shape[lead:], tile)]
        with self.open(name) as ds:
            for starts in itertools.product(*ranges):
                index = (slice(None),) * lead + tuple(
                    slice(s, min(s + t, n)) for s, t, n in zip(starts, tile, shape[lead:]))
                yield index, ds[index]

    def region(self, name: str, index: tuple[slice, ...]) -> np.ndarray:
        """The block ``index`` of array ``name``; only the chunks it overlaps are read."""
        with self.open(name) as ds:
            return ds[index]

    def nbytes(self) -> int:
        """Uncompressed size of all arrays, bytes."""
        import numpy as np

        return sum(math.prod(a.shape) * np.dtype(a.dtype).itemsize for a in self.arrays.values())
