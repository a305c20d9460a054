"""Readers of the formats in ../shared/data/afm-more against those real files.

Every expected number below was read by hand from the file's own header (quoted in the case's
comment) or from the folder's README.md; none comes from an earlier run of the readers.
"""

from __future__ import annotations

import hashlib
import json
import re

import numpy as np
import pytest

from labflow.afm.level import Plane, RowAlign, level
from labflow.errors import InputError
from labflow.io.afm import AfmFile, read_afm

UM, NM = 1e-6, 1e-9


def more(shared_data, name: str, **kwargs) -> AfmFile:
    return read_afm(shared_data / "afm-more" / name, **kwargs)


def levelled(z: np.ndarray) -> np.ndarray:
    return level(z, [RowAlign(), Plane()])[0]


def corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])


# file, format, channel names, quantities, z units, shape (rows, cols), scan size (h, w) in m
CASES = [
    # [General Info] Number of rows/columns: 256; [Control] X/Y Amplitude: 600 nm
    ("wsxm/top-1.top", "wsxm", ["Topography"], ["height"], ["m"], (256, 256),
     (600 * NM, 600 * NM)),
    ("wsxm/stp-1.stp", "wsxm", ["Topography"], ["height"], ["m"], (256, 256),
     (600 * NM, 600 * NM)),
    # 512 × 512, X/Y Amplitude: 500 nm
    ("wsxm/sample_0.top", "wsxm", ["Topography"], ["height"], ["m"], (512, 512),
     (500 * NM, 500 * NM)),
    # 512 × 512, X/Y Amplitude: 2 µm written in Latin-1 (byte 0xB5, README)
    ("wsxm/sample_1_um_scale.top", "wsxm", ["Topography"], ["height"], ["m"], (512, 512),
     (2 * UM, 2 * UM)),
    # :SCAN_PIXELS: 256 256, :SCAN_RANGE: 4E-9 4E-9, :DATA_INFO: Z (m) and Current (A), both
    ("sxm/STM_nanonis_generic_4_5.sxm", "nanonis-sxm",
     ["Z (forward)", "Z (backward)", "Current (forward)", "Current (backward)"],
     ["height", "height", "current", "current"], ["m", "m", "A", "A"], (256, 256),
     (4 * NM, 4 * NM)),
    # :SCAN_PIXELS: 128 128, :SCAN_RANGE: 2E-9 2E-9, nine DATA_INFO channels, both directions
    ("sxm/A151216.123306-02602.sxm", "nanonis-sxm",
     [f"{n} ({d})" for n in ("Z", "Input_4", "Current", "Phase", "Amplitude",
                             "Frequency_Shift", "Excitation", "LIX_1_omega", "LIY_1_omega")
      for d in ("forward", "backward")],
     [q for q in ("height", "other", "current", "phase", "amplitude", "frequency", "other",
                  "current", "current") for _ in range(2)],
     [u for u in ("m", "V", "A", "deg", "m", "Hz", "V", "A", "A") for _ in range(2)],
     (128, 128), (2 * NM, 2 * NM)),
    # Grid dim="30 x 30", Grid settings=…;5.000000E-9;5.000000E-9;… (width; height)
    ("nanonis-3ds/NanonisReader_STS_grid_lockin.3ds", "nanonis-3ds", ["Z (m)"], ["height"],
     ["m"], (30, 30), (5 * NM, 5 * NM)),
    # Nanoscope v4.32: two '\*Ciao image list', Samps/line 256, Scan size: 2 2 ~m
    ("nanoscope/data_1.007", "nanoscope", ["Height", "Amplitude"], None, ["m", "V"],
     (256, 256), (2 * UM, 2 * UM)),
    # v7.3 (despite its name, README): five images of 512 × 512, Scan Size: 5 5 ~m
    ("nanoscope/test_nanonis.000", "nanoscope",
     ["Height", "ZSensor", "AmplitudeActual", "Phase", "AmplitudeError"], None,
     ["m", "m", "V", "deg", "V"], (512, 512), (5 * UM, 5 * UM)),
    # v10, Bytes/pixel: 4, 512 × 512, Scan Size: 1 1 ~m
    ("nanoscope/di-5.di", "nanoscope", ["ZSensor", "PeakForceError"], None, ["m", "V"],
     (512, 512), (1 * UM, 1 * UM)),
    # v9.2 force volume: the 16 × 16 height image, Scan Size: 2 2 ~m
    ("nanoscope/20200903_Egel2.0_00023.spm", "nanoscope-force-volume", ["Height"], ["height"],
     ["m"], (16, 16), (2 * UM, 2 * UM)),
    # JPK TIFF: grid tags 0x8042/0x8043 = 3.2691651420070083e-07 m, 0x8046/0x8047 = 256;
    # ten channel directories, 0x8051 retrace = 1 for the first five
    ("jpk/sample_0.jpk", "jpk-tiff",
     [f"{n} ({d})" for d in ("retrace", "trace") for n in (
         "Height", "Height (measured)", "Lock-In Amplitude", "Lock-In Phase", "Error Signal")],
     ["height", "height", "amplitude", "phase", "other"] * 2, ["m", "m", "m", "deg", "V"] * 2,
     (256, 256), (3.2691651420070083e-07,) * 2),
    # QI image: 0x8042/0x8043 = 4.999999999999986e-07 m, 100 × 100; the fit result of directory
    # 3 is named by its algorithm.object-name.fancy-name (tag 0x8053)
    ("jpk/sample_0.jpk-qi-image", "jpk-tiff",
     [f"{n} (trace)" for n in ("Height (measured)", "Vertical Deflection",
                               "Ref. Force Height at 40%", "Adhesion", "Height", "Slope")],
     ["height", "deflection", "height", "force", "height", "other"],
     ["m", "N", "m", "N", "m", "N/m"], (100, 100), (4.999999999999986e-07,) * 2),
    # JPK HDF5: position-pattern.grid.ilength/jlength 128, ulength/vlength 1.5e-07 m; nine
    # Channel_00N groups of 16384 pixels × 4 frames, each frame a channel
    ("jpk/sample_0.h5-jpk", "jpk-hdf5",
     [f"{n} ({d}) frame {k}" for n, d in (
         ("Error Signal", "trace"), ("Height", "trace"), ("Lock-In Phase", "retrace"),
         ("Height", "retrace"), ("Height (measured)", "trace"), ("Error Signal", "retrace"),
         ("Lock-In Amplitude", "trace"), ("Lock-In Amplitude", "retrace"),
         ("Lock-In Phase", "trace")) for k in range(4)],
     [q for q in ("other", "height", "phase", "height", "height", "other", "amplitude",
                  "amplitude", "phase") for _ in range(4)],
     [u for u in ("m", "m", "deg", "m", "m", "m", "m", "m", "deg") for _ in range(4)],
     (128, 128), (1.5e-07, 1.5e-07)),
    # NT-MDT: MDA frames titled 1F:Iprobe / 1B:Iprobe, axis calibrations 'um' with index
    # range 0..255 and scale 0.011767974683082529 um (pitch), measurand unit 'nA'
    ("mdt/GaAs_map.mdt", "nt-mdt", ["1F:Iprobe", "1B:Iprobe"], ["current", "current"],
     ["A", "A"], (256, 256), (256 * 0.011767974683082529 * UM,) * 2),
    ("mdt/test_mdt.mdt", "nt-mdt", ["1F:Iprobe"], ["current"], ["A"], (256, 256),
     (256 * 0.011767974683082529 * UM,) * 2),
    # Seiko: (134016 - 2944) / 2 = 256² counts; steps at 0x98/0xA0 39.05279273986817 and
    # 39.56694107055664 nm per pixel
    ("seiko-xqd/data_2.xqd", "seiko-xqd", ["Topography"], ["height"], ["m"], (256, 256),
     (256 * 39.56694107055664 * NM, 256 * 39.05279273986817 * NM)),
    # xPixels/yPixels 256, xLength/yLength 2.0e-005; four buffers with their 'trace'
    ("mi/mi-1.mi", "agilent-mi",
     ["Topography (Trace)", "Deflection (Trace)", "Friction (Trace)", "Friction (Retrace)"],
     ["height", "deflection", "deflection", "deflection"], ["m", "V", "V", "V"], (256, 256),
     (20 * UM, 20 * UM)),
]


