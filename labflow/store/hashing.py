"""Content ids: sha256 over a record's canonical metadata and its arrays' bytes, dtypes and shapes.

An array's digest is the sha256 of its bytes in C order and little-endian byte order, so the same
numbers give the same id whatever the machine, the chunking or the order tiles were written in.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

ID_LENGTH = 64


def canonical_json(value: Any) -> str:
    """JSON text with sorted keys and no whitespace; refuses NaN and infinity.

    Parameters
    ----------
    value
        JSON-serialisable data (dict, list, str, int, float, bool, None).
    """
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False)


def canonical_dtype(dtype: np.dtype) -> np.dtype:
    """The little-endian form of a numeric dtype (the byte order hashes and files use)."""
    return dtype.newbyteorder("<") if dtype.byteorder == ">" else dtype


def digest_blocks(blocks: Iterable[np.ndarray]) -> str:
    """sha256 (hex) over consecutive C-ordered blocks of one array, little-endian."""
    h = hashlib.sha256()
    for block in blocks:
        block = np.require(block, dtype=canonical_dtype(block.dtype), requirements="C")
        h.update(block.reshape(-1).view(np.uint8).data)
    return h.hexdigest()


def array_digest(array: np.ndarray) -> str:
    """sha256 (hex) of one in-memory array's bytes in C order, little-endian."""
    return digest_blocks([array])


def row_bands(shape: tuple[int, ...], max_bytes: int, itemsize: int) -> Iterable[slice]:
    """Slices along axis 0 whose bands each hold at most ``max_bytes`` (at least one row)."""
    if not shape:
        yield slice(None)
        return
    row_bytes = itemsize * math.prod(shape[1:])
    step = max(1, max_bytes // max(row_bytes, 1))
    for start in range(0, shape[0], step):
        yield slice(start, min(start + step, shape[0]))
    if shape[0] == 0:
        yield slice(0, 0)


def content_id(header: dict[str, Any], array_digests: dict[str, str]) -> str:
    """The record id: sha256 over the canonical header and each array's digest, by array name.

    Parameters
    ----------
    header
        kind, name, schema version, metadata, parents and each array's dtype, shape and units.
    array_digests
        ``{array name: sha256 hex of its bytes}``.
    """
    h = hashlib.sha256(canonical_json(header).encode())
    for name in sorted(array_digests):
        h.update(f"\0{name}\0{array_digests[name]}".encode())
    return h.hexdigest()


def c_order_bands(shape: tuple[int, ...], max_bytes: int, itemsize: int) -> Iterator[tuple[int | slice, ...]]:
    """Indices of consecutive C-order blocks of an array, each at most ``max_bytes`` (at least one row).

    Unlike :func:`row_bands`, leading axes are split too, so a ``(W, ny, nx)`` stack is read a band
    of rows of one plane at a time rather than a plane at a time.
    """
    k = 0
    while k < len(shape) - 1 and itemsize * math.prod(shape[k + 1:]) > max_bytes:
        k += 1
    if not shape:
        yield ()
        return
    step = max(1, max_bytes // max(itemsize * math.prod(shape[k + 1:]), 1))
    for lead in itertools.product(*map(range, shape[:k])):
        for start in range(0, shape[k], step):
            yield lead + (slice(start, min(start + step, shape[k])),)

