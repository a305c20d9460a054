"""Damaged input never escapes as anything but InputError (arbitrary and mutated real files)."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from labflow.errors import InputError
from labflow.io.afm import AfmFile, read_afm

SUFFIXES = [".gwy", ".gsf", ".ibw", ".di", ".spm", ".001", ".tiff", ".nid", ".txt", ".xyz",
            ".csv", ".txt.gz"]
MAGICS = [b"", b"GWYP", b"GWYO", b"Gwyddion Simple Field 1.0\n", b"\\*File list\r\n",
          b"II*\x00", b"MM\x00*", b"[DataSet]\r\n", b"\x1f\x8b", b"\x05\x00", b"# Width: 1 um\n"]
REAL = ["PTO_110_Virgin0001.gwy", "gwyfile_test.gwy", "GwiddionReader_chip.gsf",
        "IgorIBWReader_P0089OP0027.ibw", "10x10-one_channel_without_name.ibw", "di-3.di",
        "example_ps.tiff", "nid-1.nid", "gwyddion-export-english.txt", "xyz-1.txt",
        "matrix-5.txt"]
# derandomize: the same examples on every run (a seeded sample in CI, reproducible when it fails)
FUZZ = settings(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("afm_fuzz")


@pytest.fixture(scope="module")
def originals(shared_data) -> dict[str, bytes]:
    return {name: (shared_data / "afm" / name).read_bytes() for name in REAL}


def only_input_error(path: Path) -> None:
    """Reading ``path`` returns an AfmFile or raises InputError; anything else fails the test."""
    try:
        assert isinstance(read_afm(path, pitch=(1e-6, 1e-6)), AfmFile)
    except InputError as error:
        assert "\n" not in str(error)


@settings(FUZZ, max_examples=300)
@given(magic=st.sampled_from(MAGICS), body=st.binary(max_size=2048),
       suffix=st.sampled_from(SUFFIXES))
def test_arbitrary_bytes(scratch, magic, body, suffix):
    path = scratch / f"arbitrary{suffix}"
    path.write_bytes(magic + body)
    only_input_error(path)


@settings(FUZZ, max_examples=150)
@given(name=st.sampled_from(REAL), data=st.data())
def test_mutated_real_files(scratch, originals, name, data):
    raw = bytearray(originals[name])
    if data.draw(st.booleans(), label="truncate"):
        raw = raw[:data.draw(st.integers(0, len(raw) - 1), label="cut at")]
    else:
        head = min(len(raw), 40_000)  # the headers of all formats lie in the first 40 kB
        for _ in range(data.draw(st.integers(1, 8), label="flips")):
            at = data.draw(st.integers(0, head - 1), label="offset")
            raw[at] = data.draw(st.integers(0, 255), label="byte")
    path = scratch / f"mutated_{name}"
    path.write_bytes(bytes(raw))
    only_input_error(path)


@pytest.mark.parametrize("name", [n for n in REAL if not n.endswith(".txt")])
def test_truncated_binary_files_are_refused(scratch, originals, name):
    """Half a file is always refused (a truncated .gwy once made the gwyfile package hang)."""
    path = scratch / f"half_{name}"
    path.write_bytes(originals[name][:len(originals[name]) // 2])
    with pytest.raises(InputError, match=path.name):
        read_afm(path, pitch=(1e-6, 1e-6))
