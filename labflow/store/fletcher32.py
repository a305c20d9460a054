"""HDF5's Fletcher-32 chunk checksum, checked with numpy (vectorised, so threads can share the work).

HDF5's ``fletcher32`` filter appends 4 bytes to every stored chunk: the Fletcher checksum
(J. G. Fletcher, "An arithmetic checksum for serial transmissions", IEEE Trans. Commun. 30(1),
247-252, 1982) of the chunk's bytes read as 16-bit big-endian words ``w_1 .. w_n`` (an odd last
byte is the high byte of a last word), with both sums taken modulo 65535::

    sum1 = w_1 + ... + w_n                 sum2 = n w_1 + (n - 1) w_2 + ... + 1 w_n

stored little-endian as ``sum2 << 16 | sum1`` (the HDF5 library's ``H5_checksum_fletcher32`` and
the fletcher32 filter's file format). The library folds the sums as it goes, so a sum congruent to 0
may be kept as 0 or as 65535; :func:`fletcher32_matches` compares modulo 65535, which accepts exactly
the values that filter accepts from intact bytes.

The sums are computed from a ``(rows, 1024)`` view of the words. With ``S = w_1 + ... + w_n`` and
word ``i`` (from 0) at row ``r``, column ``c`` (``i = 1024 r + c``), ``sum2 = n S - sum_i i w_i`` and
``sum_i i w_i = 1024 sum_r r S_r + sum_c c T_c`` with row sums ``S_r`` and column sums ``T_c``: two
reductions numpy runs at memory speed, then two short dot products in exact 64-bit integers. A
little-endian word ``v`` of the same two bytes satisfies ``256 v = w (mod 65535)`` (``65536 = 1``),
so the words are summed little-endian (on most hosts: as they lie, unswapped).
"""

from __future__ import annotations

import numpy as np

_MOD = 65535
_ROW = 1024
# uint32 column sums of at most this many rows cannot overflow (65535 * 65536 < 2**32).
_MAX_ROWS = 65536
_COLUMNS = np.arange(_ROW, dtype=np.int64)


def fletcher32_sums(data: memoryview | bytes | np.ndarray) -> tuple[int, int]:
    """``(sum1, sum2)`` of HDF5's Fletcher-32 over ``data``'s bytes, each reduced modulo 65535."""
    raw = np.frombuffer(data, dtype=np.uint8)
    odd = raw.size % 2
    words = raw[:raw.size - odd].view("<u2")
    total = weighted = 0  # sum of the words, and of each word times its index from 0
    segment = _ROW * _MAX_ROWS
    for start in range(0, words.size, segment):
        part = words[start:start + segment]
        rows = part.size // _ROW
        block = part[:rows * _ROW].reshape(rows, _ROW)
        row_sums = block.sum(axis=1, dtype=np.uint32)
        col_sums = block.sum(axis=0, dtype=np.uint32)
        tail = part[rows * _ROW:].astype(np.int64)
        in_rows = int(row_sums.sum(dtype=np.int64))
        total += in_rows + int(tail.sum())
        weighted += (start * in_rows
                     + _ROW * int(np.dot(np.arange(rows, dtype=np.int64), row_sums))
                     + int(np.dot(_COLUMNS, col_sums))
                     + int(np.dot(np.arange(start + rows * _ROW, start + part.size, dtype=np.int64), tail)))
    n = words.size + odd
    sum1, sum2 = total, n * total - weighted
    if odd:  # the last byte is the high byte of a last word, weight 1; as a little-endian word: itself
        sum1 += int(raw[-1])
        sum2 += int(raw[-1])
    return sum1 * 256 % _MOD, sum2 * 256 % _MOD


def fletcher32_matches(data: memoryview | bytes | np.ndarray, stored: bytes) -> bool:
    """Whether ``stored`` (the 4 bytes HDF5 appended to a chunk) is the Fletcher-32 of ``data``."""
    value = int.from_bytes(stored, "little")
    sum1, sum2 = fletcher32_sums(data)
    return (value & 0xFFFF) % _MOD == sum1 and (value >> 16) % _MOD == sum2