@pytest.mark.parametrize("name, fmt, names, quantities, units, shape, size", CASES,
                         ids=[c[0] for c in CASES])
def test_structure(shared_data, name, fmt, names, quantities, units, shape, size):
    result = more(shared_data, name)
    assert result.format == fmt
    assert [c.name for c in result.channels] == names
    if quantities is not None:  # the Nanoscope image reader's quantities are tested elsewhere
        assert [c.quantity for c in result.channels] == quantities
    assert [c.z_unit for c in result.channels] == units
    raw = (shared_data / "afm-more" / name).read_bytes()
    assert result.source_sha256 == hashlib.sha256(raw).hexdigest()
    json.dumps(result.instrument_metadata, allow_nan=False)
    for ch in result.channels:
        assert ch.data.shape == shape and ch.data.dtype == np.float64
        assert np.isfinite(ch.data).all()
        np.testing.assert_allclose(ch.size, size, rtol=1e-6)
        assert ch.pitch_source == "file"


@pytest.mark.parametrize("name, z_range, date, setpoint", [
    # [General Info] Z Amplitude: 18.8851 nm; Acquisition time; [Control] Set Point
    ("wsxm/top-1.top", 18.8851 * NM, "03/11/2011, 20:23:46.484", "-0.3727 V"),
    ("wsxm/stp-1.stp", 13.7008 * NM, "03/11/2011, 20:23:46.484", "-0.3727 V"),
    ("wsxm/sample_0.top", 59.7449 * NM, "18/06/2021, 14:12:26.398", "-2.44 V"),
    ("wsxm/sample_1_um_scale.top", 4.53125 * NM, "14/05/2025, 16:30:58.167", "-2.45 V"),
])
def test_wsxm_z_amplitude_is_the_data_span(shared_data, name, z_range, date, setpoint):
    """WSxM's Z Amplitude is the span of the image (Gwyddion's and WSxM's convention)."""
    result = more(shared_data, name)
    z = result.channels[0].data
    np.testing.assert_allclose(np.ptp(z), z_range, rtol=1e-9)
    meta = result.instrument_metadata
    assert (meta["date"], meta["setpoint"]) == (date, setpoint)
    assert result.channels[0].direction == "trace"  # X scanning direction: Forward


