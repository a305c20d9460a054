"""Values the AFM and capture record kinds derive, and the objects their ingest recipes build."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from labflow.afm.precision import storage_precision
from labflow.capture.raw import average_frames, clipped_count, read_raw
from labflow.capture.synthetic import SensorModel, psf_scene, render_mosaic, write_dng
from labflow.errors import InputError
from labflow.io.afm import read_afm_bytes
from labflow.recipes._runtime.runner import run_recipe
from labflow.records import AfmScan, AfmSource, Calibration, PsfCapture, Source

ROOT = Path(__file__).resolve().parents[2]
HEIGHTS = np.array([[1e-7, -2e-7], [3e-7, 0.0]], np.float32)


def _scan(store, name, registration):
    scan = AfmScan(pitch_m=(1e-6, 1e-6), channel="Height", z_unit="m", source=Source("s.gwy", "0" * 64),
                   registration=registration)
    rec = store.put("afm_scan", name, scan.to_metadata(),
                    {"height": scan.grid_array("height", HEIGHTS, "m"),
                     "valid": scan.grid_array("valid", np.ones((2, 2), bool), "1")})
    return AfmScan.from_record(rec)


def test_a_scan_registered_with_polarity_minus_one_enters_its_layout_negated(store):
    """A resist master is the negative of what the layout writes: its pits are the written depth, so
    registration finds polarity −1 and the heights that train a litho model are the scan's negated."""
    master = _scan(store, "master", {"layout": "x", "polarity": -1})
    assert master.layout_sign == -1
    np.testing.assert_array_equal(master.layout_heights(), -HEIGHTS)
    assert master.layout_heights().dtype == np.float32
    replica = _scan(store, "replica", {"layout": "x", "polarity": 1})
    assert replica.layout_sign == 1
    np.testing.assert_array_equal(replica.layout_heights(), HEIGHTS)
    older = _scan(store, "older", {"layout": "x"})   # registered before polarity was recorded
    assert older.layout_sign == 1


def test_a_scan_not_registered_has_no_layout_sense(store):
    raw = _scan(store, "raw", None)
    with pytest.raises(InputError, match=r"^afm_scan:raw@1 is not registered to a layout; run `labflow afm "
                                         r"register` first$"):
        raw.layout_heights()


def _schema_valid(rec) -> None:
    """The record's metadata against its kind's newest ``data_schema/<kind>.v<N>.json``, read here."""
    newest = max(ROOT.glob(f"data_schema/{rec.kind}.v*.json"), key=lambda f: int(f.stem.rsplit(".v", 1)[1]))
    assert rec.schema_version == int(newest.stem.rsplit(".v", 1)[1])
    jsonschema.Draft202012Validator(json.loads(newest.read_text())).validate(rec.metadata)


def test_afm_ingest_writes_records_that_read_back_with_the_files_si_values(store, shared_data):
    """Every channel of the Asylum scan: its typed record holds the reader's pitch (m), unit and values,
    the array's grid pitch is the metadata's, and the source record is the file byte for byte."""
    path = shared_data / "afm" / "PTO_110_Virgin0001.gwy"
    raw = path.read_bytes()
    read = {c.name: c for c in read_afm_bytes(raw, path.name).channels}
    out = run_recipe(store, "afm.ingest", {"files": [str(path)], "channel": "all"}).outputs
    (source_rec,) = [r for r in out if r.kind == "afm_source"]
    source = AfmSource.from_record(source_rec)
    assert (source.filename, source.size_bytes) == (path.name, len(raw))
    assert source.sha256 == hashlib.sha256(raw).hexdigest()
    assert source.file.read().tobytes() == raw
    scans = [r for r in out if r.kind == "afm_scan"]
    assert sorted(AfmScan.from_record(r).channel for r in scans) == sorted(read)
    for rec in scans:
        scan = AfmScan.from_record(rec)
        c = read[scan.channel]
        assert scan.pitch_m == tuple(c.pitch) and scan.pitch_m[1] * 256 == pytest.approx(10.039e-6, rel=1e-3)
        assert rec.arrays[scan.measures].pitch == scan.pitch_m
        assert (scan.z_unit, scan.measures, scan.direction) == (c.z_unit, c.quantity, c.direction)
        assert scan.source == Source(path.name, source.sha256, source.format)
        assert scan.data.units == (c.z_unit or "1")
        np.testing.assert_array_equal(scan.data.read(), storage_precision(c.data))
        assert rec.parents == (source_rec.id,)
        assert scan.to_metadata() == rec.metadata
        _schema_valid(rec)
    _schema_valid(source_rec)
    heights = [AfmScan.from_record(r) for r in scans if AfmScan.from_record(r).measures == "height"]
    assert [h.z_unit for h in heights] == ["m"]


