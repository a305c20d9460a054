"""AFM readers against the real vendor files in ../shared/data/afm (sizes from its README)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from labflow.afm.level import Plane, RowAlign, level
from labflow.errors import InputError
from labflow.io.afm import AfmFile, read_afm

UM, NM = 1e-6, 1e-9
SCHEMA_FILE = Path(__file__).resolve().parents[2] / "data_schema" / "afm_scan.v1.json"
SCHEMA = json.loads(SCHEMA_FILE.read_text())["properties"]  # the store's afm_scan record
PITCH = (1 * UM, 1 * UM)  # for the files without lateral calibration


def afm(shared_data, name: str, **kwargs) -> AfmFile:
    return read_afm(shared_data / "afm" / name, **kwargs)


def levelled_rms(z: np.ndarray) -> float:
    """RMS height after row alignment and a plane fit, metres."""
    return float(level(z, [RowAlign(), Plane()])[0].std())


# file, read_afm kwargs, format, channel names, shape, physical size (h, w) in m, z units
CASES = [
    ("PTO_110_Virgin0001.gwy", {}, "gwy",
     ["HeightRetrace", "AmplitudeRetrace", "DeflectionRetrace", "PhaseRetrace"], (256, 256),
     (10.039 * UM, 10.039 * UM), ["m", "m", "m", "deg"]),
    ("gwyfile_test.gwy", {"pitch": PITCH}, "gwy", ["Test"], (128, 128), (128 * UM, 128 * UM),
     [""]),
    ("GwiddionReader_chip.gsf", {}, "gsf", ["Topography"], (300, 300), (80 * UM, 80 * UM), ["m"]),
    ("IgorIBWReader_P0089OP0027.ibw", {}, "ibw",
     ["HeightRetrace", "AmplitudeRetrace", "DeflectionRetrace", "PhaseRetrace",
      "UserIn0Retrace"], (256, 256), (2 * UM * 256 / 255,) * 2, ["m", "m", "m", "deg", "V"]),
    ("10x10-one_channel_without_name.ibw", {"pitch": PITCH}, "ibw", ["gwy3093074346"], (10, 10),
     (10 * UM, 10 * UM), [""]),
    ("di-3.di", {}, "nanoscope", ["ZSensor", "AmplitudeError", "Phase", "Height"],
     (256, 256), (10 * UM, 10 * UM), ["m", "V", "deg", "m"]),
    ("example_ps.tiff", {}, "park-tiff", ["Z Height"], (512, 512), (1 * UM, 1 * UM), ["m"]),
    ("nid-1.nid", {}, "nid", [f"{d} {n}" for d in ("Forward", "Backward") for n in
                              ("Deflection", "Z-Axis", "Friction force", "Z-AxisSensor")],
     (256, 256), (20 * UM, 20 * UM), ["N", "m", "V", "m"] * 2),
    ("gwyddion-export-english.txt", {}, "gwyddion-ascii", ["My Channel Name"], (4, 3),
     (5678.9 * NM, 12.34 * UM), ["m"]),
    ("xyz-1.txt", {"pitch": PITCH}, "xyz", ["z"], (4, 4), (4 * UM, 4 * UM), [""]),
    ("matrix-5.txt", {"pitch": PITCH, "z_unit": "m"}, "matrix", ["Height"], (10, 10),
     (10 * UM, 10 * UM), ["m"]),
]


@pytest.mark.parametrize("name, kwargs, fmt, names, shape, size, units", CASES,
                         ids=[c[0] for c in CASES])
def test_real_file_structure(shared_data, name, kwargs, fmt, names, shape, size, units):
    result = afm(shared_data, name, **kwargs)
    assert result.format == fmt
    assert [c.name for c in result.channels] == names
    assert [c.z_unit for c in result.channels] == units
    raw = (shared_data / "afm" / name).read_bytes()
    assert result.source_sha256 == hashlib.sha256(raw).hexdigest()
    json.dumps(result.instrument_metadata, allow_nan=False)
    for ch in result.channels:
        assert ch.data.shape == shape and ch.data.dtype == np.float64
        np.testing.assert_allclose(ch.size, size, rtol=1e-4)
        assert ch.pitch_source == ("caller" if "pitch" in kwargs else "file")
        assert ch.direction in SCHEMA["direction"]["enum"]
        assert ch.pitch_convention in SCHEMA["pitch_convention"]["enum"]


@pytest.mark.parametrize("name, channel, low, high", [
    ("PTO_110_Virgin0001.gwy", "HeightRetrace", 1 * NM, 50 * NM),
    ("IgorIBWReader_P0089OP0027.ibw", "HeightRetrace", 1 * NM, 50 * NM),
    ("di-3.di", "Height", 5 * NM, 100 * NM),
    ("di-3.di", "ZSensor", 5 * NM, 100 * NM),
    ("example_ps.tiff", "Z Height", 1 * NM, 50 * NM),
    ("nid-1.nid", "Forward Z-Axis", 1 * NM, 50 * NM),
    ("nid-1.nid", "Backward Z-AxisSensor", 1 * NM, 50 * NM),
])
def test_heights_are_plausible_metres(shared_data, name, channel, low, high):
    """Levelled RMS roughness of real scans is nm to tens of nm, not volts or micrometres."""
    for ch in afm(shared_data, name, channel=channel).channels:
        assert low < levelled_rms(ch.data) < high


def test_nanoscope_scaling_is_raw_times_v_per_lsb_times_sensitivity(shared_data):
    """One count of 'Height' = 0.0050354 V/LSB × 34.55678 nm/V (di-3.di header)."""
    height = afm(shared_data, "di-3.di", channel="Height").channels[0].data
    step = np.diff(np.unique(height)).min()
    np.testing.assert_allclose(step, 0.0050354 * 34.55678 * NM, rtol=1e-4)


def test_nanoscope_height_and_sensor_agree(shared_data):
    """Two independent calibrations (piezo × Zsens, sensor × ZsensSens) see the same relief."""
    result = afm(shared_data, "di-3.di")
    sensor, height = (levelled_rms(result.channel(n).data) for n in ("ZSensor", "Height"))
    assert 0.7 < sensor / height < 1.4


def test_nanosurf_forward_and_backward_images_match(shared_data):
    """Trace and retrace height-sensor images correlate, mirrored ones less: the binary blocks
    are assigned to the right channels and both are stored left to right."""
    trace, retrace = (level(c.data, [RowAlign(), Plane()])[0]
                      for c in afm(shared_data, "nid-1.nid").channels if c.name.endswith("Z-AxisSensor"))
    same = np.corrcoef(trace.ravel(), retrace.ravel())[0, 1]
    mirrored = np.corrcoef(trace.ravel(), retrace[:, ::-1].ravel())[0, 1]
    assert same > 0.95 and same > mirrored


def test_igor_pitch_convention_from_note(shared_data):
    """The note says ScanSize 2 µm over 256 points; the wave step is ScanSize / (N − 1)."""
    result = afm(shared_data, "IgorIBWReader_P0089OP0027.ibw")
    assert float(result.instrument_metadata["note"]["ScanSize"]) == 2e-6
    for ch in result.channels:
        assert ch.pitch_convention == "size/(N-1)"
        np.testing.assert_allclose(ch.pitch, (2 * UM / 255, 2 * UM / 255), rtol=1e-6)


def test_gwy_pitch_convention(shared_data):
    ch = afm(shared_data, "PTO_110_Virgin0001.gwy").channels[0]
    assert ch.pitch_convention == "size/N"
    np.testing.assert_allclose(ch.pitch, (10.039 * UM / 256,) * 2, rtol=1e-4)


def test_text_values_and_layout(shared_data):
    export = afm(shared_data, "gwyddion-export-english.txt").channels[0]
    np.testing.assert_array_equal(export.data[0], [1, 1.5, 3])
    xyz = afm(shared_data, "xyz-1.txt", pitch=PITCH).channels[0].data
    expected = np.ones((4, 4))
    expected[1:3, 1] = 2  # rows are y, columns x: points (x=1, y=1) and (x=1, y=2) have z = 2
    np.testing.assert_array_equal(xyz, expected)
    matrix = afm(shared_data, "matrix-5.txt", pitch=PITCH).channels[0].data
    np.testing.assert_array_equal(matrix[:5], 2)
    np.testing.assert_array_equal(matrix[5:], 0)


@pytest.mark.parametrize("name, message", [
    ("di_corrupted.di", "holds an image but is not a .{1,3}Ciao image list"),
    ("GwiddionReader_chip_legacy_GWYO.gwy", "Gwyddion 1.x"),
    ("nonsense_txt_file.txt", "could not convert string 'This'"),
    ("matrix-5.txt", "give its pixel pitch"),
    ("gwyfile_test.gwy", "no lateral calibration"),
])
def test_bad_files_are_refused_in_one_line(shared_data, name, message):
    with pytest.raises(InputError, match=message) as info:
        afm(shared_data, name)
    assert name in str(info.value) and "\n" not in str(info.value)


def test_pitch_conflict_names_both_values(shared_data):
    with pytest.raises(InputError, match=r"from the file, the caller gave \(1e-06, 1e-06\)"):
        afm(shared_data, "di-3.di", pitch=PITCH)
    ch = afm(shared_data, "di-3.di", channel=0, pitch=(10 * UM / 256, 10 * UM / 256)).channels[0]
    assert ch.pitch_source == "file"


def test_channel_selection(shared_data):
    assert [c.name for c in afm(shared_data, "di-3.di", channel=-1).channels] == ["Height"]
    assert [c.direction for c in afm(shared_data, "nid-1.nid", channel="Backward Z-Axis").channels
            ] == ["retrace"]
    with pytest.raises(InputError, match="did you mean 'Height'"):
        afm(shared_data, "di-3.di", channel="Heigth")
    with pytest.raises(InputError, match="index 4 out of range"):
        afm(shared_data, "di-3.di", channel=4)


def test_missing_and_unknown_files(tmp_path):
    with pytest.raises(InputError, match="cannot be read"):
        read_afm(tmp_path / "absent.gwy")
    (tmp_path / "scan.xlsx").write_bytes(b"PK\x03\x04")
    with pytest.raises(InputError, match="unknown AFM file type '.xlsx'"):
        read_afm(tmp_path / "scan.xlsx")


def test_litho_raw_scans(shared_data):
    """The raw two-photon scans: 540×540 tab-separated heights in metres, gzip-compressed."""
    scans = sorted((shared_data / "litho_pairs" / "raw_scans" / "afm").glob("FOV*.txt.gz"))
    assert scans
    for path in scans:
        ch = read_afm(path, pitch=(0.1 * UM, 0.1 * UM)).channels[0]
        assert ch.data.shape == (540, 540) and ch.pitch_source == "caller"
        assert ch.data.min() >= 0 and 0.3 * UM < ch.data.max() < 3 * UM


@pytest.mark.parametrize("name", ["GwiddionReader_chip.gsf", "PTO_110_Virgin0001.gwy"])
def test_gwyddion_origin_is_the_first_pixel_centre(shared_data, name):
    """Gwyddion offsets place the field's corner; pixel j's centre lies (j + 1/2) dx past it
    (libgwyprocess gwy_data_field_jtor: "use col + 0.5" for matrix indices). These files have no
    offset, so the first centre is half a pitch from the corner."""
    channel = read_afm(shared_data / "afm" / name).channels[0]
    assert channel.origin == pytest.approx((channel.pitch[0] / 2, channel.pitch[1] / 2), rel=1e-12)


def test_gsf_offset_moves_the_origin_by_the_offset(tmp_path):
    header = (b"Gwyddion Simple Field 1.0\nXRes = 4\nYRes = 2\nXReal = 8e-06\nYReal = 2e-06\n"
              b"XOffset = 3e-06\nYOffset = -1e-06\nXYUnits = m\nZUnits = m\n")
    header += b"\0" * (4 - len(header) % 4)
    (tmp_path / "s.gsf").write_bytes(header + (np.arange(8, dtype="<f4") * 1e-9).tobytes())
    channel = read_afm(tmp_path / "s.gsf").channels[0]
    assert channel.pitch == pytest.approx((1e-6, 2e-6))
    assert channel.origin == pytest.approx((-1e-6 + 0.5e-6, 3e-6 + 1e-6), rel=1e-12)


def test_park_orientation_is_the_instruments_own_preview(shared_data):
    """The Park TIFF's first page is the instrument software's rendering (palette indices, half
    size): the heights as read, binned 2 x 2, follow it, and neither flip does."""
    import tifffile

    path = shared_data / "afm" / "example_ps.tiff"
    heights = read_afm(path).channels[0].data
    with tifffile.TiffFile(path) as tif:
        preview = tif.pages[0].asarray().astype(np.float64)
    binned = heights.reshape(256, 2, 256, 2).mean(axis=(1, 3))
    r = lambda a: float(np.corrcoef(a.ravel(), preview.ravel())[0, 1])  # noqa: E731
    assert r(binned) > 0.99 and r(binned[::-1]) < 0.2 and r(binned[:, ::-1]) < 0.2