def test_wsxm_double_values_are_in_the_stated_unit(shared_data):
    """stp-1.stp stores doubles in nm: header Maximum 12.8379, Minimum -0.862931."""
    z = more(shared_data, "wsxm/stp-1.stp").channels[0].data
    np.testing.assert_allclose([z.max(), z.min()], [12.8379 * NM, -0.862931 * NM], rtol=1e-5)


def test_wsxm_top_and_stp_of_one_scan_agree(shared_data):
    """top-1 and stp-1 share an acquisition time: the same relief, the same orientation."""
    top, stp = (levelled(more(shared_data, n).channels[0].data)
                for n in ("wsxm/top-1.top", "wsxm/stp-1.stp"))
    assert corr(top, stp) > 0.99 > 0.5 > max(corr(top, stp[::-1]), corr(top, stp[:, ::-1]))


def test_nanonis_backward_images_are_mirrored_to_match_forward(shared_data):
    """Nanonis stores backward lines right to left; once mirrored they match forward."""
    stm = more(shared_data, "sxm/STM_nanonis_generic_4_5.sxm")
    forward, backward = (levelled(stm.channel(f"Z ({d})").data) for d in ("forward", "backward"))
    assert corr(forward, backward) > 0.9 > 0 > corr(forward, backward[:, ::-1])
    afm = more(shared_data, "sxm/A151216.123306-02602.sxm")
    df = [levelled(afm.channel(f"Frequency_Shift ({d})").data) for d in ("forward", "backward")]
    assert corr(*df) > 0.9 > 0.5 > corr(df[0], df[1][:, ::-1])


def test_nanonis_metadata_and_constant_z(shared_data):
    stm = more(shared_data, "sxm/STM_nanonis_generic_4_5.sxm").instrument_metadata
    # :REC_DATE: 31.03.2023, :REC_TIME: 14:38:44, :SCAN_DIR: down, Z-Controller>Setpoint 500E-12 A
    assert stm["date"] == "31.03.2023 14:38:44" and stm["scan_direction"] == "down"
    assert stm["setpoint"] == "500E-12 A" and stm["instrument"] == "Nanonis Generic 4.5"
    afm = more(shared_data, "sxm/A151216.123306-02602.sxm")
    assert afm.instrument_metadata["scan_direction"] == "up"
    # README: Z is constant (Z-Controller OFF, :Z-Controller>Z (m): -21.8616E-9)
    np.testing.assert_allclose(afm.channel("Z (forward)").data, -21.8616 * NM, rtol=1e-5)


