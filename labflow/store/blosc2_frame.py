"""One Blosc2 contiguous frame (a stored chunk of the default codec): its header read, its data decoded.

The Blosc2 HDF5 filter stores every HDF5 chunk as a contiguous frame (c-blosc2's
``README_CFRAME_FORMAT.rst``): a msgpack array that starts with the magic ``"b2frame\\0"``, the
header and frame sizes, flags, the uncompressed size, type size, block size and chunk size, and ends
with the metalayers ``[index, {name: offset}, [contents]]``; then the compressed chunks. An
n-dimensional frame carries the ``b2nd`` metalayer (``README_B2ND_METALAYER.rst``), a msgpack array
``[version, ndim, shape, chunkshape, blockshape, ...]``: its data are blocks of ``blockshape``
in C order of the block grid, each block in C order and padded to the full block shape.

:func:`layout` reads what a reader must know from the header; :class:`Decoder` decodes the frame's
data with the c-blosc2 library that hdf5plugin's filter carries (the code HDF5 itself decodes these
chunks with), called through ctypes, which lets go of the GIL for the call. Anything malformed
raises :class:`FrameError`.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from typing import Any

import hdf5plugin
import numpy as np


class FrameError(Exception):
    """A frame that is not what its format declares, or that this reader does not decode."""


# msgpack (https://github.com/msgpack/msgpack/blob/master/spec.md): the types a frame header uses.
_FIXED = {0xc0: None, 0xc2: False, 0xc3: True}
_INTS = {0xcc: (1, False), 0xcd: (2, False), 0xce: (4, False), 0xcf: (8, False),
         0xd0: (1, True), 0xd1: (2, True), 0xd2: (4, True), 0xd3: (8, True)}
_LENGTHS = {0xd9: ("str", 1), 0xda: ("str", 2), 0xdb: ("str", 4), 0xc4: ("bin", 1),
            0xc5: ("bin", 2), 0xc6: ("bin", 4), 0xdc: ("array", 2), 0xdd: ("array", 4),
            0xde: ("map", 2), 0xdf: ("map", 4), 0xc7: ("ext", 1), 0xc8: ("ext", 2), 0xc9: ("ext", 4)}
_FIXEXT = {0xd4: 1, 0xd5: 2, 0xd6: 4, 0xd7: 8, 0xd8: 16}


def _take(buf: bytes, pos: int, n: int) -> tuple[bytes, int]:
    if n < 0 or pos + n > len(buf):
        raise FrameError(f"a field runs past the header's end ({pos + n} > {len(buf)} bytes)")
    return buf[pos:pos + n], pos + n


def unpack(buf: bytes, pos: int = 0, depth: int = 0) -> tuple[Any, int]:
    """The msgpack value at ``buf[pos:]`` and the position after it (ext values as raw bytes)."""
    if depth > 8:
        raise FrameError("msgpack nested deeper than a frame header is")
    head, pos = _take(buf, pos, 1)
    code = head[0]
    if code < 0x80 or code >= 0xe0:  # positive and negative fixint
        return code - (code >= 0xe0) * 256, pos
    if code in _FIXED:
        return _FIXED[code], pos
    if code in _INTS:
        size, signed = _INTS[code]
        raw, pos = _take(buf, pos, size)
        return int.from_bytes(raw, "big", signed=signed), pos
    if code in _FIXEXT:
        return _take(buf, pos, 1 + _FIXEXT[code])
    if 0xa0 <= code <= 0xbf:
        kind, n = "str", code - 0xa0
    elif 0x90 <= code <= 0x9f:
        kind, n = "array", code - 0x90
    elif 0x80 <= code <= 0x8f:
        kind, n = "map", code - 0x80
    elif code in _LENGTHS:
        kind, size = _LENGTHS[code]
        raw, pos = _take(buf, pos, size)
        n = int.from_bytes(raw, "big")
    else:
        raise FrameError(f"msgpack type 0x{code:02x} does not belong in a frame header")
    if kind in ("str", "bin"):
        raw, pos = _take(buf, pos, n)
        return (raw.decode("latin-1") if kind == "str" else raw), pos  # latin-1: one char per byte
    if kind == "ext":
        return _take(buf, pos, 1 + n)
    items = []
    for _ in range(n * (2 if kind == "map" else 1)):
        item, pos = unpack(buf, pos, depth + 1)
        items.append(item)
    if kind == "array":
        return items, pos
    try:
        return dict(zip(items[::2], items[1::2])), pos
    except TypeError as e:  # a key that cannot be one
        raise FrameError("a msgpack map with an unhashable key") from e


@dataclass(frozen=True)
class Layout:
    """What a frame's header declares: data bytes, item size, and for ``b2nd`` frames the shapes."""

    nbytes: int
    typesize: int
    shape: tuple[int, ...] | None = None
    blockshape: tuple[int, ...] | None = None
    chunkshape: tuple[int, ...] | None = None


