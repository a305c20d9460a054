"""Single-byte flips in the headers of the afm-more files: refused in one line, or the same
numbers, or a change confined to a field labflow cannot check (listed below as FREE).

A flip is a one-bit change (XOR 0x01: a digit becomes its neighbour, a letter its twin) at
positions drawn with a fixed seed from each file's header. "The same numbers" means the same
channels with the same shapes, pitches, units and values; the metadata may differ. The free
fields are the values a file states once and nothing else in it confirms: channel names and
units, dates and comments, the scan size and the z scale factors. A flip anywhere else must be
refused or leave every number as it was.
"""

from __future__ import annotations

import gzip
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from labflow.errors import InputError
from labflow.io.afm import AfmFile, read_afm

# file: (first header byte, end of the header region sampled, flips drawn)
HEADERS = {
    "wsxm/top-1.top": (0, 2245, 40), "wsxm/stp-1.stp": (0, 4607, 30),
    "wsxm/sample_0.top": (0, 2996, 30), "wsxm/sample_1_um_scale.top": (0, 3193, 30),
    "sxm/STM_nanonis_generic_4_5.sxm": (0, 2788, 40),
    "sxm/A151216.123306-02602.sxm": (0, 4598, 30),
    "nanonis-3ds/NanonisReader_STS_grid_lockin.3ds": (0, 480, 40),
    "mi/mi-1.mi": (0, 5073, 40), "seiko-xqd/data_2.xqd": (0, 2944, 60),
    "nanoscope/data_1.007": (0, 20480, 30), "nanoscope/di-5.di": (0, 80960, 30),
    "nanoscope/test_nanonis.000": (0, 40960, 30),
    "nanoscope/20200903_Egel2.0_00023.spm": (0, 80960, 30),
    "mdt/test_mdt.mdt": (0, 45433, 40), "mdt/GaAs_map.mdt": (0, 800, 15),
    "jpk/sample_0.jpk": (0, 14928, 40), "jpk/sample_0.jpk-qi-image": (0, 38860, 40),
    "jpk/sample_0.h5-jpk": (0, 4096, 10), "anasys-axz/PEA_BDA_film.axz": (0, 4096, 6),
}

# Text headers: the key of the line a flip falls in (for Nanonis .sxm the ``:TAG:`` above
# it) is free if it matches the format's pattern (case-insensitive). These are the fields each
# reader uses without a second statement to check them against.
FREE_KEYS = {
    "wsxm": r"^(acquisition channel|[xyz] amplitude|x scanning direction)$",
    "sxm": r"^(scan_range|data_info)$",
    "3ds": r"^grid settings$",
    "mi": r"^(bufferlabel|bufferunit|bufferrange|xlength|ylength|trace|direction)$",
    "nanoscope": r"^(@2:z scale|@sens\..*|scan size|@2:image data|line direction)$",
}
# Binary headers: byte ranges of the free values. Seiko: the x/y/z steps (0x98..0xB0).
# NT-MDT: frame dates, the MDA title and XML comment, each calibration's bias and scale
# (bytes 44..60) and its name/unit text. JPK TIFF: the values of JPK's tags for names, units,
# the retrace and reflect flags, the grid size and the slots' multipliers and offsets.
_JPK_FREE = {0x8042, 0x8043, 0x8045, 0x8050, 0x8051, 0x8052, 0x8053} | {
    base + 0x30 * n for n in range(16) for base in (0x80A2, 0x80A4, 0x80A5)}


def line_key(raw: bytes, at: int, kind: str) -> str:
    """The header key of the line holding byte ``at`` (Nanonis: the ``:TAG:`` above it)."""
    start = raw.rfind(b"\n", 0, at) + 1
    line = raw[start:raw.find(b"\n", at)].decode("latin-1")
    if kind == "sxm":
        tags = re.findall(r"^:([^\n]+):\s*$", raw[:at].decode("latin-1"), re.M)
        return tags[-1] if tags else line
    if kind == "mi":
        return line[:14].strip()
    return re.split(r": |=", line.strip("\\ \r"), maxsplit=1)[0].strip()


def is_free(name: str, raw: bytes, at: int) -> bool:
    """Whether byte ``at`` of ``name`` lies in a field listed as free (see the module doc)."""
    kind = {"wsxm": "wsxm", "sxm": "sxm", "nanonis-3ds": "3ds", "mi": "mi",
            "nanoscope": "nanoscope"}.get(name.split("/")[0])
    if kind is not None:
        return bool(re.match(FREE_KEYS[kind], line_key(raw, at, kind), re.I))
    if name.startswith("seiko"):
        return 0x98 <= at < 0xB0
    if name.startswith("mdt"):
        return any(a <= at < b for a, b in _mdt_free(raw))
    if name.startswith("jpk/sample_0.jpk"):
        return _tiff_free(raw, at)
    return False