def test_nanonis_grid_topography(shared_data):
    """The 3ds grid: its Z (m) parameter per point, the 30 × 30 × 200-point spectra not stored."""
    result = more(shared_data, "nanonis-3ds/NanonisReader_STS_grid_lockin.3ds")
    z = result.channels[0].data
    meta = result.instrument_metadata
    assert "900 spectra of 200 points" in meta["not_stored"] and meta["grid_angle_deg"] == 45
    assert meta["date"] == "04.06.2016 20:13:23"
    # The first grid point's Z (m), read by hand: bytes 488..491 after ':HEADER_END:\r\n',
    # -1.6395191e-07 m; the first stored line is the bottom, so it is the last row here.
    np.testing.assert_allclose(z[-1, 0], -1.6395191e-07, rtol=1e-7)


def test_mi_scaling_and_metadata(shared_data):
    """Topography: bufferRange 2.9025 um is the full scale of the int32 counts (BINARY_32).

    The low 16 bits of every stored int32 are zero (a 16-bit converter), so the smallest
    height step is one 16-bit count: 2**16 / 2**31 × 2.9025 um = 2.9025 um / 2**15.
    """
    result = more(shared_data, "mi/mi-1.mi")
    z = result.channel("Topography (Trace)").data
    step = np.diff(np.unique(z)).min()
    assert step == pytest.approx(2.9025 * UM / 2**15, rel=1e-9)
    assert 1 * NM < levelled(z).std() < 50 * NM
    meta = result.instrument_metadata
    assert meta["date"] == "Tue Feb 18 15:00:51 2014" and meta["instrument"] == "PicoView 0x10c04"
    assert meta["mode"] == "Contact AFM" and float(meta["setpoint"]) == -2.0
    # Two Friction buffers told apart by their direction; retrace stored left to right.
    trace, retrace = (result.channel(f"Friction ({d})").data for d in ("Trace", "Retrace"))
    assert corr(trace, retrace) > 0.9
    assert [c.direction for c in result.channels] == ["trace"] * 3 + ["retrace"]


@pytest.mark.parametrize("name, channel, offset, dtype, per_count", [
    # '\@2:Z scale: V [Sens. Zscan] (0.006713765 V/LSB) 7.237438 V', '\@Sens. Zscan: V 11.39026
    # nm/V', Data offset 20480, 2 bytes: the value is the full scale of 2**16 counts (Gwyddion's
    # reading; the V/LSB figure × 2**16 = 440 V differs in this v4 file)
    ("nanoscope/data_1.007", "Height", 20480, "<i2", 7.237438 / 2**16 * 11.39026 * NM),
    # '(0.0007060985 V/LSB) 46.27417 V', Sens. Zsens 21.65764 nm/V, offset 40960
    ("nanoscope/test_nanonis.000", "Height", 40960, "<i2", 46.27417 / 2**16 * 21.65764 * NM),
    # 4 bytes: '(0.00000000572205 V/LSB) 24.57600 V', Sens. ZsensSens 842.6266 nm/V, offset 80960
    ("nanoscope/di-5.di", "ZSensor", 80960, "<i4", 24.576 / 2**32 * 842.6266 * NM),
    # force volume height image: '(0.006713765 V/LSB) 439.9933 V', Sens. Zsens 13.20300 nm/V,
    # Data offset 2178112, Data length 1024 = 4 bytes × 16 × 16 (Bytes/pixel says 2)
    ("nanoscope/20200903_Egel2.0_00023.spm", "Height", 2178112, "<i4",
     439.9933 / 2**32 * 13.203 * NM),
])
def test_nanoscope_heights_are_counts_times_the_header_scale(shared_data, name, channel, offset,
                                                             dtype, per_count):
    """Heights equal the stored counts (read here by hand) × full scale / 2**bits ×
    sensitivity; the first stored line is the bottom of the image."""
    ch = more(shared_data, name, channel=channel).channels[0]
    raw = (shared_data / "afm-more" / name).read_bytes()
    counts = np.frombuffer(raw, dtype, ch.data.size, offset).reshape(ch.data.shape)
    np.testing.assert_allclose(ch.data, counts[::-1] * per_count, rtol=1e-12)
    assert ch.direction == "retrace"  # Line Direction: Retrace in every one of these


