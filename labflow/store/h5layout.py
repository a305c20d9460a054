"""How one record lies in its HDF5 file, readable by h5web, silx and HDFView without labflow.

::

    /                    @labflow_format=1  @NX_class=NXroot  @default=entry
    /entry               @NX_class=NXentry  @id @kind @name @version @created @schema_version
                         @parents (JSON) @metadata (JSON) @arrays (JSON) @labflow_version
                         @default=<first array>
    /entry/<array>       @NX_class=NXdata  @signal=data  @axes=[..., "y", "x"]
    /entry/<array>/data  chunked, Blosc2-LZ4 + shuffle (or gzip + shuffle), fletcher32; @units @sha256
    /entry/<array>/y, x  sample positions in metres (images on a grid only); @units=m

Codecs: a store's arrays are Blosc2 (LZ4, byte shuffle) by default, through the ``hdf5plugin``
package; a reader of the files in h5py, silx or h5web (Python) needs ``import hdf5plugin`` before
opening them (h5web's viewers bundle the plugins). ``gzip`` is an option per store
(``labflow init --codec gzip``) and what ``export-bundle --portable`` writes, for any HDF5 tool.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

# Threads per Blosc2 chunk (read by c-blosc2, in the HDF5 filter and when labflow calls it). One:
# the HDF5 filter makes a new Blosc2 context, and so new threads, for every 1 MiB chunk, which costs
# more than the threads save (a 256 MiB write took 0.39-0.54 s with one thread, 0.72-0.81 s with
# two, on 2 cores); whole-array reads run their own threads instead (labflow.store.parallel_read).
os.environ.setdefault("BLOSC_NTHREADS", "1")

import h5py  # noqa: E402
import hdf5plugin  # noqa: E402,F401  (registers the Blosc2 filter with HDF5 for every file opened here)
import numpy as np  # noqa: E402

from labflow.errors import IntegrityError, reason  # noqa: E402
from labflow.store.files import (  # noqa: E402,F401  (the names without HDF5, here as before)
    CODEC_NAMES,
    DEFAULT_CODEC,
    ENTRY,
    FORMAT_VERSION,
    check_codec,
    fsync_dir,
    fsync_file,
)

CODECS = {
    "blosc2-lz4": lambda: {**hdf5plugin.Blosc2("lz4", 5, hdf5plugin.Blosc2.SHUFFLE), "fletcher32": True},
    "gzip": lambda: {"compression": "gzip", "compression_opts": 4, "shuffle": True, "fletcher32": True},
}
assert tuple(CODECS) == CODEC_NAMES
COMPRESSION = CODECS["gzip"]()  # the portable filters (what stores made before Blosc2 hold)
CHUNK_BYTES = 1 << 20


def filters(codec: str) -> dict[str, Any]:
    """``create_dataset`` keywords of a codec (compression, shuffle and the fletcher32 checksum)."""
    return CODECS[codec]()

HEADER_JSON = ("parents", "metadata", "arrays")
HEADER_PLAIN = ("id", "kind", "name", "version", "created", "schema_version", "labflow_version")


def default_chunks(shape: tuple[int, ...], itemsize: int) -> tuple[int, ...] | None:
    """Chunks of about 1 MiB: square tiles over the last two axes, single planes before them."""
    if not shape or 0 in shape:
        return None
    if len(shape) == 1:
        return (min(shape[0], max(1, CHUNK_BYTES // itemsize)),)
    side = max(1, int(math.isqrt(CHUNK_BYTES // itemsize)))
    return (1,) * (len(shape) - 2) + (min(shape[-2], side), min(shape[-1], side))


def create_array(entry: h5py.Group, name: str, shape: tuple[int, ...], dtype: np.dtype,
                 units: str, pitch: tuple[float, float] | None,
                 origin: tuple[float, float] | None, chunks: tuple[int, ...] | None,
                 codec: str = DEFAULT_CODEC) -> h5py.Dataset:
    """Create the NXdata group of one array and return its (empty) ``data`` dataset."""
    group = entry.create_group(name)
    group.attrs["NX_class"] = "NXdata"
    group.attrs["signal"] = "data"
    chunks = chunks or default_chunks(shape, dtype.itemsize)
    ds = group.create_dataset("data", shape=shape, dtype=dtype, chunks=chunks,
                              **(filters(codec) if chunks else {}))
    ds.attrs["units"] = units
    axes = ["."] * len(shape)
    if pitch is not None:
        origin = origin or (0.0, 0.0)
        for axis, label in ((-2, "y"), (-1, "x")):
            n = shape[axis]
            coord = group.create_dataset(label, data=axis_values(pitch, origin, axis, n))
            coord.attrs["units"] = "m"
            axes[axis] = label
        if len(shape) == 2:
            ds.attrs["interpretation"] = "image"
    group.attrs["axes"] = axes
    if "default" not in entry.attrs:
        entry.attrs["default"] = name
    return ds


def axis_values(pitch: tuple[float, float], origin: tuple[float, float], axis: int, n: int) -> np.ndarray:
    """Sample positions along the last two axes (``axis`` -2: y, -1: x), metres."""
    return origin[axis] + pitch[axis] * np.arange(n)


def new_file(path: Path) -> h5py.File:
    """Create an empty record file with the root and entry groups."""
    f = h5py.File(path, "w", locking=False)
    f.attrs["labflow_format"] = FORMAT_VERSION
    f.attrs["NX_class"] = "NXroot"
    f.attrs["default"] = ENTRY
    f.create_group(ENTRY).attrs["NX_class"] = "NXentry"
    return f


def write_header(f: h5py.File, header: dict[str, Any]) -> None:
    """Store the header fields as attributes of ``/entry``."""
    attrs = f[ENTRY].attrs
    for key in HEADER_PLAIN:
        attrs[key] = header[key]
    for key in HEADER_JSON:
        attrs[key] = json.dumps(header[key], sort_keys=True)


def read_header(path: Path) -> dict[str, Any]:
    """The header of the record file at ``path``.

    Raises
    ------
    IntegrityError
        When the file is not a readable labflow record.
    """
    try:
        with h5py.File(path, "r", locking=False) as f:
            if f.attrs.get("labflow_format") != FORMAT_VERSION or ENTRY not in f:
                raise IntegrityError(f"{path} is not a labflow record file (format "
                                     f"{f.attrs.get('labflow_format')!r})")
            return header_from_attrs(f[ENTRY].attrs)
    except (OSError, KeyError, ValueError) as e:
        raise IntegrityError(f"record file {path} is unreadable: {reason(e)}") from e


def header_from_attrs(attrs: h5py.AttributeManager) -> dict[str, Any]:
    """Header fields from the attributes of an ``/entry`` group."""
    header: dict[str, Any] = {k: attrs[k] for k in HEADER_PLAIN}
    header["version"] = int(header["version"])
    header["schema_version"] = int(header["schema_version"])
    for key in ("id", "kind", "name", "created", "labflow_version"):
        header[key] = str(header[key])
    for key in HEADER_JSON:
        header[key] = json.loads(attrs[key])
    return header