def layout(frame: bytes | memoryview, known: dict[bytes, Layout] | None = None) -> Layout:
    """The :class:`Layout` of one contiguous frame (the whole frame's bytes).

    ``known`` caches layouts by header: frames whose headers differ only in the frame's and the
    compressed data's sizes have the same layout, so the chunks of one dataset are parsed once.
    Only headers with these two as 8-byte integers at bytes 15 and 38 (the form c-blosc2 writes)
    are cached, so that the bytes left out of the key are those two and nothing else.
    """
    if len(frame) < 48 or frame[0] & 0xF0 != 0x90 or bytes(frame[1:10]) != b"\xa8b2frame\x00":
        raise FrameError("not a Blosc2 frame (no b2frame magic)")
    header_size = int.from_bytes(frame[11:15], "big") if frame[10] == 0xd2 else -1
    if not 48 <= header_size <= len(frame):
        raise FrameError(f"header size {header_size} outside the frame's {len(frame)} bytes")
    header = bytes(frame[:header_size])
    key = header[:16] + header[24:39] + header[47:]
    canonical = header[15] == 0xcf and header[24] == 0xa4 and header[29] == 0xd3 and header[38] == 0xd3
    if known is not None and key in known:
        declared = int.from_bytes(header[16:24], "big")
        if declared != len(frame):
            raise FrameError(f"frame size {declared} is not the stored {len(frame)} bytes")
        return known[key]
    found = _parse(header, len(frame))
    if known is not None and canonical:
        known[key] = found
    return found


def _parse(header: bytes, frame_size: int) -> Layout:
    """The :class:`Layout` a frame header declares, every field checked."""
    fields, _ = unpack(header)
    if not isinstance(fields, list) or len(fields) < 10:
        raise FrameError("the frame header is not a msgpack array of its fields")
    _, _, declared_size, flags, nbytes, _, typesize = fields[:7]
    if declared_size != frame_size:
        raise FrameError(f"frame size {declared_size!r} is not the stored {frame_size} bytes")
    if not isinstance(flags, str) or len(flags) != 4 or ord(flags[1]) & 0x0F != 0:
        raise FrameError("not a contiguous frame (its flags)")
    if not (isinstance(nbytes, int) and isinstance(typesize, int) and nbytes >= 0 and typesize > 0):
        raise FrameError("the frame's sizes are not positive integers")
    metalayers = fields[-1]
    if not (isinstance(metalayers, list) and len(metalayers) == 3 and isinstance(metalayers[1], dict)):
        raise FrameError("the frame header ends without its metalayers")
    offset = metalayers[1].get("b2nd")
    if offset is None:
        return Layout(nbytes, typesize)
    if not isinstance(offset, int) or not 0 <= offset < len(header):
        raise FrameError(f"b2nd metalayer offset {offset!r} outside the header")
    content, _ = unpack(header, offset)
    meta, _ = unpack(content) if isinstance(content, bytes) else (None, 0)
    if not (isinstance(meta, list) and len(meta) >= 5 and isinstance(meta[1], int)
            and all(isinstance(m, list) and len(m) == meta[1] and all(isinstance(v, int) and v > 0 for v in m)
                    for m in meta[2:5])):
        raise FrameError("the b2nd metalayer is not [version, ndim, shape, chunkshape, blockshape]")
    return Layout(nbytes, typesize, tuple(meta[2]), tuple(meta[4]), tuple(meta[3]))


class Decoder:
    """The frame decoder of the c-blosc2 library inside hdf5plugin's Blosc2 filter.

    Raises
    ------
    FrameError
        When the library is not there or lacks the functions (the caller then reads through HDF5).
    """

    def __init__(self) -> None:
        try:
            lib = ctypes.CDLL(hdf5plugin.get_config().registered_filters["blosc2"])
            self._from_buffer = lib.blosc2_schunk_from_buffer
            self._decompress = lib.blosc2_schunk_decompress_chunk
            self._free = lib.blosc2_schunk_free
            lib.blosc2_init()
        except (KeyError, OSError, AttributeError) as e:
            raise FrameError(f"hdf5plugin's Blosc2 library is not usable here: {e}") from e
        self._from_buffer.restype = ctypes.c_void_p
        self._from_buffer.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_bool]
        self._decompress.restype = ctypes.c_int
        self._decompress.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p, ctypes.c_int32]
        self._free.argtypes = [ctypes.c_void_p]

    def decode(self, frame: np.ndarray, nbytes: int, out: np.ndarray) -> None:
        """Decode the one chunk of ``frame`` (uint8, C-contiguous) into ``out``, exactly ``nbytes``."""
        if out.nbytes < nbytes or not (frame.flags.c_contiguous and out.flags.c_contiguous):
            raise FrameError("buffers too small or not contiguous")
        schunk = self._from_buffer(frame.ctypes.data, frame.nbytes, False)
        if not schunk:
            raise FrameError("c-blosc2 does not read the frame")
        try:
            got = self._decompress(schunk, 0, out.ctypes.data, nbytes)
        finally:
            self._free(schunk)
        if got != nbytes:
            raise FrameError(f"the frame decoded to {got} bytes, not {nbytes}")
