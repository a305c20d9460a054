"""What the store needs of its files without HDF5: the record file's entry and codec names, fsync.

Opening a store, resolving a reference and listing its catalog use only these, ``sqlite3`` and
``json``; :mod:`labflow.store.h5layout` (h5py, hdf5plugin, numpy) is imported where a record file
is read or written.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from labflow.errors import InputError

FORMAT_VERSION = 1
ENTRY = "entry"  # the NeXus entry group that holds a record's header and arrays
CODEC_NAMES = ("blosc2-lz4", "gzip")  # the filters of each: labflow.store.h5layout.CODECS
DEFAULT_CODEC = "blosc2-lz4"


def check_codec(name: Any, where: str) -> str:
    """``name`` if it is a known codec, else an error listing the known ones."""
    if name not in CODEC_NAMES:
        raise InputError(f"{where}: codec {name!r} is unknown; use one of {', '.join(CODEC_NAMES)}")
    return name


def fsync_file(path: Path) -> None:
    """Force the file's bytes to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(path: Path) -> None:
    """Force a folder's entries (a rename into it) to disk."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