SENSOR = SensorModel(pattern="GRBG", bits=12, black_level=200)
PIXEL_M = 3.45e-6


@pytest.fixture(scope="module")
def dngs(tmp_path_factory):
    """Two frames of a point source (10 ms), a flat field and a dark frame, as DNG files."""
    root = tmp_path_factory.mktemp("dng")
    scene = psf_scene(np.ones((5, 5)), (64, 80), (30, 40), peak=0.5, background=0.1)
    spot = [write_dng(root / f"spot{i}.dng", render_mosaic(scene, SENSOR, seed=i), SENSOR, exposure_s=0.01)
            for i in range(2)]
    flat = write_dng(root / "flat.dng", render_mosaic(np.full((3, 64, 80), 0.4), SENSOR, seed=9), SENSOR)
    dark = write_dng(root / "dark.dng", render_mosaic(np.zeros((3, 64, 80)), SENSOR, seed=10), SENSOR)
    return {"psf": spot, "white": [flat], "dark": [dark]}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _ingest(store, files, **params):
    (rec,) = run_recipe(store, "capture.ingest", {"files": [str(f) for f in files], **params}).outputs
    _schema_valid(rec)
    frames = [read_raw(f) for f in files]
    return rec, average_frames(frames), frames


def test_capture_ingest_writes_a_psf_capture_that_reads_back_with_its_si_values(store, dngs):
    rec, mean, frames = _ingest(store, dngs["psf"], pitch_m=PIXEL_M, name="spot")
    capture = PsfCapture.from_record(rec)
    assert capture.pixel_pitch_m == (PIXEL_M, PIXEL_M) == rec.arrays["image"].pitch
    assert capture.exposure_s == pytest.approx(0.01, rel=1e-6)
    assert capture.exposure is not None and capture.exposure.exposure_s == capture.exposure_s
    assert (capture.frames, capture.clipped_pixels) == (2, clipped_count(frames))
    assert capture.sources == tuple(Source(f.name, _sha256(f), "DNG") for f in dngs["psf"])
    assert capture.to_metadata() == rec.metadata
    back = capture.frame()
    assert (back.pattern, back.black_level, back.white_level) == ("GRBG", (200.0,) * 4, 4095.0)
    assert (back.white_balance, back.frames, back.source_name) == (mean.white_balance, 2, mean.source_name)
    np.testing.assert_array_equal(back.mosaic, mean.mosaic)
    assert capture.image.units == "DN"


@pytest.mark.parametrize("role, array", [("dark", "hot_pixels"), ("white", "shading_mask")])
def test_capture_ingest_writes_references_that_read_back_as_their_frame(store, dngs, role, array):
    rec, mean, frames = _ingest(store, dngs[role], role=role)
    ref = Calibration.from_record(rec)
    assert ref.calibration_type == f"{role}_reference" and ref.to_metadata() == rec.metadata
    assert ref.quality is not None and ref.quality["clipped_pixels"] == clipped_count(frames)
    assert ref.extra == {"sources": [{"filename": f.name, "sha256": _sha256(f), "format": "DNG"}
                                     for f in dngs[role]]}
    back = ref.frame()
    assert (back.pattern, back.black_level, back.white_level) == ("GRBG", (200.0,) * 4, 4095.0)
    np.testing.assert_array_equal(back.mosaic, mean.mosaic)
    assert ref.has_array(array) and rec.arrays[array].units == "1" and rec.arrays["image"].units == "DN"