def test_force_volume_height_image(shared_data):
    """The 16 × 16 height map is smooth (read as int16 it alternates between noise and the
    high words of the int32 values), and the force curves are said not to be stored."""
    result = more(shared_data, "nanoscope/20200903_Egel2.0_00023.spm")
    z = result.channels[0].data
    assert np.abs(np.diff(z, axis=1)).mean() < 0.5 * z.std()
    meta = result.instrument_metadata
    assert "force curves (2097152 bytes" in meta["not_stored"]
    assert meta["date"] == "05:30:10 PM Thu Sep 03 2020" and meta["instrument"] == "MultiMode 8"
    assert meta["operating_mode"] == "Force Volume"


@pytest.mark.parametrize("name, directory, offset, multiplier, shift", [
    # directory 1 'Height' (retrace): default slot 'calibrated', slot 3 scaling (tags 0x80D4/5
    # + 0x30·2) multiplier -1.1577216212539286e-15, offset 2.486188249421139e-06; strips
    # contiguous from byte 14928, big-endian int32 ('MM' TIFF)
    ("jpk/sample_0.jpk", 0, 14928, -1.1577216212539286e-15, 2.486188249421139e-06),
    # QI directory 1 'Height (measured)': default slot 'nominal' 1.163533669724011e-16,
    # 3.3927207554631866e-06, strips from byte 38860
    ("jpk/sample_0.jpk-qi-image", 0, 38860, 1.163533669724011e-16, 3.3927207554631866e-06),
])
def test_jpk_tiff_default_slot_scaling(shared_data, name, directory, offset, multiplier, shift):
    """Values are the stored integers × the default slot's multiplier + offset, the first
    stored line at the bottom (grid reflect 0x8045 = 0)."""
    ch = more(shared_data, name).channels[directory]
    raw = (shared_data / "afm-more" / name).read_bytes()
    counts = np.frombuffer(raw, ">i4", ch.data.size, offset).reshape(ch.data.shape)
    np.testing.assert_allclose(ch.data, counts[::-1] * multiplier + shift, rtol=1e-12)


def test_jpk_tiff_metadata_and_trace_retrace(shared_data):
    result = more(shared_data, "jpk/sample_0.jpk")
    meta = result.instrument_metadata
    # 0x8003 start date, 0x8000 version, 0x8033 setpoint (V), 0x804B motion, 0x8030 mode
    assert meta["date"] == "2017-01-16 16:00:32.334 GMT" and meta["instrument"] == "JPK SPM 6.0.41"
    assert meta["setpoint"] == pytest.approx(1.7387439435348273)
    assert meta["scan_direction"] == "bottomUp"
    assert meta["feedback_mode"] == "ac-ultra-speed-direct-drive"
    trace, retrace = (levelled(result.channel(f"Height ({d})").data) for d in ("trace", "retrace"))
    assert corr(trace, retrace) > 0.9 > 0.5 > corr(trace, retrace[:, ::-1])


def test_jpk_hdf5_frames_and_chained_conversion(shared_data):
    """Height = ((raw × 3.214610892316154e-08 + 69.02719451747467) V × -1.44e-08 m/V
    + 1.44e-06 m) × 0.7955 (encoder → nominal → calibrated, Channel_001's attributes)."""
    h5py = pytest.importorskip("h5py")
    path = shared_data / "afm-more" / "jpk/sample_0.h5-jpk"
    result = read_afm(path)
    with h5py.File(path, "r") as h5:
        raw = h5["Measurement_000/Channel_001/Height"][()]
    expected = ((raw[:, 2] * 3.214610892316154e-08 + 69.02719451747467) * -1.44e-08
                + 1.44e-06) * 0.7955
    np.testing.assert_allclose(result.channel("Height (trace) frame 2").data,
                               expected.reshape(128, 128)[::-1], rtol=1e-12)
    meta = result.instrument_metadata
    assert meta["frames"] == 4 and meta["frame_start_ms"][0] == 1748439718548
    assert meta["date"] == "2025-05-28 14:41:58.548 +0100" and meta["scan_direction"] == "topDown"
    assert meta["instrument"] == "JPK02000-H-22-00-0007-SM-10-00-0010"
    # Successive frames of one area (0.23 nm RMS relief): it persists from frame to frame
    # (correlation about 0.5), and each retrace matches its trace unmirrored, not mirrored.
    trace, retrace = ([levelled(result.channel(f"Height ({d}) frame {k}").data)
                       for k in range(4)] for d in ("trace", "retrace"))
    assert all(corr(a, b) > 0.3 for a, b in zip(trace, trace[1:]))
    assert all(corr(a, b) > 0.3 > 0 > corr(a, b[:, ::-1]) for a, b in zip(trace, retrace))


