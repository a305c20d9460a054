"""RAW checked as a format: IFDs, tiles and strips, levels, CFA tags and linearisation before LibRaw."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from labflow.capture.raw import check_mosaic, frame_metadata, read_raw
from labflow.capture.raw_structure import TYPE_SIZES, check_structure
from labflow.capture.synthetic import SensorModel, render_mosaic, write_dng
from labflow.errors import InputError

SENSOR = SensorModel(pattern="BGGR", bits=12, black_level=200)
# Values a DNG declares once, with nothing in the file to check them against: a one-byte change of
# them is stored as the changed value (the mosaic stays identical).
FREE_FIELDS = {"camera", "as_shot_wb", "white_balance_source", "color_matrix", "rgb_xyz_matrix", "exposure",
               "black_level", "white_level"}


def tags_of(path: Path, page: int = 0, sub: int | None = None) -> dict[int, tuple[int, int, int]]:
    """``{tag: (entry offset, value offset, value bytes)}`` of one IFD, as tifffile sees it."""
    import tifffile

    with tifffile.TiffFile(path) as t:
        p = t.pages[page]
        p = p.pages[sub] if sub is not None else p
        return {tg.code: (tg.offset, tg.valueoffset, TYPE_SIZES[int(tg.dtype)] * tg.count) for tg in p.tags}


def refused(path: Path, match: str = "") -> str:
    with pytest.raises(InputError, match=match) as e:
        read_raw(path)
    assert "\n" not in str(e.value) and str(path.name) in str(e.value)
    return str(e.value)


def patched(src: Path, dst: Path, changes: dict[int, int]) -> Path:
    data = bytearray(src.read_bytes())
    for offset, value in changes.items():
        data[offset] = value
    dst.write_bytes(bytes(data))
    return dst


@pytest.fixture(scope="module")
def blackmagic(shared_data) -> Path:
    return shared_data / "raw" / "Blackmagic.dng"


@pytest.fixture
def strip_dng(tmp_path) -> Path:
    scene = np.full((3, 32, 48), 0.3)
    scene[:, 10:20, 15:30] = 0.7
    return write_dng(tmp_path / "strip.dng", render_mosaic(scene, SENSOR, seed=3), SENSOR, exposure_s=0.01)


def subifd_dng(path: Path, byteorder: str = "<") -> tuple[Path, np.ndarray]:
    """A DNG as cameras write them: a small RGB preview in IFD0, the CFA mosaic in its SubIFD."""
    import tifffile

    mosaic = render_mosaic(np.full((3, 32, 48), 0.4), SENSOR, seed=5)
    head = [(50706, 1, 4, (1, 4, 0, 0), True), (50708, 2, 0, "labflow subifd", True),
            (271, 2, 0, "labflow", True)]
    cfa = [(33421, 3, 2, (2, 2), True), (33422, 1, 4, (2, 1, 1, 0), True), (50714, 4, 1, 200, True),
           (50717, 4, 1, 4095, True)]
    with tifffile.TiffWriter(path, byteorder=byteorder) as t:  # type: ignore[arg-type]
        t.write(np.zeros((8, 12, 3), np.uint8), photometric="rgb", subfiletype=1, subifds=1, extratags=head,
                metadata=None)
        t.write(mosaic, photometric=32803, subfiletype=0, extratags=cfa, metadata=None)
    return path, mosaic


# ---- the defects of the issue, each refused ---------------------------------------------------------

def test_plain_grayscale_tiff_is_not_stored_as_an_rggb_capture(tmp_path):
    import tifffile

    gray = np.random.default_rng(0).integers(0, 65535, (64, 80)).astype(np.uint16)
    for name in ("gray.tif", "gray.dng", "gray.nef"):
        tifffile.imwrite(tmp_path / name, gray)
        assert "plain TIFF image" in refused(tmp_path / name, "not a camera RAW")


@pytest.mark.parametrize("offset, share", [(496, "100%"), (497, "69%"), (500, "75%"), (504, "50%")])
def test_one_byte_tile_offset_changes_are_refused(blackmagic, tmp_path, offset, share):
    """Each of these one-byte changes stored a mosaic with ``share`` zeros before."""
    data = blackmagic.read_bytes()
    bad = patched(blackmagic, tmp_path / "tile.dng", {offset: data[offset] ^ 0x10})
    refused(bad, "tile .* does not start with a JPEG SOI marker")


def test_doubled_image_width_is_refused(blackmagic, tmp_path):
    """ImageWidth 4128 -> 8256 stored a 2176x8256 mosaic, half zeros, before."""
    data = bytearray(blackmagic.read_bytes())
    struct.pack_into("<I", data, 32, 8256)
    (tmp_path / "wide.dng").write_bytes(bytes(data))
    refused(tmp_path / "wide.dng", "4 TileOffsets for a 8256x2176 image that needs 8")


@pytest.mark.parametrize("tag, value, match", [
    (322, 1040, "its JPEG frame holds 2245632 samples of 12 bits, the 2176x1040 px block 2263040"),
    (257, 2166, r"DefaultCropOrigin \[16, 8\] \+ DefaultCropSize \[4096, 2160\] does not fit the 4128x2166")])
def test_a_tile_or_image_size_that_disagrees_with_the_file_is_refused(blackmagic, tmp_path, tag, value,
                                                                     match):
    """TileWidth is checked against the JPEG frame of each tile, ImageLength against the default crop."""
    _, at, _ = tags_of(blackmagic)[tag]
    data = bytearray(blackmagic.read_bytes())
    struct.pack_into("<I", data, at, value)
    (tmp_path / "size.dng").write_bytes(bytes(data))
    refused(tmp_path / "size.dng", match)


def test_one_bit_per_sample_dng_is_refused(tmp_path):
    """BitsPerSample 1 stored a mosaic of 0/1 under a black level of 512 before."""
    sensor = SensorModel(black_level=512, bits=12)
    src = write_dng(tmp_path / "src.dng", render_mosaic(np.full((3, 32, 48), 0.3), sensor), sensor)
    _, value, _ = tags_of(src)[258]
    refused(patched(src, tmp_path / "onebit.dng", {value: 1}), r"BitsPerSample \[1\]")


def test_non_monotonic_linearization_table_is_refused(blackmagic, tmp_path):
    """One changed entry of the 4096-entry table changed thousands of pixels silently before."""
    _, table, _ = tags_of(blackmagic)[50712]
    data = blackmagic.read_bytes()
    at = table + 2 * 1000 + 1
    refused(patched(blackmagic, tmp_path / "lin.dng", {at: data[at] ^ 0x40}),
            "LinearizationTable falls at entry 1001")


def test_a_mosaic_of_zeros_or_below_black_is_refused(tmp_path):
    zeros = write_dng(tmp_path / "zeros.dng", np.zeros((32, 48), np.uint16), SENSOR)
    refused(zeros, r"100.0% of its samples are 0 under a black level of 200")
    y = np.full((8, 8), 300, np.uint16)
    check_mosaic(y, 200, Path("ok"))  # a lit frame
    dark = np.random.default_rng(1).normal(200, 3, (64, 64)).round().astype(np.uint16)
    check_mosaic(dark, 200, Path("dark"))  # a dark frame: about half below black, few zeros
    y[:1, :1] = 0
    with pytest.raises(InputError, match="1.6% of its samples are 0"):
        check_mosaic(y, 200, Path("x"))
    half = np.zeros((8, 8), np.uint16)
    half[::2] = 3
    check_mosaic(half, 0, Path("black zero"))  # black 0: a dark frame is about half zeros
    with pytest.raises(InputError, match="holds no image: 100.0% of its samples are 0"):
        check_mosaic(np.zeros((8, 8), np.uint16), 0, Path("x"))
    with pytest.raises(InputError, match="100.0% of its samples lie below its black level"):
        check_mosaic(np.full((8, 8), 100, np.uint16), 200, Path("x"))


def test_a_block_decoded_to_zeros_is_refused():
    from labflow.capture.raw_structure import Block, RawLayout

    y = np.full((200, 200), 300, np.uint16)
    y[199] = 0  # 0.5 % of the samples, under the 1 % limit, but the whole of strip 2
    blocks = (Block(8, 1, 0, 0, 100, 200), Block(9, 1, 100, 0, 99, 200), Block(10, 1, 199, 0, 1, 200))
    layout = RawLayout(width=200, height=200, bits=16, blocks=blocks)
    with pytest.raises(InputError, match=r"tile/strip 2 \(at byte 10\) decoded to all zeros"):
        check_mosaic(y, 64, Path("x"), layout)
    check_mosaic(y, 0, Path("x"), layout)  # black 0: a row of zeros can be a dark row


def test_cfa_tags_are_required_and_linear_dng_refused(tmp_path, strip_dng):
    import tifffile

    y = render_mosaic(np.full((3, 32, 48), 0.3), SENSOR)
    tifffile.imwrite(tmp_path / "nocfa.dng", y, photometric=32803, metadata=None,
                     extratags=[(50706, 1, 4, (1, 4, 0, 0), True), (50717, 4, 1, 4095, True)])
    refused(tmp_path / "nocfa.dng", "no CFARepeatPatternDim and CFAPattern tag")
    _, photometric, _ = tags_of(strip_dng)[262]
    linear = patched(strip_dng, tmp_path / "linear.dng", {photometric: 34892 & 0xFF,
                                                          photometric + 1: 34892 >> 8})
    refused(linear, "LinearRaw DNG")


def test_white_level_must_be_above_black(tmp_path):
    sensor = SensorModel(black_level=200, bits=12)
    src = write_dng(tmp_path / "src.dng", render_mosaic(np.full((3, 32, 48), 0.3), sensor), sensor)
    _, white, _ = tags_of(src)[50717]
    refused(patched(src, tmp_path / "w.dng", {white: 100, white + 1: 0}), "WhiteLevel 100 is not above")


# ---- the IFD walk -------------------------------------------------------------------------------------

@pytest.mark.parametrize("byteorder", ["<", ">"])
def test_raw_in_a_subifd_is_found_in_either_byte_order(tmp_path, byteorder):
    path, mosaic = subifd_dng(tmp_path / "sub.dng", byteorder)
    layout = check_structure(path.read_bytes(), "sub.dng")
    assert (layout.width, layout.height, layout.dng, layout.camera) == (48, 32, True, "labflow")
    frame = read_raw(path)
    assert frame.pattern == "BGGR" and np.array_equal(frame.mosaic, mosaic)


def test_loops_and_out_of_file_offsets_are_refused(tmp_path):
    path, _ = subifd_dng(tmp_path / "sub.dng")
    data = path.read_bytes()
    (n0,) = struct.unpack_from("<H", data, 8)
    next0 = 8 + 2 + 12 * n0  # IFD0's link to the next IFD
    _, subifds, _ = tags_of(path)[330]
    (sub_at,) = struct.unpack_from("<I", data, subifds)
    (n1,) = struct.unpack_from("<H", data, sub_at)
    for name, at, value, match in [
            ("chain", next0, 8, "points back at an IFD already read"),
            ("sub-self", subifds, 8, "points back at an IFD already read"),
            ("sub-link", sub_at + 2 + 12 * n1, sub_at, "an IFD already read"),
            ("sub-out", subifds, len(data) + 100, "outside the file"),
            ("first-out", 4, len(data) - 2, "runs past the end")]:
        bad = bytearray(data)
        struct.pack_into("<I", bad, at, value)
        (tmp_path / f"{name}.dng").write_bytes(bytes(bad))
        refused(tmp_path / f"{name}.dng", match)


# ---- every structural tag, one byte at a time ----------------------------------------------------------

STRUCTURAL = (254, 256, 257, 258, 259, 262, 273, 277, 278, 279, 284, 330, 339, 33421, 33422, 50706,
              50713, 50714, 50717)


def _outcome(path: Path, base) -> str:
    """``refused``, ``same`` or ``free:<fields>``; fails on anything else."""
    try:
        frame = read_raw(path)
    except InputError as e:
        assert "\n" not in str(e)
        return "refused"
    assert frame.mosaic.shape == base.mosaic.shape and np.array_equal(frame.mosaic, base.mosaic), path
    a, b = frame_metadata(frame), frame_metadata(base)
    changed = {k for k in a if k != "source" and a[k] != b[k]}
    assert changed <= FREE_FIELDS, (path, changed)
    return "free:" + ",".join(sorted(changed)) if changed else "same"


def test_every_structural_tag_survives_one_byte_changes(tmp_path, strip_dng):
    """Seeded: every byte of each structural tag's entry and value (first 16 bytes), in the strip DNG and
    the SubIFD DNG, XORed with three random values: refused in one line, or the identical mosaic with at
    most a free field changed (about 1,500 files)."""
    rng = np.random.default_rng(22)
    sub, _ = subifd_dng(tmp_path / "sub.dng")
    outcomes: dict[str, int] = {}
    for src, ifds in ((strip_dng, [tags_of(strip_dng)]), (sub, [tags_of(sub), tags_of(sub, 0, 0)])):
        base = read_raw(src)
        data = src.read_bytes()
        spots = sorted({at for tags in ifds for tag, (entry, value, size) in tags.items() if tag in STRUCTURAL
                        for at in [*range(entry, entry + 12), *range(value, value + min(size, 16))]})
        for k, at in enumerate(spots):
            for x in rng.choice(np.arange(1, 256), 3, replace=False):
                path = patched(src, tmp_path / f"f{k}.dng", {at: data[at] ^ int(x)})
                kind = _outcome(path, base).split(":")[0]
                outcomes[kind] = outcomes.get(kind, 0) + 1
                path.unlink()
    assert outcomes["refused"] > 3 * outcomes.get("same", 0)  # most of the structure is load-bearing
