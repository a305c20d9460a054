"""`labflow capture`: RAW files into records (averaged, dark/white references) and edge MTF JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.capture.synthetic import SensorModel, psf_scene, render_mosaic, write_dng
from labflow.cli import app
from labflow.store import Store

SENSOR = SensorModel(pattern="GRBG", bits=12, black_level=200)


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def synthetic(tmp_path, name, scene, seed, sensor=SENSOR):
    return write_dng(tmp_path / name, render_mosaic(scene, sensor, seed=seed), sensor, exposure_s=0.01)


def test_real_dng_becomes_a_psf_capture(shared_data, tmp_path):
    s = tmp_path / "labstore"
    Store.create(s)
    dng = shared_data / "raw" / "Blackmagic.dng"
    out = invoke("capture", "ingest", dng, "--pitch", "4.6um", "--store", s, "--json")
    assert out.exit_code == 0, out.output
    rec = Store.open(s).get(json.loads(out.stdout)["outputs"][0]["id"])
    assert rec.kind == "psf_capture" and rec.name == "Blackmagic" and rec.schema_version == 2
    m = rec.metadata
    assert m["bayer_pattern"] == "RGGB" and m["black_level"] == [512.0] * 4 and m["white_level"] == 65535
    assert m["as_shot_wb"][3] == m["as_shot_wb"][1] and m["pixel_pitch_m"] == [4.6e-6, 4.6e-6]
    assert m["frames"] == 1 and m["source"]["filename"] == "Blackmagic.dng"
    assert m["white_balance_source"] == "as_shot"
    image = rec.read("image")
    assert image.dtype == np.uint16 and image.shape == (2176, 4128) and rec.arrays["image"].units == "DN"
    from labflow.recipes._runtime.inputs import frame_from_record
    assert frame_from_record(rec).pattern == "RGGB"


def test_frames_are_averaged_and_references_stored(tmp_path):
    s = tmp_path / "labstore"
    Store.create(s)
    scene = psf_scene(np.ones((5, 5)), (64, 80), (30, 40), peak=0.5, background=0.1)
    files = [synthetic(tmp_path, f"f{i}.dng", scene, i) for i in range(3)]
    out = invoke("capture", "ingest", *files, "--name", "spot", "--pitch", "3.45um", "--store", s, "--json")
    assert out.exit_code == 0, out.output
    store = Store.open(s)
    rec = store.get("psf_capture:spot")
    mean = np.mean([render_mosaic(scene, SENSOR, seed=i).astype(float) for i in range(3)], axis=0)
    np.testing.assert_allclose(rec.read("image"), mean, rtol=1e-6)
    assert rec.metadata["frames"] == 3 and [x["filename"] for x in rec.metadata["sources"]] == \
        ["f0.dng", "f1.dng", "f2.dng"]
    assert rec.metadata["exposure_s"] == pytest.approx(0.01)
    white = synthetic(tmp_path, "flat.dng", np.full((3, 64, 80), 0.4), 9)
    assert invoke("capture", "ingest", white, "--as", "white", "--store", s).exit_code == 0
    cal = store.get("calibration:flat")
    assert cal.metadata["calibration_type"] == "white_reference"
    assert cal.read("shading_mask").mean() == pytest.approx(1.0, abs=1e-4)
    dark = synthetic(tmp_path, "dark.dng", np.zeros((3, 64, 80)), 10)
    assert invoke("capture", "ingest", dark, "--as", "dark", "--store", s).exit_code == 0
    assert store.get("calibration:dark").metadata["params"]["bayer_pattern"] == "GRBG"


def test_user_errors_are_one_line(tmp_path):
    s = tmp_path / "labstore"
    Store.create(s)
    scene = np.full((3, 32, 32), 0.2)
    a = synthetic(tmp_path, "a.dng", scene, 0)
    other = SensorModel(pattern="RGGB", bits=14)
    b = synthetic(tmp_path, "b.dng", scene, 1, other)
    missing = tmp_path / "none.dng"
    for args, text in [((a,), "pitch"), ((a, b, "--pitch", "2um"), "cannot average"),
                       ((a, "--as", "grey"), "--as"), ((missing, "--pitch", "2um"), "does not exist")]:
        out = invoke("capture", "ingest", *args, "--store", s)
        assert out.exit_code == 2 and text in out.output and "Traceback" not in out.output, out.output
    assert Store.open(s).log(kind="psf_capture") == []  # nothing stored by a refused ingest


def test_a_white_reference_with_a_black_quadrant_is_refused_and_not_stored(tmp_path):
    s = tmp_path / "labstore"
    Store.create(s)
    scene = np.full((3, 64, 80), 0.4)
    scene[:, :32, :40] = 0.0
    flat = synthetic(tmp_path, "flat.dng", scene, 9)
    out = invoke("capture", "ingest", flat, "--as", "white", "--store", s)
    assert out.exit_code == 2 and "has a dead region" in out.output and len(out.output.splitlines()) == 1
    assert Store.open(s).log(kind="calibration") == []


def test_edge_mtf_json_shape(shared_data):
    out = invoke("capture", "edge-mtf", shared_data / "mtf" / "Test_edge1.tif", "--pitch", "5um", "--json")
    assert out.exit_code == 0, out.output
    data = json.loads(out.stdout)
    assert set(data["channels"]) == {"R", "G", "B", "L"}
    r = data["channels"]["R"]
    assert {"mtf50_cy_per_px", "mtf10_cy_per_px", "edge_angle_deg", "frequencies_cy_per_px", "mtf"} <= set(r)
    assert r["mtf50_cy_per_px"] == pytest.approx(0.269805, abs=1e-5)
    assert r["mtf50_cy_per_mm"] == pytest.approx(0.269805 / 5e-3, rel=1e-4)
    assert len(r["frequencies_cy_per_px"]) == len(r["mtf"]) == 125
    bad = invoke("capture", "edge-mtf", shared_data / "calibration" / "pymoe_calibration_128_levels.csv")
    assert bad.exit_code == 2 and "not an image" in bad.output


def test_v1_capture_records_migrate(tmp_path):
    from labflow.store.migrations import psf_capture_v1_to_v2
    from labflow.store.schema import SchemaRegistry

    v1 = {"pixel_pitch_m": [2e-6, 2e-6], "source": {"filename": "x.dng", "sha256": "0" * 64}}
    v2 = SchemaRegistry().migrate("psf_capture", 1, v1)
    assert v2 == psf_capture_v1_to_v2(v1) and v2["frames"] == 1 and v2["sources"] == [v1["source"]]
    SchemaRegistry().validate_metadata("psf_capture", v2)


def test_edge_mtf_of_a_raw_capture(tmp_path):
    """A slanted edge photographed in RAW goes through B.4 and the e-SFR; its angle comes back."""
    from scipy.special import erf

    y, x = np.indices((160, 128)).astype(float)
    a = np.radians(6.0)
    d = (x - 64 - (y - 80) * np.tan(a)) * np.cos(a)
    scene = np.repeat((0.1 + 0.5 * 0.5 * (1 + erf(d / (np.sqrt(2) * 1.5))))[None], 3, axis=0)
    sensor = SensorModel(vignetting=0.0, read_noise_e=1.0)
    dng = synthetic(tmp_path, "edge.dng", scene, 5, sensor)
    out = invoke("capture", "edge-mtf", dng, "--json")
    assert out.exit_code == 0, out.output
    lum = json.loads(out.stdout)["channels"]["L"]
    assert lum["edge_angle_deg"] == pytest.approx(-6.0, abs=0.1)
    assert 0.05 < lum["mtf50_cy_per_px"] < np.sqrt(np.log(2) / 2) / (np.pi * 1.5)  # demosaicing blurs


def _edge_tiff(path, exposure: float, offset: float = 0.1):
    """A 16-bit TIFF of a 5 deg edge with a Gaussian LSF (sigma 1.5 px, MTF50 0.1249 cy/px), values
    ``offset + 0.8 step`` of full scale times ``exposure``, cut at 0 and full scale as a sensor does."""
    import tifffile
    from scipy.special import erf

    y, x = np.indices((120, 100)).astype(float)
    a = np.radians(5.0)
    d = (x - 50 - (y - 60) * np.tan(a)) * np.cos(a)
    step = 0.5 * (1 + erf(d / (np.sqrt(2) * 1.5)))
    values = np.clip(exposure * (offset + 0.8 * step), 0, 1)
    tifffile.imwrite(path, np.round(values * 65535).astype(np.uint16))
    return path


MTF50_TRUE = np.sqrt(np.log(2) / 2) / (np.pi * 1.5)


def test_edge_mtf_warns_of_a_clipped_side_and_refuses_it_with_strict(tmp_path):
    """Before, a clipped side gave no warning: MTF50 0.19 against the true 0.125 cy/px for the bright side."""
    good = json.loads(invoke("capture", "edge-mtf", _edge_tiff(tmp_path / "ok.tif", 1.0), "--json").stdout)
    assert good["warnings"] == [] and good["clipping"] == {}
    assert good["channels"]["L"]["mtf50_cy_per_px"] == pytest.approx(MTF50_TRUE, rel=5e-3)
    for name, exposure, offset, side in (("bright.tif", 1.6, 0.1, "bright_px"),
                                         ("dark.tif", 1.0, -0.3, "dark_px")):
        path = _edge_tiff(tmp_path / name, exposure, offset)
        out = invoke("capture", "edge-mtf", path, "--json")
        assert out.exit_code == 0, out.output
        data = json.loads(out.stdout)
        assert data["clipping"]["L"][side] > 1000 and "edge clipped" in data["warnings"][0]
        assert data["channels"]["L"]["mtf50_cy_per_px"] > 1.3 * MTF50_TRUE  # what the warning is for
        text = invoke("capture", "edge-mtf", path)
        assert text.exit_code == 0 and "warning: channel L: edge clipped" in text.output
        strict = invoke("capture", "edge-mtf", path, "--strict")
        assert strict.exit_code == 2 and "Traceback" not in strict.output
        assert strict.output.splitlines() == [f"labflow: error: {path}: {data['warnings'][0]} (--strict)"]


def test_edge_mtf_of_a_raw_edge_clipped_at_the_white_level(tmp_path):
    from scipy.special import erf

    y, x = np.indices((160, 128)).astype(float)
    a = np.radians(6.0)
    d = (x - 64 - (y - 80) * np.tan(a)) * np.cos(a)
    scene = np.repeat((0.1 + 1.4 * 0.5 * (1 + erf(d / (np.sqrt(2) * 1.5))))[None], 3, axis=0)
    sensor = SensorModel(vignetting=0.0, read_noise_e=1.0)
    dng = synthetic(tmp_path, "hot-edge.dng", np.clip(scene, 0, 1), 5, sensor)
    data = json.loads(invoke("capture", "edge-mtf", dng, "--json").stdout)
    assert data["clipping"]["G"]["bright_px"] > 1000 and data["clipping"]["L"]["bright_px"] > 1000
    assert invoke("capture", "edge-mtf", dng, "--strict").exit_code == 2


def test_recipe_file_runs(shared_data, tmp_path, monkeypatch):
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    monkeypatch.chdir(root)
    s = tmp_path / "labstore"
    Store.create(s)
    out = invoke("run", root / "recipes" / "capture_blackmagic.toml", "--store", s, "--json")
    assert out.exit_code == 0, out.output
    rec = Store.open(s).get("psf_capture:blackmagic")
    assert rec.metadata["pixel_pitch_m"] == [4.63e-6, 4.63e-6] and rec.metadata["bayer_pattern"] == "RGGB"