def test_jpk_is_no_longer_taken_for_park(shared_data):
    for name in ("jpk/sample_0.jpk", "jpk/sample_0.jpk-qi-image"):
        assert more(shared_data, name).format == "jpk-tiff"


def test_ntmdt_current_images(shared_data):
    """Conductive-AFM current (README: no height channel): float64 values at the frame's
    stated data offset 45421 (file offset, right after the variable block), bias 0, scale 1,
    in nA; the first stored line is the bottom. XML: scshXSize 3.00083354418604 um =
    255 × 0.011767974683082529 um, Date 26.12.2022, StartTime 16:55:45, DeviceType NtegraEx."""
    result = more(shared_data, "mdt/GaAs_map.mdt")
    raw = (shared_data / "afm-more" / "mdt/GaAs_map.mdt").read_bytes()
    values = np.frombuffer(raw, "<f8", 256 * 256, 45421).reshape(256, 256)
    forward = result.channel("1F:Iprobe")
    np.testing.assert_allclose(forward.data, values[::-1] * 1e-9, rtol=1e-12)
    assert all(c.quantity == "current" and c.z_unit == "A" for c in result.channels)
    assert not any(c.quantity == "height" for c in result.channels)
    assert forward.pitch_convention == "size/(N-1)"
    np.testing.assert_allclose(255 * forward.pitch[1], 3.00083354418604 * UM, rtol=1e-9)
    assert [c.direction for c in result.channels] == ["trace", "retrace"]
    meta = result.instrument_metadata
    assert meta["date"] == "26.12.2022 16:55:45" and meta["instrument"] == "NtegraEx"
    assert meta["scan_mode"] == "Spreading Resistance"
    assert [f["type"] for f in meta["frames"]] == ["text", "MDA", "MDA", "curves"]
    # Currents of a conducting sample: 0 to 53 nA, not amperes and not metres.
    assert 1e-9 < float(np.ptp(forward.data)) < 1e-6


def test_seiko_counts_times_z_step(shared_data):
    """z = uint16 count × 0.0510635700552385 nm (float64 at 0xA8); date 2010-05-06 14:41:51
    (uint16s at 0x1C); rows as stored."""
    result = more(shared_data, "seiko-xqd/data_2.xqd")
    raw = (shared_data / "afm-more" / "seiko-xqd/data_2.xqd").read_bytes()
    counts = np.frombuffer(raw, "<u2", 256 * 256, 2944).reshape(256, 256)
    np.testing.assert_allclose(result.channels[0].data, counts * 0.0510635700552385 * NM,
                               rtol=1e-12)
    assert result.instrument_metadata["date"] == "2010-05-06 14:41:51"
    assert result.instrument_metadata["mode"] == "DFM400A"


def test_anasys_height_maps(shared_data):
    """68 HeightMaps (17 each of height, IR amplitude, deflection, lateral), each 128 × 128
    float32; Height 1: Size 20 × 20 um, Units m with UnitPrefix n, first sample 'QasQQ' in
    SampleBase64 = float32 0x4310AB41 = 144.669 nm at the top left (row 0 = top, as Anasys's
    own tools show it); the later maps are 5 and 2 um wide."""
    result = more(shared_data, "anasys-axz/PEA_BDA_film.axz")
    assert result.format == "anasys-axz" and len(result.channels) == 68
    heights = [c for c in result.channels if c.quantity == "height"]
    assert [c.name for c in heights] == [f"Height {k}" for k in range(1, 18)]
    assert all(c.z_unit == "m" and c.direction == "trace" for c in heights)
    first = result.channel("Height 1")
    assert first.data[0, 0] == pytest.approx(144.66896057128906 * NM, rel=1e-7)
    np.testing.assert_allclose(first.size, (20 * UM, 20 * UM), rtol=1e-12)
    np.testing.assert_allclose(result.channel("Height 2").size, (5 * UM, 5 * UM), rtol=1e-12)
    np.testing.assert_allclose(result.channel("Height 7").size, (2 * UM, 2 * UM), rtol=1e-12)
    ir = result.channel("IR Amplitude 1")
    assert (ir.quantity, ir.z_unit, ir.direction) == ("amplitude", "V", "retrace")
    quantities = [c.quantity for c in result.channels]
    assert quantities.count("deflection") == 34 and quantities.count("amplitude") == 17
    meta = result.instrument_metadata
    assert meta["instrument"] == "NANOIR2" and meta["setpoint"] == "-0.520172 V"
    assert meta["date"].startswith("2024-01-12T13:37:28") and "IR spectra" in meta["not_stored"]
    assert 1 * NM < levelled(first.data).std() < 100 * NM