def _mdt_free(raw: bytes) -> list[tuple[int, int]]:
    spans, frame = [], 33
    while frame + 22 <= len(raw):
        size, kind = struct.unpack_from("<IH", raw, frame)
        spans.append((frame + 8, frame + 22))  # date
        body = frame + 22
        if kind == 106:
            head = struct.unpack_from("<I", raw, body)[0]
            n_title, n_xml, n_view, n_spec, n_source, n_var = struct.unpack_from(
                "<6I", raw, body + 44)
            spans.append((body + head, body + head + n_title + n_xml + n_view + n_spec
                          + n_source))
            var = body + head + n_title + n_xml + n_view + n_spec + n_source
            at = var + 8 + struct.unpack_from("<I", raw, var + 4)[0]
            for _ in range(3):
                total, inner, n_name, n_comment, n_unit = struct.unpack_from("<5I", raw, at)
                spans += [(at + 44, at + 60), (at + 8 + inner,
                                               at + 8 + inner + n_name + n_comment + n_unit)]
                at += total
        frame += max(size, 22)
    return spans


def _tiff_free(raw: bytes, at: int) -> bool:
    import io

    import tifffile

    with tifffile.TiffFile(io.BytesIO(raw)) as tif:
        return any(tag.code in _JPK_FREE
                   and tag.valueoffset <= at < tag.valueoffset + max(tag.valuebytecount, 4)
                   for page in tif.pages for tag in page.tags.values())


def numbers(result: AfmFile) -> list[tuple]:
    return [(c.name, c.z_unit, c.quantity, c.direction, c.data.shape, c.pitch, c.data)
            for c in result.channels]


def same(a: list[tuple], b: list[tuple]) -> bool:
    return len(a) == len(b) and all(
        x[:5] == y[:5] and np.allclose(x[5], y[5], rtol=1e-12)
        and np.array_equal(x[6], y[6], equal_nan=True) for x, y in zip(a, b))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(HEADERS))
def test_header_flips(shared_data, tmp_path, name):
    original_path = shared_data / "afm-more" / name
    raw = original_path.read_bytes()
    reference = numbers(read_afm(original_path))
    start, end, count = HEADERS[name]
    rng = np.random.default_rng(sum(name.encode()))
    path = tmp_path / Path(name).name
    silent = []
    for at in sorted(rng.choice(np.arange(start, min(end, len(raw))), count, replace=False)):
        mutated = bytearray(raw)
        mutated[at] ^= 0x01
        path.write_bytes(bytes(mutated))
        try:
            result = read_afm(path)
        except InputError as error:
            assert "\n" not in str(error) and path.name in str(error), str(error)
            continue
        if not same(numbers(result), reference) and not is_free(name, raw, int(at)):
            silent.append(int(at))
    assert not silent, f"{name}: flips at {silent} changed numbers outside the free fields"


NEW_MAGICS = [b":NANONIS_VERSION:\n2\n:SCANIT_END:\n\x1a\x04", b'Grid dim="2 x 2"\r\n:HEADER_END:\r\n',
              b"WSxM file copyright UAM\r\nSxM Image file\r\nImage header size: 90\r\n",
              b"fileType      Image\ndata          BINARY\n", b"\x01\xb0\x93\xff",
              b"SPIZ000DFM", b"\\*Force file list\r\n", b"MM\x00*", b"\x89HDF\r\n\x1a\n",
              b"(a gzipped Anasys document)"]


@settings(deadline=None, max_examples=200, derandomize=True,  # the same examples every run
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(magic=st.sampled_from(NEW_MAGICS), body=st.binary(max_size=1024))
def test_arbitrary_bytes_after_new_magics(tmp_path, magic, body):
    """Whatever follows a magic the new readers claim, the outcome is a read or one line."""
    path = tmp_path / "arbitrary.bin"
    path.write_bytes(magic + body)
    if magic == NEW_MAGICS[-1]:
        path.write_bytes(gzip.compress(b'<?xml version="1.0"?><Document xmlns='
                                       b'"www.anasysinstruments.com"><HeightMaps>' + body))
    try:
        assert isinstance(read_afm(path), AfmFile)
    except InputError as error:
        assert "\n" not in str(error)


@pytest.mark.parametrize("name", sorted(HEADERS))
def test_half_files_are_refused(shared_data, tmp_path, name):
    """Each format declares its data length, so half a file is refused, naming the file."""
    raw = (shared_data / "afm-more" / name).read_bytes()
    path = tmp_path / Path(name).name
    path.write_bytes(raw[:len(raw) // 2])
    with pytest.raises(InputError, match=re.escape(path.name)) as info:
        read_afm(path)
    assert "\n" not in str(info.value)