@pytest.mark.parametrize("name, cut, message", [
    ("wsxm/top-1.top", -2, "need 131072 bytes"),
    ("sxm/STM_nanonis_generic_4_5.sxm", -4, "need 1048576 bytes"),
    ("nanonis-3ds/NanonisReader_STS_grid_lockin.3ds", -4, "need 2916000 bytes"),
    ("mi/mi-1.mi", -1, "need 1048576 bytes"),
    ("jpk/sample_0.jpk", -8, "strips beyond the end of the file"),
    ("mdt/test_mdt.mdt", -1, "the header says 2041504 bytes"),
    ("seiko-xqd/data_2.xqd", -2, "header says 134016 bytes"),
    ("anasys-axz/PEA_BDA_film.axz", -100, "gzip stream cannot be decompressed"),
])
def test_truncated_files_are_refused(shared_data, tmp_path, name, cut, message):
    path = tmp_path / name.split("/")[-1]
    path.write_bytes((shared_data / "afm-more" / name).read_bytes()[:cut])
    with pytest.raises(InputError, match=message) as info:
        read_afm(path)
    assert path.name in str(info.value) and "\n" not in str(info.value)


def test_wsxm_header_extremes_are_checked(shared_data, tmp_path):
    """A damaged Maximum (the data's max, 6900 in top-1.top) is refused, not rescaled."""
    raw = (shared_data / "afm-more" / "wsxm/top-1.top").read_bytes()
    path = tmp_path / "top.top"
    path.write_bytes(raw.replace(b"Maximum: 6900", b"Maximum: 6800"))
    with pytest.raises(InputError, match="'\\[Miscellaneous\\] Maximum' = '6800'"):
        read_afm(path)


@pytest.mark.parametrize("suffix, want", [(".sxm", "':NANONIS_VERSION:'"),
                                          (".mdt", "01 B0 93 FF"), (".xqd", "'SPIZ000'"),
                                          (".jpk", "a TIFF header")])
def test_misnamed_files_name_the_expected_start(tmp_path, suffix, want):
    path = tmp_path / f"scan{suffix}"
    path.write_bytes(b"not an AFM file at all")
    with pytest.raises(InputError, match=re.escape(want)):
        read_afm(path)


@pytest.mark.parametrize(("attr", "value", "message"), [
    ("conversion.calibrated.scaling.multiplier", 0.7956, "net-encoder says"),  # 1e-4 off the file's own sum
    ("conversion.nominal.scaling.offset", 1.45e-06, "net-encoder says"),
    ("conversion.nominal.scaling.type", b"polynomial", "only linear"),
    ("encoder.scaling.style", b"table", "only linear"),
])
def test_jpk_hdf5_conversion_must_agree_with_its_net_encoder(shared_data, tmp_path, attr, value, message):
    """The file states the composed count → metre scaling (net-encoder) beside its chain of slots;
    a chain that does not compose to it, or a scaling that is not linear, is refused."""
    h5py = pytest.importorskip("h5py")
    path = tmp_path / "sample.h5-jpk"
    path.write_bytes((shared_data / "afm-more" / "jpk/sample_0.h5-jpk").read_bytes())
    with h5py.File(path, "r+") as h5:
        h5["Measurement_000/Channel_001"].attrs[attr] = value
    with pytest.raises(InputError, match=f"Channel_001.*{message}"):
        read_afm(path)
